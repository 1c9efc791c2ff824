"""A client of another node, as the owner of its characters sees it.

A gateway forwards what its client sends about a character it does not own to the owner, which
answers it as it would a client of its own: through a `Proxy`, whose outbox publishes each
reply, error and feedback to the gateway (the relay subject), which hands it to the real
client. So every rule of server.dispatch and server.submission holds for a client of any node,
and the origin of a block submitted through a gateway is that proxy.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from server import auth
from server.session import Client


class RelayOutbox:
    """An outbox that publishes to a gateway's relay subject: `{"c": client, "t": text}`."""

    closed = False

    def __init__(self, publish: Callable[[bytes], None], client: int) -> None:
        self._publish = publish
        self._client = client

    def send(self, text: str) -> None:
        """Relays `text` to the client."""
        self._publish(json.dumps({"c": self._client, "t": text}, separators=(",", ":")).encode())


@dataclass
class Proxy(Client):
    """Client `remote` of node `gateway`; numbered below zero here, apart from local clients."""

    gateway: str = ""
    remote: int = 0


class Proxies:
    """The proxies of the clients of other nodes, made on their first forwarded message."""

    def __init__(self, relay: Callable[[str, bytes], None]) -> None:
        self._relay = relay  # (gateway, payload) -> published on that gateway's relay subject
        self._by_origin: dict[tuple[str, int], Proxy] = {}
        self._next = -1

    def get(self, gateway: str, client: int, scope: str) -> Proxy:
        """The proxy of `client` of `gateway` (authenticated there, with `scope`)."""
        proxy = self._by_origin.get((gateway, client))
        if proxy is None:
            outbox: Any = RelayOutbox(lambda payload: self._relay(gateway, payload), client)
            proxy = Proxy(
                number=self._next,
                connection=None,  # type: ignore[arg-type]  # it has none: it relays
                outbox=outbox,
                authenticated=True,
                gateway=gateway,
                remote=client,
            )
            self._next -= 1
            self._by_origin[(gateway, client)] = proxy
        proxy.scope = auth.Scope(scope)
        return proxy

    def pop(self, gateway: str, client: int) -> Proxy | None:
        """Forgets the proxy of a client that is gone (None: it had none)."""
        return self._by_origin.pop((gateway, client), None)

    def pop_gateway(self, gateway: str) -> list[Proxy]:
        """Forgets every proxy of a node that is gone."""
        gone = [p for (g, _), p in self._by_origin.items() if g == gateway]
        for proxy in gone:
            del self._by_origin[(gateway, proxy.remote)]
        return gone

    def __len__(self) -> int:
        return len(self._by_origin)
