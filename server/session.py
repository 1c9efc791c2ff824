"""What the server keeps per websocket connection: its Client record, the Subscription it holds,
and the Origin of each block it submitted.

Plain records, shared by the modules that handle a connection (server.connections), answer its
messages (server.dispatch) and route feedback and frames to it (server.routing).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.server import ServerConnection

from server import auth, encoding, interest, outbox
from server.limits import ClientBudget


@dataclass
class Subscription:
    characters: frozenset[str] | None
    frames: str
    feedback: bool
    coords: str
    binary_version: int = 1
    region: interest.Region | None = None
    max_rate: float | None = None
    # The rate-capped slot of the last tick offered (server.interest.phase).
    phase: int | None = None
    # The characters it was last told are in its region (region.enter, region.leave).
    in_region: frozenset[str] = frozenset()


@dataclass
class Client:
    number: int
    connection: ServerConnection
    outbox: outbox.Outbox
    authenticated: bool
    subscription: Subscription | None = None
    scope: auth.Scope = auth.Scope.CONTROL  # once authenticated
    address: str = ""  # the peer's IP address
    waiting: bool = False  # counted among the connections waiting to authenticate
    # The schema this client was last sent: a binary subscriber is sent the current one before
    # its first frame and again whenever it changes, so it never reads a frame with a stale one.
    schema_sent: encoding.Schema | None = None
    # Its message and bulk-reply rates (server.limits), from its first message on.
    budget: ClientBudget | None = None

    def send_json(self, message: dict[str, Any]) -> None:
        self.outbox.send(json.dumps(message, separators=(",", ":")))


@dataclass
class Origin:
    """Who submitted a block, and how it wants to hear about it."""

    client: Client
    style: str  # "json" or "vh"
    request_id: Any = None
    agent: str = ""
    msg_id: str = ""
    warnings: list[str] = field(default_factory=list)
