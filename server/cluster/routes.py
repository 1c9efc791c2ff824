"""What the cluster asks of the server's router (server.routing.Router), named here so that
the cluster's modules need not import it: the router calls into the cluster, not back."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, Protocol

from realizer.feedback import Feedback
from server.session import Client, Origin


class Routes(Protocol):
    def route(self, feedback: Sequence[Feedback], submitter: Origin | None = None) -> None:
        """Feedback to its subscribers and its block's submitter."""

    def deliver(self, character: str, message: str) -> None:
        """Another node's feedback message to our subscribers."""

    def follows(self, client: Client, character: str) -> bool:
        """Whether `client` gets `character`'s feedback as a subscriber."""

    def forget(self, client: Client) -> None:
        """A client (or proxy) gone."""

    def tell_named(self, clients: Iterable[Client], name: str, change: dict[str, Any]) -> None:
        """`character.created` / `character.removed` to the clients that name `name`."""
