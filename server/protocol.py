"""The wire protocol, version 1: every message a client may send, as pydantic models.

A client text frame holding a JSON object is validated here into one of the models of
`ClientMessage`, discriminated on its "type".  Replies are plain dicts built by the helpers at the
bottom, so that the hot path (frames) never goes through pydantic.  `schema_document()` is the
JSON Schema that docs/protocol.md publishes; tests/test_server_protocol.py proves the document
is up to date.
"""

from __future__ import annotations

import json
import sys
from typing import Annotated, Any, Literal, Union, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    StrictBool,
    StrictInt,
    StrictStr,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from realizer.world import MAX_NAME, World
from server.coords import Coords

PROTOCOL_VERSION = 1

# Numbers, booleans and ids are taken as the published schema types them: lax coercion would
# read true as 1.0 and "0.5" as 0.5, which the World refuses as numbers (and the schema too).
Number = Annotated[float, Strict()]
Vec3 = tuple[Number, Number, Number]
Quat = tuple[Number, Number, Number, Number]
RequestId = Annotated[StrictStr | StrictInt | None, Field(description="echoed in the reply")]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]

# Values in one JSON message, counted by its separators (',' and ':') before it is read: a
# skeleton of the largest allowed size holds about 7,000, and reading a few megabytes of
# numbers would hold the server's loop for tens of milliseconds. Strings (a BML document) cost
# little to read and are bounded by --max-bml-bytes instead.
MAX_JSON_VALUES = 50_000


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    id: RequestId = None


class Hello(_Message):
    """Optional first message: states the protocol version the client speaks."""

    type: Literal["hello"]
    protocol: StrictInt = PROTOCOL_VERSION
    client: str | None = Field(None, max_length=200)


class Auth(_Message):
    """The token, when the server requires one and it was not in the URL's `?token=`."""

    type: Literal["auth"]
    token: str


class CharacterCreate(_Message):
    type: Literal["character.create"]
    name: Name
    skeleton: Literal["smartbody", "smartbody-full", "humanoid"] | dict[str, Any] = "smartbody"
    avatar: str | None = Field(
        None,
        max_length=255,
        description="a model file (.glb, .gltf, .vrm) in the server's --avatars directory, "
        "read as the skeleton (its own bones; docs/clients.md)",
    )
    profile: Literal["human", "smartbody-2009"] | None = Field(
        None, description="motion profile (docs/gaze.md); default: the server's --profile"
    )
    position: Vec3 = (0.0, 0.0, 0.0)
    rotation: Quat = (0.0, 0.0, 0.0, 1.0)
    coords: Coords = Field(
        "gltf",
        description="convention of position, rotation and a skeleton object's offsets and "
        "rotations",
    )
    node: str | None = Field(
        None,
        max_length=64,
        description="in a cluster (serve --nats), the node it lives on while that node is up "
        "(docs/cluster.md); default: placed by its name",
    )


class CharacterRemove(_Message):
    type: Literal["character.remove"]
    name: Name


class CharacterMove(_Message):
    type: Literal["character.move"]
    name: Name
    position: Vec3 | None = None
    rotation: Quat | None = None
    coords: Coords = "gltf"


class PawnSet(_Message):
    """Creates the pawn, or moves it if it exists."""

    type: Literal["pawn.set"]
    name: Name
    position: Vec3
    rotation: Quat = (0.0, 0.0, 0.0, 1.0)
    coords: Coords = "gltf"


class PawnRemove(_Message):
    type: Literal["pawn.remove"]
    name: Name


class PoseSet(_Message):
    """The underlying pose of a character: local joint rotations the gaze layers start from."""

    type: Literal["pose.set"]
    character: Name
    joints: dict[str, Quat]
    coords: Coords = "gltf"


class Bml(_Message):
    """A BML block; the character is this field or else the block's characterId."""

    type: Literal["bml"]
    bml: str
    character: Name | None = None


class Nvbg(_Message):
    """An abstract NVBG request (or a whole vrExpress line) expanded into concrete BML."""

    type: Literal["nvbg"]
    xml: str
    character: Name | None = None
    run: StrictBool = Field(True, description="also run the produced BML on the character")


# A region's bounds, in any convention's units: beyond every coordinate the world holds (1e6 m
# is 1e8 unreal cm), and small enough that their squares stay finite.
RegionNumber = Annotated[float, Strict(), Field(ge=-1e9, le=1e9)]
RegionPoint = tuple[RegionNumber, RegionNumber, RegionNumber]


class SphereRegion(BaseModel):
    """The characters whose root is within `radius` of `center` (boundary included)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    center: RegionPoint
    radius: Annotated[Number, Field(ge=0.0, le=1e9)]


class BoxRegion(BaseModel):
    """The characters whose root is inside the axis-aligned box from `min` to `max`."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    min: RegionPoint
    max: RegionPoint

    @model_validator(mode="after")
    def _ordered(self) -> BoxRegion:
        if any(lo > hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"min {list(self.min)} exceeds max {list(self.max)} on some axis")
        return self


