"""Each text frame a client sends, answered: raw BML, a VH Toolkit line, or a protocol message
(server.protocol) carried out on the World.

Every failure is an error reply to that client only: a ProtocolError says what was wrong, and
anything unforeseen is logged and answered `internal`. A message beyond the client's rate is
dropped unhandled; a bulk reply (scene, skeleton, nvbg) is paid for from its reply budget
(server.limits). Positions, rotations and skeletons arrive in the client's coordinate
convention and are converted to ours here, at the edge (server.coords).
"""

from __future__ import annotations

import itertools
import json
import logging
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gaze.skeleton import Skeleton, SkeletonError
from realizer import face
from realizer.avatar import is_avatar
from realizer.errors import WorldError
from realizer.limits import check_skeleton_json
from realizer.world import MAX_COORDINATE, World
from server import auth, coords, interest, protocol, vh_lines, vhmsg
from server.avatars import AvatarFiles
from server.config import ServerConfig
from server.connections import Connections
from server.limits import ClientBudget
from server.nvbg_requests import NVBGRequests
from server.protocol import message_time
from server.routing import Router
from server.session import Client, Origin, Subscription
from server.submission import Submission

if TYPE_CHECKING:
    from server.cluster.node import ClusterNode

log = logging.getLogger("gaze_realizer.server")


