"""What the cluster keeps in NATS JetStream, so that it outlives any node: the records and the
keys of its four key-value buckets.

- `<cluster>_characters`: one `CharacterRecord` per character (what recreates it elsewhere,
  and which node owns it now);
- `<cluster>_pawns`: one `PawnRecord` per pawn;
- `<cluster>_blocks`: one `BlockRecord` per accepted block still running (who submitted it,
  so that an adopter can end it `interrupted` to its sender);
- `<cluster>_nodes`: one `NodeRecord` per live node, a heartbeat that expires (`NODE_TTL_S`).

Keys are the names in URL-safe base64 (a KV key allows only `[-/_=.A-Za-z0-9]`), a block's
key its character's and its id's joined by a dot, so that a character's blocks are one filter.
"""

from __future__ import annotations

import base64
from typing import Any

from pydantic import BaseModel, ConfigDict

# A node whose heartbeat is this old is gone; heartbeats go out every NODE_HEARTBEAT_S.
NODE_TTL_S = 3.0
NODE_HEARTBEAT_S = 1.0


class Record(BaseModel):
    model_config = ConfigDict(extra="ignore")

    def dump(self) -> bytes:
        """The record as the bucket stores it (JSON)."""
        return self.model_dump_json().encode("utf-8")


class CharacterRecord(Record):
    name: str
    owner: str
    pin: str | None = None
    # A preset name, a skeleton object or an avatar object, in our convention.
    skeleton: str | dict[str, Any]
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    profile: str
    joints: tuple[str, ...]  # the skeleton's joint names: what `Name:joint` targets may say


class PawnRecord(Record):
    name: str
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


class BlockRecord(Record):
    character: str
    block: str
    owner: str  # the node that runs it
    gateway: str  # the node its submitter is connected to
    client: int  # the submitter's number on that node
    style: str  # "json" or "vh"
    request_id: Any = None
    agent: str = ""
    msg_id: str = ""


class NodeRecord(Record):
    node: str
    started: float  # its wall-clock start (s since the epoch)


def bucket(cluster: str, kind: str) -> str:
    """The name of bucket `kind` ("characters", "pawns", "blocks", "nodes") of `cluster`."""
    return f"{cluster}_{kind}"


def key(name: str) -> str:
    """The KV key of a character, pawn or node name."""
    return base64.urlsafe_b64encode(name.encode("utf-8")).decode("ascii").rstrip("=")


def name_of(kv_key: str) -> str:
    """The name a `key` stands for."""
    return base64.urlsafe_b64decode(kv_key + "=" * (-len(kv_key) % 4)).decode("utf-8")


def block_key(character: str, block_id: str) -> str:
    """The KV key of block `block_id` of `character`."""
    return f"{key(character)}.{key(block_id)}"


def blocks_of(character: str) -> str:
    """The prefix of the KV keys of every block of `character`."""
    return f"{key(character)}."
