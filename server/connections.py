"""Connections and who may make them: the handshake (origin policy, tokens, client limits,
judged by server.auth; docs/security.md), each websocket's lifetime from `hello` to its
goodbye, and the token rules applied to every message it sends.

The clients table is the server's (server.app); this module adds a connection to it, counts it
among the authenticated ones or those waiting to be, and takes it out again when it goes.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import logging
import math
import time
from collections.abc import Callable
from http import HTTPStatus
from typing import Any
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import ServerConnection
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from server import auth, metrics, outbox, protocol
from server.config import ServerConfig
from server.endpoints import HttpEndpoints
from server.latency import LatencyStats
from server.routing import Router
from server.session import Client

log = logging.getLogger("gaze_realizer.server")

# How long one client's messages, already received, are answered before the others get a turn.
BURST_S = 0.002

# Answers one text frame from a client, received at the given time.monotonic().
OnText = Callable[[Client, str, float], None]


class Connections:
    """The access gate, and every connection's life in the clients table."""

    def __init__(
        self,
        config: ServerConfig,
        clients: dict[int, Client],
        router: Router,
        endpoints: HttpEndpoints,
        server_metrics: metrics.ServerMetrics,
        latency: LatencyStats | None,
    ) -> None:
        self._config = config
        self._clients = clients
        self._router = router
        self._endpoints = endpoints
        self._metrics = server_metrics
        self._latency = latency
        self.gate = auth.Gate(
            auth.Tokens(config.token, config.watch_token), config.origins, config.max_clients
        )
        self._numbers = itertools.count(1)
        self.dropped = 0  # clients dropped by their Outbox (stuck, or too far behind)
        # Frames counted by the Outboxes of clients that have gone.
        self._frames_gone = [0, 0]

    # ---------------------------------------------------------------- the handshake

    def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        """An HTTP request's answer, or None to let a websocket handshake proceed."""
        gate = self.gate
        endpoints = self._endpoints
        page = endpoints.page(request)
        # Every request but the viewer's passes the origin policy first
        # (server.auth.origin_allowed). The viewer's page and modules hold nothing secret: a
        # browser fetches module scripts with an Origin header even from the page's own site,
        # which the policy refuses when that site's name is not listed, and the page then
        # says which --origin would admit it.
        if page is None:
            origin, host = request.headers.get("Origin"), request.headers.get("Host")
            refusal = gate.origin_refusal(origin, host)
            if refusal is not None:
                return _refuse(connection, refusal)
        url = urlsplit(request.path)
        response = endpoints.public(connection, url.path)
        if response is not None:
            return response
        address = _address_of(connection)
        scope = gate.handshake_scope(address, parse_qs(url.query).get("token"))
        if isinstance(scope, auth.Refusal):
            return _refuse(connection, scope)
        if page is not None:
            return page  # no token asked: a wrong one is refused, as on the websocket
        response = endpoints.guarded(connection, url.path, scope)
        if response is not None:
            return response
        refusal = gate.admission_refusal(address, scope, self.authenticated())
        return None if refusal is None else _refuse(connection, refusal)

    def authenticated(self) -> int:
        """Connections counted against --max-clients: those past authentication."""
        return sum(1 for c in self._clients.values() if c.authenticated)

    # ---------------------------------------------------------------- a connection's life

    def register(self, client: Client) -> None:
        """Counts `client` among the connected ones (its frames stamped with --latency-stats)."""
        self._clients[client.number] = client
        client.outbox.on_drop = lambda reason: self._dropped(client, reason)
        if self._latency is not None:
            stats, number = self._latency, client.number
            client.outbox.on_frame_sent = lambda tick: stats.frame_sent(number, tick)

    def _dropped(self, client: Client, reason: str) -> None:
        self.dropped += 1
        self._metrics.disconnected(metrics.drop_reason(reason))
        log.warning("client %d dropped: %s", client.number, reason)

    async def serve(self, connection: ServerConnection, on_text: OnText) -> None:
        """One websocket connection from `hello` to its close, each text frame to `on_text`."""
        config = self._config
        number = next(self._numbers)
        path = connection.request.path if connection.request else "/"
        address = _address_of(connection)
        # The handshake let it in, so its tokens (if any) grant one scope; judged again without
        # the throttle, which that handshake passed.
        scope = self.gate.url_scope(parse_qs(urlsplit(path).query).get("token"))
        authenticated = isinstance(scope, auth.Scope)
        client = Client(
            number,
            connection,
            outbox.Outbox(
                connection,
                stuck_seconds=config.stuck_seconds,
                max_unread=config.max_unread_frames,
            ),
            authenticated,
            scope=scope if isinstance(scope, auth.Scope) else auth.Scope.CONTROL,
            address=address,
        )
        self.register(client)
        deadline = None
        if not authenticated:
            client.waiting = True
            self.gate.waiting.add(address)
            deadline = asyncio.create_task(self._close_unauthenticated(client), name="auth")
        log.info("client %d connected from %s", number, connection.remote_address)
        client.send_json(
            {
                "type": "hello",
                "protocol": protocol.PROTOCOL_VERSION,
                "server": "gaze-realizer",
                "rate": config.rate,
                "auth_required": not authenticated,
                "scope": client.scope.value if authenticated else None,
            }
        )
        try:
            burst = time.perf_counter()
            async for message in connection:
                if isinstance(message, bytes):
                    client.send_json(
                        protocol.error(
                            None, "bad_frame", "binary frames are not accepted; send text frames"
                        )
                    )
                    continue
                on_text(client, message, time.monotonic())
                # Messages already received are read without waiting: a burst would hold the
                # loop, and every other client's tick and sends, for all of them at once. One
                # message a turn is too few: a tick that overruns its period takes every other
                # turn, and the client would get one answer a tick.
                if time.perf_counter() - burst >= BURST_S:
                    await asyncio.sleep(0)
                    burst = time.perf_counter()
        except ConnectionClosed:
            pass
        finally:
            if deadline is not None:
                deadline.cancel()
            self._stop_waiting(client)
            self._clients.pop(number, None)
            self._router.forget(client)
            self._count_gone(client)
            if self._latency is not None:
                self._latency.client_gone(number)
            await client.outbox.close()
            log.info("client %d disconnected", number)

    def _count_gone(self, client: Client) -> None:
        outbox = client.outbox
        self._frames_gone[0] += outbox.frames_sent
        self._frames_gone[1] += outbox.frames_dropped
        if outbox.dropped_reason is None:  # a drop was counted when it happened
            self._metrics.disconnected(metrics.close_reason(client.connection.close_code))

    def frames(self) -> tuple[int, int]:
        """Frames sent and frames dropped, by every client connected now or before."""
        live = list(self._clients.values())
        return (
            self._frames_gone[0] + sum(c.outbox.frames_sent for c in live),
            self._frames_gone[1] + sum(c.outbox.frames_dropped for c in live),
        )

    # ---------------------------------------------------------------- tokens on messages

    def require_auth(self, client: Client, message: Any) -> None:
        """Refuses what `client` may not send yet (unauthenticated) or at all (its scope);
        `message` None is raw BML or a VH line."""
        if isinstance(message, protocol.Auth | protocol.Hello):
            return
        request_id = getattr(message, "id", None)
        if not client.authenticated:
            raise protocol.ProtocolError(
                "unauthorized",
                f"this server needs a token: connect with ?token=... or send "
                f'{{"type":"auth","token":...}} within {self._config.auth_seconds:g} s',
                request_id,
            )
        kind = getattr(message, "type", None)
        if not auth.permits(client.scope, kind):
            what = f"{kind!r} messages" if kind else "BML or VH Toolkit lines"
            raise protocol.ProtocolError(
                "forbidden",
                f"this connection has the watch scope, which may send "
                f"{', '.join(sorted(auth.WATCH_MESSAGES))}, not {what}: authenticate with the "
                "control token for that",
                request_id,
            )

    def authenticate(self, client: Client, msg: protocol.Auth) -> dict[str, Any]:
        """An `auth` message's answer: the scope its token grants `client` from now on."""
        counted = 0 if client.authenticated else self.authenticated()
        try:
            scope = self.gate.authenticate(client.address, msg.token, counted)
        except auth.AuthError as exc:
            raise protocol.ProtocolError(exc.code, exc.message, msg.id) from None
        client.authenticated = True
        client.scope = scope
        self._stop_waiting(client)
        sub = client.subscription
        if scope is auth.Scope.WATCH and sub is not None and sub.feedback:
            self._router.set_subscription(client, dataclasses.replace(sub, feedback=False))
        return {"scope": scope.value}

    async def _close_unauthenticated(self, client: Client) -> None:
        """Closes `client` if it has not authenticated within --auth-seconds."""
        seconds = self._config.auth_seconds
        await asyncio.sleep(seconds)
        if client.authenticated:
            return
        log.info("client %d closed: no token within %g s", client.number, seconds)
        client.send_json(
            protocol.error(None, "unauthorized", f"no token within {seconds:g} s: closing")
        )
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(1.0):
                await client.outbox.flush()
        self._stop_waiting(client)
        await client.connection.close(1008, "not authenticated in time")

    def _stop_waiting(self, client: Client) -> None:
        if client.waiting:
            client.waiting = False
            self.gate.waiting.remove(client.address)


def _address_of(connection: ServerConnection) -> str:
    """The peer's IP address (behind a proxy, the proxy's)."""
    peer = connection.remote_address
    return str(peer[0]) if peer else ""


def _refuse(connection: ServerConnection, refusal: auth.Refusal) -> Response:
    response = connection.respond(HTTPStatus(refusal.status), refusal.reason + "\n")
    if refusal.retry_after is not None:
        response.headers["Retry-After"] = str(math.ceil(refusal.retry_after))
    return response