class Dispatcher:
    """Answers clients' text frames."""

    def __init__(
        self,
        config: ServerConfig,
        world: World,
        clients: dict[int, Client],
        connections: Connections,
        router: Router,
        submission: Submission,
        nvbg: NVBGRequests,
        avatars: AvatarFiles,
    ) -> None:
        self._config = config
        self._world = world
        self._clients = clients
        self._connections = connections
        self._router = router
        self._submission = submission
        self._nvbg = nvbg
        self._avatars = avatars
        # When the message being handled arrived (handle_text never awaits, so it is that one's).
        self._arrived = 0.0
        self._text = ""
        # In a cluster: where messages about other nodes' characters go (server.cluster.node).
        self.cluster: ClusterNode | None = None

    def handle_text(self, client: Client, text: str, arrived: float | None = None) -> None:
        """Answers one text frame (received at `arrived`, time.monotonic(), default now); every
        failure is an error reply to this client only."""
        self._arrived = time.monotonic() if arrived is None else arrived
        self._text = text
        if not self._admit(client):
            return
        request_id = None
        try:
            stripped = text.lstrip()
            if stripped.startswith("<"):
                self._connections.require_auth(client, None)
                self._submission.submit(
                    client, stripped, None, Origin(client, "json"), self._arrived
                )
            elif vhmsg.is_vh_line(stripped):
                self._connections.require_auth(client, None)
                vh_lines.handle_line(
                    client, stripped, self._nvbg, self._submission.submit, self._arrived
                )
            else:
                message = protocol.parse_message(text)
                request_id = message.id
                self._connections.require_auth(client, message)
                self._dispatch(client, message)
        except protocol.ProtocolError as exc:
            client.send_json(protocol.error(exc.request_id, exc.code, exc.message))
        except Exception:
            log.exception("client %d: message failed", client.number)
            client.send_json(
                protocol.error(
                    request_id, "internal", "the server failed on this message; see its log"
                )
            )

    # ---------------------------------------------------------------- rates

    def _budget(self, client: Client) -> ClientBudget:
        if client.budget is None:
            client.budget = ClientBudget.new(
                self._config.max_messages_per_second,
                self._config.max_reply_bytes_per_second,
                self._arrived,
            )
        return client.budget

    def _admit(self, client: Client) -> bool:
        """Whether the client's message is within its rate; beyond, it is dropped unhandled
        (the client told once a second, server.limits)."""
        handle, refusal = self._budget(client).admit(self._arrived)
        if refusal is not None:
            client.send_json(protocol.error(None, "rate_limited", refusal))
        return handle

    def _reply_room(self, client: Client, kind: str, request_id: Any) -> None:
        """Refuses a bulk reply (scene, skeleton, nvbg) the client has not made room for."""
        replies = self._budget(client).replies
        if not replies.ready(self._arrived):
            raise protocol.ProtocolError(
                "rate_limited",
                f"{kind}: this client has had its {replies.rate:g} bytes a second of scene, "
                "skeleton and nvbg replies; ask again later (max_reply_bytes_per_second)",
                request_id,
            )

    def _bulk(self, client: Client, reply: dict[str, Any]) -> None:
        """Sends a bulk reply, paid for from the client's reply budget."""
        text = json.dumps(reply, separators=(",", ":"))
        self._budget(client).replies.take(len(text), self._arrived)
        client.outbox.send(text)

    # ---------------------------------------------------------------- messages

    def _dispatch(self, client: Client, msg: Any) -> None:
        rid = msg.id
        cluster = self.cluster
        if cluster is not None:
            owner = cluster.forwarding.owner_for(client, msg)
            if owner is not None:
                cluster.forwarding.forward_message(client, self._text, owner, rid)
                return
        try:
            reply = self._answer(client, msg)
        except protocol.ProtocolError:
            raise
        except WorldError as exc:
            raise protocol.ProtocolError(exc.code, exc.message, rid) from None
        except (ValueError, KeyError) as exc:
            raise protocol.ProtocolError("bad_value", str(exc), rid) from None
        if reply is not None:
            client.send_json({"id": rid, **reply} if "type" in reply else protocol.ok(rid, **reply))

    def _answer(self, client: Client, msg: Any) -> dict[str, Any] | None:
        world = self._world
        match msg:
            case protocol.Hello():
                if msg.protocol != protocol.PROTOCOL_VERSION:
                    raise protocol.ProtocolError(
                        "bad_protocol",
                        f"protocol {msg.protocol} is not spoken here; this server speaks "
                        f"protocol {protocol.PROTOCOL_VERSION}",
                        msg.id,
                    )
                return {"protocol": protocol.PROTOCOL_VERSION}
            case protocol.Auth():
                return self._connections.authenticate(client, msg)
            case protocol.CharacterCreate():
                check_skeleton_json(msg.skeleton, world.limits)
                skeleton = (
                    _skeleton_in(msg.coords, msg.skeleton)
                    if msg.avatar is None
                    else self._avatars.skeleton(msg.avatar, msg.id)
                )
                world.add_character(
                    msg.name,
                    skeleton,
                    _position_in(msg.coords, msg.position),
                    _quat_in(msg.coords, msg.rotation),
                    msg.profile,
                )
                if self.cluster is not None:
                    self.cluster.ownership.record_character(msg.name, msg.node)
                created = protocol.character_created(msg.name, message_time(world))
                self._router.tell_named(self._clients.values(), msg.name, created)
                return {"character": msg.name}
            case protocol.CharacterRemove():
                self._router.route(world.remove_character(msg.name))
                if self.cluster is not None:
                    self.cluster.ownership.character_removed(msg.name)
                removed = protocol.character_removed(msg.name, message_time(world))
                self._router.tell_named(self._clients.values(), msg.name, removed)
                return {"character": msg.name}
            case protocol.CharacterMove():
                world.move_character(
                    msg.name,
                    None if msg.position is None else _position_in(msg.coords, msg.position),
                    None if msg.rotation is None else _quat_in(msg.coords, msg.rotation),
                )
                if self.cluster is not None:
                    self.cluster.ownership.character_moved(msg.name)
                return {}
            case protocol.PawnSet():
                world.set_pawn(
                    msg.name,
                    _position_in(msg.coords, msg.position),
                    _quat_in(msg.coords, msg.rotation),
                )
                if self.cluster is not None:
                    self.cluster.pawn_changed(msg.name)
                return {"pawn": msg.name}
            case protocol.PawnRemove():
                world.remove_pawn(msg.name)
                if self.cluster is not None:
                    self.cluster.pawn_changed(msg.name)
                return {"pawn": msg.name}
            case protocol.PoseSet():
                count = len(world.skeleton(msg.character).names)
                if len(msg.joints) > count:
                    raise protocol.ProtocolError(
                        "bad_value",
                        f"pose.set names {len(msg.joints)} joints; {msg.character} has {count}",
                        msg.id,
                    )
                joints = {k: _quat_in(msg.coords, v) for k, v in msg.joints.items()}
                world.set_pose(msg.character, joints)
                return {}
            case protocol.Bml():
                self._submission.submit(
                    client, msg.bml, msg.character, Origin(client, "json", msg.id), self._arrived
                )
                return None
            case protocol.Nvbg():
                return self._nvbg_request(client, msg)
            case protocol.Subscribe():
                return self._subscribe(client, msg)
            case protocol.Unsubscribe():
                self._router.set_subscription(client, None)
                return {}
            case protocol.SkeletonRequest():
                self._reply_room(client, "skeleton", msg.id)
                skeleton = self._skeleton(msg.character, msg.coords)
                self._bulk(client, {"id": msg.id, "type": "skeleton", **skeleton})
                return None
            case protocol.SceneRequest():
                self._reply_room(client, "scene", msg.id)
                self._bulk(client, {"id": msg.id, "type": "scene", **self._scene(msg.coords)})
                return None
        raise protocol.ProtocolError("unknown_type", f"unhandled message {msg.type!r}", msg.id)

    def _subscribe(self, client: Client, msg: protocol.Subscribe) -> None:
        names = None if msg.characters == "*" else frozenset(msg.characters)
        if names is not None:
            known = self._characters()
            unknown = sorted(names - known)
            if unknown:
                raise protocol.ProtocolError(
                    "unknown_character",
                    f"no character named {', '.join(unknown)}; known: {', '.join(sorted(known))}",
                    msg.id,
                )
        feedback = msg.feedback
        if client.scope is auth.Scope.WATCH:
            # Others' feedback names their blocks and what they do: not for watchers.
            if feedback and "feedback" in msg.model_fields_set:
                raise protocol.ProtocolError(
                    "forbidden",
                    'the watch scope gets no feedback: subscribe with "feedback": false, or '
                    "authenticate with the control token",
                    msg.id,
                )
            feedback = False
        region = None
        if isinstance(msg.region, protocol.SphereRegion):
            region = interest.Region(center=msg.region.center, radius=msg.region.radius)
        elif isinstance(msg.region, protocol.BoxRegion):
            region = interest.Region(low=msg.region.min, high=msg.region.max)
        subscription = Subscription(
            names, msg.frames, feedback, msg.coords, msg.binary_version, region, msg.max_rate
        )
        self._router.set_subscription(client, subscription)
        # Every binary or compact subscription starts with a schema, sent by the tick before its
        # first frame (and a compact one with a keyframe: the subscription is new).
        client.schema_sent = None
        extra = {"feedback": False} if client.scope is auth.Scope.WATCH else {}
        client.send_json(protocol.ok(msg.id, **extra))
        return None

    def _characters(self) -> set[str]:
        """The characters a client may name: the world's, in a cluster every node's."""
        if self.cluster is None:
            return set(self._world.characters)
        return self.cluster.directory.known()

    def _skeleton(self, character: str, coords_name: str) -> dict[str, Any]:
        avatar = self._world.avatar(character)
        data = self._world.skeleton(character).to_json() if avatar is None else avatar.to_json()
        for joint in data["joints"]:
            joint["offset"] = np.round(coords.position_to(coords_name, joint["offset"]), 7).tolist()
            joint["rotation"] = np.round(coords.quat_to(coords_name, joint["rotation"]), 7).tolist()
        profile = self._world.profile_of(character)
        return {
            "character": character,
            "coords": coords_name,
            "profile": profile,
            **data,
            "channels": list(face.CHANNELS),
        }

    def _scene(self, coords_name: str) -> dict[str, Any]:
        # In the client's coords, as it gave them in character.create, move and pawn.set.
        scene = self._world.scene()
        if self.cluster is not None:
            scene["characters"].extend(self.cluster.directory.remote_scene())
        for item in itertools.chain(scene["characters"], scene["pawns"]):
            item["position"] = coords.position_to(coords_name, item["position"]).tolist()
            item["rotation"] = coords.quat_to(coords_name, item["rotation"]).tolist()
        return {"coords": coords_name, **scene}

    def _nvbg_request(self, client: Client, msg: protocol.Nvbg) -> None:
        self._reply_room(client, "nvbg", msg.id)
        character, bml = self._nvbg.expand(msg, self._submission.only_character())
        self._bulk(client, {"type": "nvbg", "id": msg.id, "character": character, "bml": bml})
        if msg.run:
            origin = Origin(client, "json", msg.id)
            self._submission.submit(client, bml, character, origin, self._arrived)