class Subscribe(_Message):
    type: Literal["subscribe"]
    characters: list[Name] | Literal["*"] = "*"
    frames: Literal["json", "binary", "compact", "none"] = "json"
    binary_version: Annotated[StrictInt, Field(ge=1, le=2)] = Field(
        1,
        description="layout of binary frames: 1 (joints only) or 2 (joints and face channels)",
    )
    feedback: StrictBool = True
    coords: Coords = "gltf"
    region: SphereRegion | BoxRegion | None = Field(
        None,
        description="only the characters whose root is in this sphere or box (in `coords`); "
        "region.enter and region.leave say which come and go",
    )
    max_rate: Annotated[Number, Field(gt=0.0)] | None = Field(
        None, description="at most this many frames a second (default: every tick)"
    )

    @field_validator("characters")
    @classmethod
    def _no_duplicates(cls, value: list[str] | str) -> list[str] | str:
        if isinstance(value, list) and len(set(value)) != len(value):
            raise ValueError("characters lists a name twice")
        return value


class Unsubscribe(_Message):
    type: Literal["unsubscribe"]


class SkeletonRequest(_Message):
    type: Literal["skeleton"]
    character: Name
    coords: Coords = "gltf"


class SceneRequest(_Message):
    type: Literal["scene"]
    coords: Coords = "gltf"


MESSAGE_MODELS: tuple[type[_Message], ...] = (
    Hello,
    Auth,
    CharacterCreate,
    CharacterRemove,
    CharacterMove,
    PawnSet,
    PawnRemove,
    PoseSet,
    Bml,
    Nvbg,
    Subscribe,
    Unsubscribe,
    SkeletonRequest,
    SceneRequest,
)

# Any client message, told apart by its "type" (the union of MESSAGE_MODELS).
ClientMessage = Annotated[Union[MESSAGE_MODELS], Field(discriminator="type")]  # noqa: UP007
_ADAPTER: TypeAdapter[Any] = TypeAdapter(ClientMessage)
MESSAGE_TYPES: tuple[str, ...] = tuple(
    get_args(m.model_fields["type"].annotation)[0] for m in MESSAGE_MODELS
)


class ProtocolError(ValueError):
    """A client message that cannot be understood; `code` goes into the error reply."""

    def __init__(self, code: str, message: str, request_id: Any = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.request_id = request_id


def parse_message(text: str) -> Any:
    """One JSON text frame -> a validated message model; ProtocolError saying what was wrong."""
    values = text.count(",") + text.count(":")
    if values > MAX_JSON_VALUES:
        raise ProtocolError(
            "too_large",
            f"the message holds about {values} JSON values; the limit is {MAX_JSON_VALUES} "
            "per message (large skeletons and poses are well under it)",
        )
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProtocolError(
            "bad_json", f"not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
        ) from None
    except RecursionError:
        raise ProtocolError(
            "bad_json", "the JSON is nested too deeply; messages nest a few levels at most"
        ) from None
    except ValueError:
        # Python refuses to read integers of more than sys.get_int_max_str_digits() digits.
        raise ProtocolError(
            "bad_json",
            f"the JSON holds an integer of more than {sys.get_int_max_str_digits()} digits; "
            "numbers are floats or short integers",
        ) from None
    if not isinstance(obj, dict):
        raise ProtocolError("bad_json", f"expected a JSON object, got {type(obj).__name__}")
    request_id = obj.get("id")
    if not isinstance(request_id, str | int) or isinstance(request_id, bool):
        request_id = None
    kind = obj.get("type")
    if kind is None:
        raise ProtocolError("missing_field", 'the message has no "type" field', request_id)
    if kind not in MESSAGE_TYPES:
        raise ProtocolError(
            "unknown_type",
            f"unknown message type {kind!r}; expected one of {', '.join(MESSAGE_TYPES)}",
            request_id,
        )
    try:
        return _ADAPTER.validate_python(obj)
    except RecursionError:
        raise ProtocolError(
            "bad_json", f"{kind}: a value is nested too deeply", request_id
        ) from None
    except ValidationError as exc:
        missing = any(e["type"] == "missing" for e in exc.errors())
        code = "missing_field" if missing else "invalid_message"
        raise ProtocolError(code, _describe(kind, exc), request_id) from None


def _describe(kind: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        loc = [str(p) for p in err["loc"][1:]]
        where = ".".join(loc) or "message"
        if err["type"] == "missing":
            parts.append(f"missing field {where!r}")
        elif err["type"] == "extra_forbidden":
            parts.append(f"unexpected field {where!r}")
        else:
            parts.append(f"{where}: {err['msg']}")
    return f"{kind}: " + "; ".join(parts)


def ok(request_id: Any, **extra: Any) -> dict[str, Any]:
    """The reply to a request that succeeded."""
    return {"type": "ok", "id": request_id, **extra}


def error(request_id: Any, code: str, message: str) -> dict[str, Any]:
    """The reply to a request that failed: a stable code and a sentence saying what to change."""
    return {"type": "error", "id": request_id, "code": code, "message": message}


def message_time(world: World) -> float:
    """Simulation time as messages carry it (rounded as feedback is)."""
    return round(world.time, 6)


def character_created(name: str, time: float) -> dict[str, Any]:
    """To a client whose subscription names `name`: a character of that name was created at
    simulation `time` and is followed from now on."""
    return {"type": "character.created", "character": name, "time": time}


def character_removed(name: str, time: float) -> dict[str, Any]:
    """To a client whose subscription names `name`: that character was removed at simulation
    `time`. The subscription still names it (`subscribed`), so a character created later under
    that name is streamed to the client as this one was."""
    return {"type": "character.removed", "character": name, "subscribed": True, "time": time}


def schema_document() -> dict[str, Any]:
    """The JSON Schema of every client message (a oneOf discriminated on "type")."""
    schema = _ADAPTER.json_schema()
    schema["title"] = f"gaze-realizer client messages, protocol {PROTOCOL_VERSION}"
    return schema
