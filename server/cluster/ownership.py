"""Which characters this node holds, kept true to the records of the characters bucket.

A node holds exactly the characters whose record names it as owner. It writes the records of
its own characters as they are created, moved and removed, and of its blocks while they run.
When membership changes (server.cluster.membership), the node a character should now live on
(server.cluster.placement) takes it by a compare-and-set of its record: from a node that left,
it then ends each of that node's recorded blocks of the character with one `interrupted` end
to its sender; from a node that is up (a node joined), the old owner sees the record change
and ends the character's blocks there (interrupted, to their senders, as any removal does).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

from nats.js.errors import KeyWrongLastSequenceError

from realizer import feedback as fbk
from realizer.errors import WorldError
from server import protocol
from server.cluster import placement, state
from server.cluster.directory import Directory
from server.cluster.forwarding import Forwarding
from server.cluster.link import Link
from server.cluster.membership import POLL_S
from server.cluster.routes import Routes
from server.protocol import message_time
from server.session import Client, Origin

log = logging.getLogger("gaze_realizer.cluster")

# A character that came here is not handed on for this long (two membership reads).
HOLD_S = 2 * POLL_S + 0.5


class Ownership:
    """This node's characters and their records."""

    def __init__(
        self,
        directory: Directory,
        link: Link,
        clients: dict[int, Client],
        router: Routes,
        forwarding: Forwarding,
    ) -> None:
        self.directory = directory
        self.me = directory.me
        self.world = directory.world
        self.link = link
        self.clients = clients
        self.router = router
        self.forwarding = forwarding
        # The blocks of ours recorded in the blocks bucket (until they end).
        self._blocks: set[tuple[str, str]] = set()
        self._was_settled = False
        # Characters claimed from a dead node whose recorded blocks are still to end: name ->
        # that node.
        self._adopted: dict[str, str] = {}
        # When each character came here (time.monotonic()).
        self._arrived: dict[str, float] = {}
        self.adopted = 0
        self.handed_over = 0

    def settle(self, now: float) -> bool:
        """Whether membership has just become trustworthy (server.cluster.membership)."""
        settled = self.directory.membership.settled(now)
        became = settled and not self._was_settled
        self._was_settled = settled
        return became

    async def hand_over(self) -> None:
        """Gives every character of ours to the node it goes to without us (a clean stop), so
        that the others take them at once instead of after our heartbeat expires."""
        others = self.directory.membership.live - {self.me}
        for name in list(self.world.characters):
            entry = self.directory.catalogue.get(name)
            should = placement.owner(name, others, entry[0].pin if entry else None)
            if entry is None or should is None:
                continue
            try:
                await self._claim(entry[0], entry[1], should)
            except Exception as exc:  # NATS away: they adopt them once our heartbeat expires
                log.warning("could not hand the characters over: %s", exc)
                return

    def record_character(self, name: str, pin: str | None = None) -> None:
        """Writes (or rewrites) the record of our character `name` from the World."""
        world = self.world
        scene = world.scene_character(name)
        avatar = world.avatar(name)
        skeleton: str | dict[str, Any]
        if avatar is not None:
            skeleton = avatar.to_json()
        elif scene["skeleton"] in ("custom", "avatar"):
            skeleton = world.skeleton(name).to_json()
        else:
            skeleton = scene["skeleton"]
        old = self.directory.catalogue.get(name)
        record = state.CharacterRecord(
            name=name,
            owner=self.me,
            pin=pin if old is None or pin is not None else old[0].pin,
            skeleton=skeleton,
            position=tuple(scene["position"]),
            rotation=tuple(scene["rotation"]),
            profile=scene["profile"],
            joints=world.skeleton(name).names,
        )
        self.directory.catalogue[name] = (record, old[1] if old else 0)
        self.link.put("characters", state.key(name), record.dump())

    def character_moved(self, name: str) -> None:
        """Our character moved: its record follows (an adopter recreates it there)."""
        self.record_character(name)

    def character_removed(self, name: str) -> None:
        """Our character was removed: so is its record."""
        self.directory.catalogue.pop(name, None)
        self.link.delete("characters", state.key(name))

    def block_accepted(self, character: str, block_id: str, origin: Origin) -> None:
        """A block of ours was accepted: recorded until it ends, for an adopter to end it."""
        gateway, number = self.forwarding.sender(origin.client)
        record = state.BlockRecord(
            character=character,
            block=block_id,
            owner=self.me,
            gateway=gateway,
            client=number,
            style=origin.style,
            request_id=origin.request_id,
            agent=origin.agent,
            msg_id=origin.msg_id,
        )
        self._blocks.add((character, block_id))
        self.link.put("blocks", state.block_key(character, block_id), record.dump())

    def block_ended(self, character: str, block_id: str) -> None:
        """A block of ours ended: its record goes (if it had one)."""
        if (character, block_id) in self._blocks:
            self._blocks.discard((character, block_id))
            self.link.delete("blocks", state.block_key(character, block_id))

    async def load(self) -> None:
        """Reads every character record, brings ours here, and ends the blocks an earlier
        process of this node's name left recorded (it died and was restarted before the
        others saw it gone)."""
        await self._load_characters()
        await self._end_blocks(lambda b: b.owner == self.me)

    async def _load_characters(self) -> None:
        async for _, value, revision in self.link.entries("characters"):
            self._take_record(value, revision)
        await self.reconcile_all()

    async def watch(self) -> None:
        while True:
            try:
                watcher = await self.link.buckets["characters"].watchall(include_history=False)
                async for entry in watcher:
                    if entry is None:
                        continue
                    name = state.name_of(entry.key)
                    if entry.operation in ("DEL", "PURGE") or not entry.value:
                        self._record_gone(name)
                    else:
                        self._take_record(entry.value, entry.revision or 0)
                    await self._reconcile(name)
                    await self._end_adopted()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # NATS went away: watch again once it is back
                log.debug("character watch ended: %s", exc)
                await asyncio.sleep(POLL_S)

    def _take_record(self, value: bytes, revision: int) -> None:
        record = state.CharacterRecord.model_validate_json(value)
        old = self.directory.catalogue.get(record.name)
        if old is not None and old[1] > revision > 0:
            return
        self.directory.catalogue[record.name] = (record, revision)
        self.directory.placed.pop(record.name, None)
        if old is None and record.owner != self.me:
            created = protocol.character_created(record.name, message_time(self.world))
            self.router.tell_named(self.clients.values(), record.name, created)

    def _record_gone(self, name: str) -> None:
        old = self.directory.catalogue.pop(name, None)
        if name in self.directory.remote:
            self.directory.remote.discard(name)
            self.world.forget_remote(name)
        if old is not None and old[0].owner != self.me:
            removed = protocol.character_removed(name, message_time(self.world))
            self.router.tell_named(self.clients.values(), name, removed)

    async def reconcile_all(self) -> None:
        """Brings every character here or away as its record and the membership say."""
        for name in list(self.directory.catalogue):
            await self._reconcile(name)
        await self._end_adopted()

    async def _reconcile(self, name: str) -> None:
        """Brings character `name` here or away as its record and the membership say."""
        entry = self.directory.catalogue.get(name)
        if entry is None:
            return
        record, revision = entry
        world = self.world
        here = name in world.characters
        settled = self.directory.membership.settled(time.monotonic())
        if record.owner == self.me:
            now = time.monotonic()
            if not here:
                self._create(record)
                self._arrived[name] = now
            should = placement.owner(name, self.directory.membership.live, record.pin)
            # A character handed here by a node that is leaving would go back to it until
            # the leaver is out of the membership read: what just came stays a moment.
            fresh = now - self._arrived.get(name, -HOLD_S) < HOLD_S
            if settled and not fresh and should is not None and should != self.me:
                await self._claim(record, revision, should)  # a node joined: hand it over
            return
        if here:
            # Its record names another node now (we handed it over): it ends here.
            self._route(world.remove_character(name))
            self._arrived.pop(name, None)
            self.handed_over += 1
        if name not in self.directory.remote:
            world.declare_remote(name, record.joints, record.position)
            self.directory.remote.add(name)
        orphan = settled and record.owner not in self.directory.membership.live
        if (
            orphan
            and placement.owner(name, self.directory.membership.live, record.pin) == self.me
            and await self._claim(record, revision, self.me)
        ):
            self._adopted[name] = record.owner
            self.adopted += 1

    async def _claim(self, record: state.CharacterRecord, revision: int, owner: str) -> bool:
        """Sets the owner of `record` to `owner` unless someone changed it first."""
        moved = record.model_copy(update={"owner": owner})
        try:
            new = await self.link.buckets["characters"].update(
                state.key(record.name), moved.dump(), last=revision
            )
        except KeyWrongLastSequenceError:
            return False
        self.directory.catalogue[record.name] = (moved, new)
        await self._reconcile(record.name)
        return True

    def _create(self, record: state.CharacterRecord) -> None:
        world = self.world
        if record.name in self.directory.remote:
            self.directory.remote.discard(record.name)
            world.forget_remote(record.name)
        try:
            world.add_character(
                record.name, record.skeleton, record.position, record.rotation, record.profile
            )
        except WorldError as exc:
            log.error("cannot take character %s here: %s", record.name, exc.message)

    async def _end_blocks(self, ended: Callable[[state.BlockRecord], bool]) -> None:
        """Ends each recorded block that `ended` picks with one `interrupted` end, and forgets
        its record: one pass over the blocks bucket, however many characters it covers."""
        async for key, value, _ in self.link.entries("blocks"):
            block = state.BlockRecord.model_validate_json(value)
            if not ended(block):
                continue
            end = fbk.block_end(block.character, block.block, self.world.time, "interrupted")
            self._route([end], self._origin_of(block))
            self.link.delete("blocks", key)

    async def _end_adopted(self) -> None:
        """The blocks of the characters adopted since the last call, as their dead owner left
        them."""
        adopted, self._adopted = self._adopted, {}
        if adopted:
            log.info("adopted %d characters from %s", len(adopted), sorted(set(adopted.values())))
            await self._end_blocks(lambda b: adopted.get(b.character) == b.owner)

    def _origin_of(self, block: state.BlockRecord) -> Origin | None:
        """Where a recorded block's sender is now (None: gone with its node or connection;
        the end still reaches the subscribers)."""
        client: Client | None = None
        if block.gateway == self.me:
            client = self.clients.get(block.client)
        elif block.gateway in self.directory.membership.live:
            client = self.forwarding.proxies.get(block.gateway, block.client, "control")
        if client is None:
            return None
        return Origin(client, block.style, block.request_id, agent=block.agent, msg_id=block.msg_id)

    def _route(self, feedback: list[fbk.Feedback], origin: Origin | None = None) -> None:
        self.router.route(feedback, origin)
