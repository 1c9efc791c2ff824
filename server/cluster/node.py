"""A realizer node of a cluster: the characters it owns, and a gateway to all the others.

Every node runs a World with the characters it owns (server.cluster.placement) and serves
websocket clients the same protocol as a single server. What a client sends about a character
another node owns goes to that node and its answers come back (server.cluster.forwarding);
every feedback is also published (`fb`) to the subscribers of every node. Frames: each node
publishes its tick (`tick`, server.cluster.wire) while others have frame subscribers, and a
gateway merges the latest of every node into its own frame, waiting (briefly) for the other
nodes' ticks of the same wall-clock slot. Gaze targets on another node's characters are
declared in the World (realizer.remote) and fed each tick with the points their owner
publishes (server.cluster.peers). Pawns are set on every node. Which characters a node holds
follows their records in JetStream (server.cluster.ownership).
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

from realizer.scene import populate
from realizer.snapshot import Snapshot, merge
from realizer.world import World
from server.cluster import placement, state, wire
from server.cluster.directory import Directory
from server.cluster.forwarding import Forwarding, HandleText, Submit
from server.cluster.link import Link
from server.cluster.membership import POLL_S, Membership
from server.cluster.ownership import Ownership
from server.cluster.peers import WANT_REFRESH_S, PeerTicks, Wants, want_message
from server.cluster.routes import Routes
from server.session import Client

log = logging.getLogger("gaze_realizer.cluster")


class ClusterNode:
    """This node's part of the cluster: see the module docstring."""

    def __init__(
        self,
        link: Link,
        world: World,
        clients: dict[int, Client],
        rate: float,
        router: Routes,
        handle_text: HandleText,
        submit: Submit,
    ) -> None:
        self.link = link
        self.me = link.node
        self.world = world
        self.rate = rate  # ticks a second of wall-clock time (the slots of every node)
        self.subjects = link.subjects
        self.router = router
        self.membership = Membership(self.me, time.monotonic())
        self.directory = Directory(world, self.membership)
        self.forwarding = Forwarding(self.directory, link, clients, router, handle_text, submit)
        self.ownership = Ownership(self.directory, link, clients, router, self.forwarding)
        self.peers = PeerTicks()
        self.wants = Wants()
        self._my_wants = b""
        self._wants_sent = 0.0
        self._layout_id: int | None = None
        self._layout_sent = 0.0
        self._tick_arrived = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self.slot = 0  # of the tick being run (set_slot)

    # ------------------------------------------------------------------ start and stop

    async def start(self) -> None:
        """Connects, reads the shared state, joins, and starts the background tasks."""
        link = self.link
        link.on_reconnected = lambda: self.membership.reconnected(time.monotonic())
        await link.connect()
        subjects = self.subjects
        await self.forwarding.subscribe()
        await link.subscribe(subjects.all_of("fb"), self._on_feedback)
        await link.subscribe(subjects.all_of("tick"), self._on_tick)
        await link.subscribe(subjects.all_of("layout"), self._on_layout)
        await link.subscribe(subjects.wants, self._on_wants)
        await link.subscribe(subjects.pawns, self._on_pawn)
        await self._load_pawns()
        await link.buckets["nodes"].put(state.key(self.me), self.membership.record())
        await self._poll_membership()
        await self.ownership.load()
        self._tasks = [
            asyncio.create_task(self._heartbeat(), name="cluster-heartbeat"),
            asyncio.create_task(self._watch_membership(), name="cluster-membership"),
            asyncio.create_task(self.ownership.watch(), name="cluster-characters"),
        ]

    def populate(self, scene: dict[str, Any]) -> None:
        """A scene (the demo's) in the cluster: its pawns on every node, each of its characters
        created by the node it places on unless the cluster has it already."""
        pawns = [p for p in scene.get("pawns", []) if p["name"] not in self.world.pawns]
        populate(self.world, {"pawns": pawns})
        for entry in pawns:
            self.pawn_changed(entry["name"])
        for entry in scene.get("characters", []):
            name = entry["name"]
            owner = placement.owner(name, self.membership.live)
            if self.directory.owner_of(name) is None and owner == self.me:
                populate(self.world, {"characters": [entry]})
                self.ownership.record_character(name)

    async def leave(self) -> None:
        """Hands our characters over and leaves the nodes bucket (a clean stop)."""
        await self.ownership.hand_over()
        try:
            await self.link.buckets["nodes"].delete(state.key(self.me))
        except Exception as exc:
            log.debug("could not leave the nodes bucket: %s", exc)

    async def stop(self) -> None:
        """Stops the background tasks, then closes the link (after what is queued)."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        await self.link.close()

    # ------------------------------------------------------------------ pawns and feedback

    def pawn_changed(self, name: str) -> None:
        """A pawn was set or removed here: every node and the pawns bucket learn it."""
        pawns = self.world.pawns
        if name in pawns:
            scene = self.world.scene_pawn(name)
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

    async def _load_pawns(self) -> None:
        async for _, value, _ in self.link.entries("pawns"):
            record = state.PawnRecord.model_validate_json(value)
            if record.name not in self.world.pawns:
                self.world.set_pawn(record.name, record.position, record.rotation)

    def feedback_out(self, messages: list[tuple[str, str]]) -> None:
        """Our characters' feedback (character, JSON message) for every node's subscribers."""
        if len(self.membership.live) > 1:
            self.link.publish(self.subjects.feedback(self.me), json.dumps(messages).encode())

    def _on_feedback(self, msg: Msg) -> None:
        node = msg.subject.rsplit(".", 1)[-1]
        if node == self.me:
            return
        for character, message in json.loads(msg.data):
            self.router.deliver(character, message)

    # ------------------------------------------------------------------ ticks

    def set_slot(self, late: float) -> None:
        """The tick about to run is the one due `late` seconds ago: its wall-clock slot, the
        index every node gives the tick due at the same instant (they tick at k / rate)."""
        self.slot = round((time.time() - late) * self.rate)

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
                self.slot,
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
            owner = self.directory.owner_of(key.split(":", 1)[0])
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
        """Waits (at most `within` s) until every live node whose latest frame had characters
        has sent its tick of `slot`, so that the merged frame shows them all at the same tick."""
        owners = self.peers.owners() & self.membership.live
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
        """Writes this node's heartbeat every `NODE_HEARTBEAT_S`. A task of its own: on a
        loaded node a membership read takes seconds, and a heartbeat behind it would expire."""
        nodes = self.link.buckets["nodes"]
        while True:
            await asyncio.sleep(state.NODE_HEARTBEAT_S)
            try:
                await nodes.put(state.key(self.me), self.membership.record())
            except Exception as exc:
                log.debug("heartbeat failed: %s", exc)

    async def _watch_membership(self) -> None:
        """Fails overdue forwarded messages and reads the membership, every `POLL_S`."""
        while True:
            await asyncio.sleep(POLL_S)
            self.forwarding.expire(time.monotonic())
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
            self.forwarding.forget_gateway(node)
        # What was sent to a node that left fails now, before its characters are adopted.
        self.forwarding.expire(time.monotonic(), left)
        for node in joined:
            log.info("node %s joined the cluster", node)
        if self.ownership.settle(time.monotonic()) or joined or left:
            await self.ownership.reconcile_all()

    # ------------------------------------------------------------------ status

    def health(self) -> dict[str, Any]:
        """The cluster view of GET /healthz."""
        owners: dict[str, int] = {}
        for record, _ in self.directory.catalogue.values():
            owners[record.owner] = owners.get(record.owner, 0) + 1
        return {
            "node": self.me,
            "nodes": sorted(self.membership.live),
            "characters": len(self.directory.known()),
            "owned": len(self.world.characters),
            "by_node": owners,
            "proxies": len(self.forwarding.proxies),
            "adopted": self.ownership.adopted,
            "handed_over": self.ownership.handed_over,
            "dropped_messages": self.link.dropped,
            "bad_ticks": self.peers.errors,
        }
