"""Messages about characters another node owns: forwarded there by the gateway that got them,
answered there through a proxy of the sender (server.cluster.proxy), and the answers relayed
back to the sender by its gateway.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nats.aio.msg import Msg

from server import protocol, vhmsg
from server.cluster.directory import Directory
from server.cluster.link import Link
from server.cluster.proxy import Proxies, Proxy
from server.cluster.routes import Routes
from server.session import Client, Origin

log = logging.getLogger("gaze_realizer.cluster")

# A forwarded message its owner has not acknowledged in this long failed. Longer than NATS takes
# to restart, so that a message held in the reconnect buffer is not reported lost and then run.
ACK_TIMEOUT_S = 5.0


@dataclass
class Unacknowledged:
    owner: str
    deadline: float  # time.monotonic()
    failed: Callable[[], None]


# A Dispatcher's handle_text, a Submission's submit (server.dispatch, server.submission).
HandleText = Callable[[Client, str], None]
Submit = Callable[[Client, str, str | None, Origin, float], None]


class Forwarding:
    """This node's forwarding, as a gateway and as an owner."""

    def __init__(
        self,
        directory: Directory,
        link: Link,
        clients: dict[int, Client],
        router: Routes,
        handle_text: HandleText,
        submit: Submit,
    ) -> None:
        self.directory = directory
        self.me = directory.me
        self.link = link
        self.subjects = link.subjects
        self.clients = clients
        self.router = router
        self.handle_text = handle_text
        self.submit = submit
        self.proxies = Proxies(lambda node, to: link.publish(self.subjects.relay(node), to))
        # Forwarded messages not yet acknowledged by their owner, by sequence number.
        self._sequence = 0
        self._unacknowledged: dict[int, Unacknowledged] = {}

    async def subscribe(self) -> None:
        """Takes the commands for our characters and the relays for our clients."""
        await self.link.subscribe(self.subjects.command(self.me), self._on_command)
        await self.link.subscribe(self.subjects.relay(self.me), self._on_relay)
        await self.link.subscribe(self.subjects.ack(self.me), self._on_ack)

    def forget_gateway(self, node: str) -> None:
        """A node gone: the proxies of its clients go."""
        for proxy in self.proxies.pop_gateway(node):
            self.router.forget(proxy)

    def owner_for(self, client: Client, msg: Any) -> str | None:
        """The other node a protocol message must go to (None: answered here).

        Messages about one character go to its owner; a `character.create` to the node the
        placement picks (or its pin), unless a gateway forwarded it here already.
        """
        match msg:
            case protocol.CharacterCreate():
                if isinstance(client, Proxy):
                    return None  # the gateway placed it here
                known = self.directory.owner_of(msg.name)
                owner = known or self.directory.new_owner(msg.name, msg.node)
                if owner != self.me:
                    self.directory.place(msg.name, owner)
                    return owner
                return None
            case protocol.CharacterRemove() | protocol.CharacterMove():
                return self.directory.remote_owner(msg.name)
            case protocol.PoseSet() | protocol.SkeletonRequest():
                return self.directory.remote_owner(msg.character)
        return None

    def forward_message(self, client: Client, text: str, owner: str, request_id: Any) -> None:
        """Sends a protocol message of `client` about a character `owner` owns."""

        def failed(why: str) -> None:
            client.send_json(protocol.error(request_id, "node_unavailable", why))

        self._forward(owner, client, {"k": "msg", "t": text}, failed)

    def forward_submit(
        self, client: Client, text: str, character: str, origin: Origin, owner: str
    ) -> None:
        """Sends a BML block of `client` for a character `owner` owns."""

        def failed(why: str) -> None:
            if origin.style == "vh":
                client.outbox.send(vhmsg.ended(origin.agent, origin.msg_id, "error", why))
            else:
                client.send_json(protocol.error(origin.request_id, "node_unavailable", why))

        body = {
            "k": "submit",
            "t": text,
            "ch": character,
            "o": [origin.style, origin.request_id, origin.agent, origin.msg_id],
        }
        self._forward(owner, client, body, failed)

    def _forward(
        self, owner: str, client: Client, body: dict[str, Any], failed: Callable[[str], None]
    ) -> None:
        """Sends `body` to `owner`, which acknowledges it; `failed` says why to the client
        when no acknowledgement comes (the owner died: its characters move within seconds)."""
        why = (
            f"the node {owner!r} that owns this character is not answering; its characters "
            "move to another node within a few seconds: try again then"
        )
        if owner not in self.directory.membership.live:
            failed(why)
            return
        gateway, number = self.sender(client)
        self._sequence += 1
        self._unacknowledged[self._sequence] = Unacknowledged(
            owner, time.monotonic() + ACK_TIMEOUT_S, lambda: failed(why)
        )
        body.update(g=gateway, c=number, s=client.scope.value, q=self._sequence)
        self.link.publish(
            self.subjects.command(owner), json.dumps(body).encode(), self.subjects.ack(self.me)
        )

    def _on_ack(self, msg: Msg) -> None:
        if not msg.data:
            # NATS's "no responders" status: the owner is gone. Which message it answers it
            # does not say; that one fails when the owner leaves the membership.
            return
        self._unacknowledged.pop(int(msg.data), None)

    def expire(self, now: float, gone: frozenset[str] = frozenset()) -> None:
        """Fails the forwarded messages whose acknowledgement is overdue, and all those sent to
        the nodes `gone`."""
        late = [
            seq for seq, u in self._unacknowledged.items() if u.deadline < now or u.owner in gone
        ]
        for seq in late:
            self._unacknowledged.pop(seq).failed()

    def sender(self, client: Client) -> tuple[str, int]:
        """The node and number of the client behind `client` (a proxy's is another node's)."""
        if isinstance(client, Proxy):
            return client.gateway, client.remote
        return self.me, client.number

    def client_gone(self, client: Client) -> None:
        """A local client closed: the owners forget its proxies (after its last messages:
        the notice goes in the same ordered queue)."""
        body = json.dumps({"k": "gone", "g": self.me, "c": client.number}).encode()
        for node in self.directory.membership.live - {self.me}:
            self.link.publish(self.subjects.command(node), body)

    def _on_command(self, msg: Msg) -> None:
        body = json.loads(msg.data)
        gateway, number = str(body["g"]), int(body["c"])
        if msg.reply and "q" in body:  # taken: the gateway stops waiting for it to fail
            self.link.publish(msg.reply, str(int(body["q"])).encode())
        if body["k"] == "gone":
            proxy = self.proxies.pop(gateway, number)
            if proxy is not None:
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
        except Exception:
            log.exception("a block forwarded by %s failed", gateway)
            proxy.send_json(
                protocol.error(request_id, "internal", "the server failed on this message")
            )

    def _on_relay(self, msg: Msg) -> None:
        body = json.loads(msg.data)
        client = self.clients.get(int(body["c"]))
        if client is None:
            return
        text = str(body["t"])
        if text.startswith('{"type":"feedback"'):
            character = json.loads(text)["character"]
            if self.router.follows(client, character):
                return  # it has this feedback from the owner's feedback subject
        client.outbox.send(text)