def _position_in(coords_name: str, p: Sequence[float]) -> tuple[float, ...]:
    ours = coords.position_from(coords_name, np.asarray(p, dtype=float))
    if not coords.is_identity(coords_name) and np.any(np.abs(ours) > MAX_COORDINATE):
        # The World would quote the converted numbers, which are not those the client sent.
        raise WorldError(
            "bad_value",
            f"position {list(p)} in {coords_name} coords is beyond ±{MAX_COORDINATE:g} m "
            "of the origin on an axis",
        )
    return tuple(ours.tolist())


def _skeleton_in(coords_name: str, skeleton: str | dict[str, Any]) -> str | dict | Skeleton:
    """A character.create skeleton in our convention: a skeleton object in `coords_name` (a
    `skeleton` reply in those coords, say) has its offsets and rest rotations converted like
    any position and rotation; a preset name is ours already."""
    if isinstance(skeleton, str) or coords.is_identity(coords_name) or is_avatar(skeleton):
        return skeleton  # an avatar is in its model's own axes (realizer.avatar)
    try:
        given = Skeleton.from_json(skeleton)
    except (SkeletonError, ValueError, TypeError, KeyError):
        return skeleton  # the World refuses it, saying what is wrong
    return Skeleton(
        given.names,
        given.parents,
        coords.position_from(coords_name, given.offsets),
        coords.quat_from(coords_name, given.rest),
        given.key_joints,
    )


def _quat_in(coords_name: str, q: Sequence[float]) -> tuple[float, ...]:
    # The conversion keeps the norm (its entries are 0 or ±1): the World alone judges and
    # normalizes it, also for components near the float limit.
    return tuple(coords.quat_from(coords_name, np.asarray(q, dtype=float)).tolist())
