"""A realizer node of a cluster: the characters it owns, and a gateway to all the others.

Every node runs a World with the characters it owns (server.cluster.placement) and serves
websocket clients the same protocol as a single server. What a client sends about a character
another node owns is forwarded to that node (`cmd` subject), which answers through a proxy
(server.cluster.proxy); the block's feedback comes back the same way, and every feedback is also
published (`fb`) to the subscribers of every node. Frames: each node publishes its tick
(`tick`, server.cluster.wire) while others have frame subscribers, and a gateway merges the
latest of every node into its own frame. Gaze targets on another node's characters are
declared in the World (realizer.remote) and fed each tick with the points their owner publishes.

State lives in JetStream (server.cluster.state): a node holds exactly the characters whose
record names it as owner. When membership changes, the node a character should now live on
takes it over by a compare-and-set of its record; when the old owner is gone, the new one ends
each of its blocks recorded in the blocks bucket with one `interrupted` end to its sender.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from typing import Any

import numpy as np
from nats.aio.msg import Msg
from nats.js.errors import KeyWrongLastSequenceError

from realizer import feedback as fbk
from realizer.errors import WorldError
from realizer.snapshot import Snapshot, merge
from realizer.world import World
from server import protocol, vhmsg
from server.cluster import placement, state, wire
from server.cluster.link import Link
from server.cluster.membership import POLL_S, Membership
from server.cluster.peers import WANT_REFRESH_S, PeerTicks, Wants, want_message
from server.cluster.proxy import Proxies, Proxy
from server.routing import Router, message_time
from server.session import Client, Origin

log = logging.getLogger("gaze_realizer.cluster")


class ClusterNode:
    """This node's part of the cluster: see the module docstring."""

    def __init__(self, link: Link, world: World, clients: dict[int, Client], rate: float) -> None:
        self.link = link
        self.me = link.node
        self.world = world
        self.clients = clients
        self.rate = rate  # ticks a second of wall-clock time (the slots of every node)
        self.subjects = link.subjects
        self.membership = Membership(self.me, time.monotonic())
        self.catalogue: dict[str, tuple[state.CharacterRecord, int]] = {}
        self.proxies = Proxies(lambda node, to: link.publish(self.subjects.relay(node), to))
        self.peers = PeerTicks()
        self.wants = Wants()
        self._my_wants = b""
        self._wants_sent = 0.0
        self._layout_id: int | None = None
        self._layout_sent = 0.0
        self._tick_arrived = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        # Set by the server once its parts exist (they are built around the World first).
        self.router: Router | None = None
        self.handle_text: Any = None
        self.submit: Any = None
        # Characters of other nodes declared as gaze targets in our World (realizer.remote).
        self._remote: set[str] = set()
        # Characters whose creation this gateway forwarded, until their record arrives: what
        # the client sends about them next must follow to the same node.
        self._placed: dict[str, str] = {}
        self._was_settled = False
        # The blocks of ours recorded in the blocks bucket (until they end).
        self._blocks: set[tuple[str, str]] = set()
        self.adopted = 0
        self.handed_over = 0

    # ------------------------------------------------------------------ start and stop

    async def start(self) -> None:
        """Connects, reads the shared state, joins, and starts the background tasks."""
        link = self.link
        link.on_reconnected = lambda: self.membership.reconnected(time.monotonic())
        await link.connect()
        subjects = self.subjects
        await link.subscribe(subjects.command(self.me), self._on_command)
        await link.subscribe(subjects.relay(self.me), self._on_relay)
        await link.subscribe(subjects.all_of("fb"), self._on_feedback)
        await link.subscribe(subjects.all_of("tick"), self._on_tick)
        await link.subscribe(subjects.all_of("layout"), self._on_layout)
        await link.subscribe(subjects.wants, self._on_wants)
        await link.subscribe(subjects.pawns, self._on_pawn)
        await self._load_pawns()
        await link.buckets["nodes"].put(state.key(self.me), self.membership.record())
        await self._poll_membership()
        await self._load_characters()
        self._tasks = [
            asyncio.create_task(self._heartbeat(), name="cluster-heartbeat"),
            asyncio.create_task(self._watch_characters(), name="cluster-characters"),
        ]

    async def leave(self) -> None:
        """Hands every character of ours to the node it goes to without us (a clean stop), so
        that the others take them at once instead of after our heartbeat expires."""
        others = self.membership.live - {self.me}
        for name in list(self.world.characters):
            entry = self.catalogue.get(name)
            should = placement.owner(name, others, entry[0].pin if entry else None)
            if entry is None or should is None:
                continue
            try:
                await self._claim(entry[0], entry[1], should)
            except Exception as exc:  # NATS away: they adopt it once our heartbeat expires
                log.warning("could not hand %s over: %s", name, exc)
        try:
            await self.link.buckets["nodes"].delete(state.key(self.me))
        except Exception as exc:
            log.debug("could not leave the nodes bucket: %s", exc)

    async def stop(self) -> None:
        """Leaves: stops the background tasks, then closes the link (after what is queued)."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        await self.link.close()

    # ------------------------------------------------------------------ who owns what

    def owner_of(self, name: str) -> str | None:
        """The node that owns character `name` (None: no character of that name)."""
        if name in self.world.characters:
            return self.me
        entry = self.catalogue.get(name)
        return self._placed.get(name) if entry is None else entry[0].owner

    def remote_owner(self, name: str | None) -> str | None:
        """The other node that owns character `name`, or None (ours, or nobody's)."""
        if name is None:
            return None
        owner = self.owner_of(name)
        return None if owner in (None, self.me) else owner

    def new_owner(self, name: str, pin: str | None) -> str:
        """Where a new character `name` goes (pinned to `pin` when that node is up)."""
        if pin is not None and pin not in self.membership.live:
            raise protocol.ProtocolError(
                "bad_value",
                f"no node {pin!r} in the cluster; nodes: {', '.join(sorted(self.membership.live))}",
            )
        return placement.owner(name, self.membership.live, pin) or self.me

    def known(self) -> set[str]:
        """Every character of the cluster."""
        return set(self.world.characters) | set(self.catalogue)

    def only_character(self) -> str | None:
        """The cluster's one character, if it has exactly one."""
        names = self.known()
        return next(iter(names)) if len(names) == 1 else None

    def remote_scene(self) -> list[dict[str, Any]]:
        """The scene entries of the characters other nodes own (our convention)."""
        out = []
        for record, _ in self.catalogue.values():
            if record.owner == self.me or record.name in self.world.characters:
                continue
            skeleton = record.skeleton if isinstance(record.skeleton, str) else "custom"
            out.append(
                {
                    "name": record.name,
                    "skeleton": skeleton,
                    "profile": record.profile,
                    "position": list(record.position),
                    "rotation": list(record.rotation),
                    "node": record.owner,
                }
            )
        return out

    # ------------------------------------------------------------------ forwarding

    def owner_for(self, client: Client, msg: Any) -> str | None:
        """The other node a protocol message must go to (None: answered here).

        Messages about one character go to its owner; a `character.create` to the node the
        placement picks (or its pin), unless a gateway forwarded it here already.
        """
        match msg:
            case protocol.CharacterCreate():
                if isinstance(client, Proxy):
                    return None  # the gateway placed it here
                owner = self.owner_of(msg.name) or self.new_owner(msg.name, msg.node)
                if owner != self.me:
                    self._placed.setdefault(msg.name, owner)
                    return owner
                return None
            case protocol.CharacterRemove() | protocol.CharacterMove():
                return self.remote_owner(msg.name)
            case protocol.PoseSet() | protocol.SkeletonRequest():
                return self.remote_owner(msg.character)
        return None

    def forward_message(self, client: Client, text: str, owner: str) -> None:
        """Sends a protocol message of `client` about a character `owner` owns."""
        self._forward(owner, client, {"k": "msg", "t": text})

    def forward_submit(
        self, client: Client, text: str, character: str, origin: Origin, owner: str
    ) -> None:
        """Sends a BML block of `client` for a character `owner` owns."""
        self._forward(
            owner,
            client,
            {
                "k": "submit",
                "t": text,
                "ch": character,
                "o": [origin.style, origin.request_id, origin.agent, origin.msg_id],
            },
        )

    def _forward(self, owner: str, client: Client, body: dict[str, Any]) -> None:
        if owner not in self.membership.live:
            raise protocol.ProtocolError(
                "node_unavailable",
                f"the node {owner!r} that owns this character is not up; its characters move "
                "to another node within a few seconds: try again then",
                body.get("o", [None, None])[1],
            )
        gateway, number = self._sender(client)
        body.update(g=gateway, c=number, s=client.scope.value)
        self.link.publish(self.subjects.command(owner), json.dumps(body).encode())

    def _sender(self, client: Client) -> tuple[str, int]:
        """The node and number of the client behind `client` (a proxy's is another node's)."""
        if isinstance(client, Proxy):
            return client.gateway, client.remote
        return self.me, client.number

    def client_gone(self, client: Client) -> None:
        """A local client closed: the owners forget its proxies."""
        body = json.dumps({"k": "gone", "g": self.me, "c": client.number}).encode()
        for node in self.membership.live - {self.me}:
            self.link.publish(self.subjects.command(node), body)

    def _on_command(self, msg: Msg) -> None:
        body = json.loads(msg.data)
        gateway, number = str(body["g"]), int(body["c"])
        if body["k"] == "gone":
            proxy = self.proxies.pop(gateway, number)
            if proxy is not None and self.router is not None:
                self.router.forget(proxy)
            return
        proxy = self.proxies.get(gateway, number, str(body["s"]))
        text = str(body["t"])
        if body["k"] == "msg":
            self.handle_text(proxy, text)
            return
        style, request_id, agent, msg_id = body["o"]
        origin = Origin(proxy, style, request_id, agent=agent, msg_id=msg_id)
        try:
            self.submit(proxy, text, str(body["ch"]), origin, time.monotonic())
        except protocol.ProtocolError as exc:
            # Answered as the gateway would have answered its client (server.vh_lines too).
            if style == "vh":
                proxy.outbox.send(vhmsg.ended(agent, msg_id, "error", exc.message))
            else:
                proxy.send_json(protocol.error(exc.request_id, exc.code, exc.message))

    def _on_relay(self, msg: Msg) -> None:
        body = json.loads(msg.data)
        client = self.clients.get(int(body["c"]))
        if client is None:
            return
        text = str(body["t"])
        if text.startswith('{"type":"feedback"') and self.router is not None:
            character = json.loads(text)["character"]
            if self.router.follows(client, character):
                return  # it has this feedback from the owner's feedback subject
        client.outbox.send(text)

    # ------------------------------------------------------------------ owner-side records

    def record_character(self, name: str, pin: str | None = None) -> None:
        """Writes (or rewrites) the record of our character `name` from the World."""
        world = self.world
        scene = next(c for c in world.scene()["characters"] if c["name"] == name)
        avatar = world.avatar(name)
        skeleton: str | dict[str, Any]
        if avatar is not None:
            skeleton = avatar.to_json()
        elif scene["skeleton"] in ("custom", "avatar"):
            skeleton = world.skeleton(name).to_json()
        else:
            skeleton = scene["skeleton"]
        old = self.catalogue.get(name)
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
        self.catalogue[name] = (record, old[1] if old else 0)
        self.link.put("characters", state.key(name), record.dump())

    def character_moved(self, name: str) -> None:
        """Our character moved: its record follows (an adopter recreates it there)."""
        self.record_character(name)

    def character_removed(self, name: str) -> None:
        """Our character was removed: so is its record."""
        self.catalogue.pop(name, None)
        self.link.delete("characters", state.key(name))

    def pawn_changed(self, name: str) -> None:
        """A pawn was set or removed here: every node and the pawns bucket learn it."""
        pawns = self.world.pawns
        if name in pawns:
            scene = {p["name"]: p for p in self.world.scene()["pawns"]}[name]
            record = state.PawnRecord(
                name=name, position=tuple(scene["position"]), rotation=tuple(scene["rotation"])
            )
            payload = json.dumps({"from": self.me, "set": record.model_dump()}).encode()
            self.link.put("pawns", state.key(name), record.dump())
        else:
            payload = json.dumps({"from": self.me, "remove": name}).encode()
            self.link.delete("pawns", state.key(name))
        self.link.publish(self.subjects.pawns, payload)

    def _on_pawn(self, msg: Msg) -> None:
        body = json.loads(msg.data)
        if body["from"] == self.me:
            return
        if "set" in body:
            record = state.PawnRecord.model_validate(body["set"])
            self.world.set_pawn(record.name, record.position, record.rotation)
        elif body["remove"] in self.world.pawns:
            self.world.remove_pawn(body["remove"])

    def block_accepted(self, character: str, block_id: str, origin: Origin) -> None:
        """A block of ours was accepted: recorded until it ends, for an adopter to end it."""
        gateway, number = self._sender(origin.client)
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

    def feedback_out(self, messages: list[tuple[str, str]]) -> None:
        """Our characters' feedback (character, JSON message) for every node's subscribers."""
        if len(self.membership.live) > 1:
            self.link.publish(self.subjects.feedback(self.me), json.dumps(messages).encode())

    def _on_feedback(self, msg: Msg) -> None:
        node = msg.subject.rsplit(".", 1)[-1]
        if node == self.me or self.router is None:
            return
        for character, message in json.loads(msg.data):
            self.router.deliver(character, message)

    # ------------------------------------------------------------------ ticks

    def slot(self) -> int:
        """The wall-clock tick every node is on now."""
        return round(time.time() * self.rate)

    def before_tick(self) -> None:
        """Feeds the World the latest points of the remote targets its gazes name."""
        keys, points = self.peers.points()
        if keys:
            self.world.update_remote(keys, points)

    def after_tick(self, frames_wanted: bool) -> None:
        """Publishes what the others want of this tick, and this node's own wants."""
        now = time.monotonic()
        self.wants.expire(now)
        point_keys = self.wants.point_keys()
        send_frame = bool(self.wants.frames)
        if send_frame or point_keys:
            snapshot = self.world.snapshot()
            if send_frame:
                self._send_layout(snapshot, now)
            points = np.zeros((0, 3))
            if point_keys:
                points, found = self.world.points(point_keys)
                point_keys = [k for k, f in zip(point_keys, found.tolist(), strict=True) if f]
                points = points[found]
            chunks = wire.encode_tick(
                self.me,
                self.slot(),
                snapshot if send_frame else None,
                self._layout_id or 0,
                (point_keys, points),
                self.link.max_payload,
            )
            for chunk in chunks:
                self.link.publish(self.subjects.tick(self.me), chunk)
        self._send_wants(frames_wanted, now)

    def _send_layout(self, snapshot: Snapshot, now: float) -> None:
        layout_id, payload = wire.encode_layout(snapshot)
        if layout_id != self._layout_id or now - self._layout_sent >= WANT_REFRESH_S:
            self._layout_id = layout_id
            self._layout_sent = now
            self.link.publish(self.subjects.layout(self.me), payload)

    def _send_wants(self, frames: bool, now: float) -> None:
        points: dict[str, list[str]] = {}
        for key in sorted(self.world.remote_wanted()):
            owner = self.owner_of(key.split(":", 1)[0])
            if owner is not None and owner != self.me:
                points.setdefault(owner, []).append(key)
        message = want_message(self.me, frames, points)
        if message != self._my_wants or now - self._wants_sent >= WANT_REFRESH_S:
            self._my_wants = message
            self._wants_sent = now
            self.link.publish(self.subjects.wants, message)

    def _on_wants(self, msg: Msg) -> None:
        self.wants.take(msg.data, self.me, time.monotonic())

    def _on_tick(self, msg: Msg) -> None:
        node = msg.subject.rsplit(".", 1)[-1]
        if node != self.me and self.peers.take_chunk(node, msg.data) is not None:
            self._tick_arrived.set()

    def _on_layout(self, msg: Msg) -> None:
        node = msg.subject.rsplit(".", 1)[-1]
        if node != self.me:
            self.peers.take_layout(node, msg.data)

    def snapshot(self, local: Snapshot) -> Snapshot:
        """This tick's frame of the whole cluster: ours, then every other node's latest."""
        remote = self.peers.snapshots()
        if not remote:
            return local
        return merge([local, *remote], local.tick, local.time)

    async def wait_peers(self, slot: int, within: float) -> None:
        """Waits (at most `within` s) until every node that owns characters has sent its tick
        of `slot`, so that the merged frame shows them all at the same tick."""
        owners = {r.owner for r, _ in self.catalogue.values()} - {self.me}
        owners &= self.membership.live
        deadline = time.monotonic() + within
        while any((self.peers.slot(n) or -1) < slot for n in owners):
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._tick_arrived.clear()
            try:
                async with asyncio.timeout(left):
                    await self._tick_arrived.wait()
            except TimeoutError:
                return

    # ------------------------------------------------------------------ membership

    async def _heartbeat(self) -> None:
        nodes = self.link.buckets["nodes"]
        beat = 0.0
        while True:
            await asyncio.sleep(POLL_S)
            now = time.monotonic()
            if now - beat >= state.NODE_HEARTBEAT_S:
                try:
                    await nodes.put(state.key(self.me), self.membership.record())
                    beat = now
                except Exception as exc:
                    log.debug("heartbeat failed: %s", exc)
            try:
                await self._poll_membership()
            except Exception as exc:
                log.debug("membership read failed: %s", exc)

    async def _poll_membership(self) -> None:
        keys = await self.link.keys("nodes")
        joined, left = self.membership.update((state.name_of(k) for k in keys), time.monotonic())
        for node in left:
            log.info("node %s left the cluster", node)
            self.peers.forget(node)
            self.wants.forget(node)
            if self.router is not None:
                for proxy in self.proxies.pop_gateway(node):
                    self.router.forget(proxy)
        for node in joined:
            log.info("node %s joined the cluster", node)
        settled = self.membership.settled(time.monotonic())
        if joined or left or (settled and not self._was_settled):
            await self._reconcile_all()
        self._was_settled = settled

    # ------------------------------------------------------------------ characters

    async def _load_pawns(self) -> None:
        bucket = self.link.buckets["pawns"]
        for key in await self.link.keys("pawns"):
            try:
                entry = await bucket.get(key)
            except Exception:
                continue
            if entry.value:
                record = state.PawnRecord.model_validate_json(entry.value)
                if record.name not in self.world.pawns:
                    self.world.set_pawn(record.name, record.position, record.rotation)

    async def _load_characters(self) -> None:
        bucket = self.link.buckets["characters"]
        for key in await self.link.keys("characters"):
            try:
                entry = await bucket.get(key)
            except Exception:
                continue
            if entry.value:
                self._take_record(entry.value, entry.revision or 0)
        await self._reconcile_all()

    async def _watch_characters(self) -> None:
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
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # NATS went away: watch again once it is back
                log.debug("character watch ended: %s", exc)
                await asyncio.sleep(POLL_S)

    def _take_record(self, value: bytes, revision: int) -> None:
        record = state.CharacterRecord.model_validate_json(value)
        old = self.catalogue.get(record.name)
        if old is not None and old[1] > revision > 0:
            return
        self.catalogue[record.name] = (record, revision)
        self._placed.pop(record.name, None)
        if old is None and record.owner != self.me and self.router is not None:
            created = protocol.character_created(record.name, message_time(self.world))
            self.router.tell_named(self.clients.values(), record.name, created)

    def _record_gone(self, name: str) -> None:
        old = self.catalogue.pop(name, None)
        if name in self._remote:
            self._remote.discard(name)
            self.world.forget_remote(name)
        if old is not None and old[0].owner != self.me and self.router is not None:
            removed = protocol.character_removed(name, message_time(self.world))
            self.router.tell_named(self.clients.values(), name, removed)

    async def _reconcile_all(self) -> None:
        for name in list(self.catalogue):
            await self._reconcile(name)

    async def _reconcile(self, name: str) -> None:
        """Brings character `name` here or away as its record and the membership say."""
        entry = self.catalogue.get(name)
        if entry is None:
            return
        record, revision = entry
        world = self.world
        here = name in world.characters
        settled = self.membership.settled(time.monotonic())
        if record.owner == self.me:
            if not here:
                self._create(record)
            should = placement.owner(name, self.membership.live, record.pin)
            if settled and should is not None and should != self.me:
                await self._claim(record, revision, should)  # a node joined: hand it over
            return
        if here:
            # Its record names another node now (we handed it over): it ends here.
            self._route(world.remove_character(name))
            self.handed_over += 1
        if name not in self._remote:
            world.declare_remote(name, record.joints, record.position)
            self._remote.add(name)
        orphan = settled and record.owner not in self.membership.live
        if (
            orphan
            and placement.owner(name, self.membership.live, record.pin) == self.me
            and await self._claim(record, revision, self.me)
        ):
            await self._interrupt_blocks(name, record.owner)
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
        self.catalogue[record.name] = (moved, new)
        await self._reconcile(record.name)
        return True

    def _create(self, record: state.CharacterRecord) -> None:
        world = self.world
        if record.name in self._remote:
            self._remote.discard(record.name)
            world.forget_remote(record.name)
        try:
            world.add_character(
                record.name, record.skeleton, record.position, record.rotation, record.profile
            )
        except WorldError as exc:
            log.error("cannot take character %s here: %s", record.name, exc.message)

    async def _interrupt_blocks(self, name: str, dead: str) -> None:
        """Ends each recorded block of `name` (run by `dead`) with one `interrupted` end."""
        bucket = self.link.buckets["blocks"]
        for key in await self.link.keys("blocks", [state.blocks_of(name)]):
            try:
                entry = await bucket.get(key)
            except Exception:
                continue
            if not entry.value:
                continue
            block = state.BlockRecord.model_validate_json(entry.value)
            if block.owner != dead:
                continue
            end = fbk.block_end(name, block.block, self.world.time, "interrupted")
            self._route([end], self._origin_of(block))
            self.link.delete("blocks", key)

    def _origin_of(self, block: state.BlockRecord) -> Origin | None:
        """Where a recorded block's sender is now (None: gone with its node or connection;
        the end still reaches the subscribers)."""
        client: Client | None = None
        if block.gateway == self.me:
            client = self.clients.get(block.client)
        elif block.gateway in self.membership.live:
            client = self.proxies.get(block.gateway, block.client, "control")
        if client is None:
            return None
        return Origin(client, block.style, block.request_id, agent=block.agent, msg_id=block.msg_id)

    def _route(self, feedback: list[fbk.Feedback], origin: Origin | None = None) -> None:
        if self.router is not None:
            self.router.route(feedback, origin)

    # ------------------------------------------------------------------ status

    def health(self) -> dict[str, Any]:
        """The cluster view of GET /healthz."""
        owners: dict[str, int] = {}
        for record, _ in self.catalogue.values():
            owners[record.owner] = owners.get(record.owner, 0) + 1
        return {
            "node": self.me,
            "nodes": sorted(self.membership.live),
            "characters": len(self.known()),
            "owned": len(self.world.characters),
            "by_node": owners,
            "proxies": len(self.proxies),
            "adopted": self.adopted,
            "handed_over": self.handed_over,
            "dropped_messages": self.link.dropped,
            "bad_ticks": self.peers.errors,
        }
