"""The options of `gaze-realizer serve` (its demo scene is realizer.scene.DEMO_SCENE)."""

from __future__ import annotations

import argparse
import math
import os
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass

from bml.timing import SPEECH_RATE_WPM
from gaze import profiles
from realizer.limits import MAX_JOINTS_WIRE, Limits
from server.auth import Tokens


@dataclass
class ServerConfig:
    """Every option of `gaze-realizer serve`."""

    host: str = "127.0.0.1"
    port: int = 8765
    rate: float = 60.0
    token: str | None = None  # the control token (server.auth)
    watch_token: str | None = None  # subscribing and reading only
    origins: Sequence[str] | None = None  # browser origins allowed besides the default ones
    auth_seconds: float = 5.0  # a connection without a token is closed after this long
    demo: bool = True
    max_message_bytes: int = 4 * 2**20
    max_bml_bytes: int = 2**20
    max_characters: int = 1000
    max_controllers: int = 8
    max_clients: int = 256
    stuck_seconds: float = 5.0
    max_unread_frames: int = 8  # frames a subscriber may have unread before it skips (Outbox)
    time_scale: float = 1.0
    speech_rate_wpm: float = SPEECH_RATE_WPM
    shutdown_grace: float = 2.0
    nvbg_rules: str | None = None  # a directory of extra NVBG rule stylesheets
    latency_stats: bool = False  # stamp BML arrival and frame sends for GET /healthz
    profile: str = profiles.DEFAULT_PROFILE  # characters' motion profile unless they name one
    # The world's limits (realizer.limits) and the wire's per client (server.limits);
    # docs/limits.md.
    max_pawns: int = Limits.pawns
    max_joints: int = Limits.joints
    max_skeleton_depth: int = Limits.skeleton_depth
    max_skeletons: int = Limits.skeletons
    max_behaviours: int = Limits.behaviours
    max_blocks: int = Limits.blocks
    max_messages_per_second: int = 1000
    max_reply_bytes_per_second: int = 2**21
    vmc: str | None = None  # HOST:PORT[,CHARACTER]: send that character as VMC (server.vmc)
    vmc_allow_remote: bool = False  # --vmc to a host that is not a loopback address
    # A cluster node (docs/cluster.md): the NATS server, this node's name, the cluster's name.
    nats: str | None = None
    node: str = ""
    cluster: str = "gaze"
    avatars: str | None = None  # directory of model files character.create may name
    viewer: bool = True  # answer GET / with the browser viewer (server.viewer)

    def world_limits(self) -> Limits:
        """The realizer's limits these options set."""
        return Limits(
            joints=self.max_joints,
            skeleton_depth=self.max_skeleton_depth,
            skeletons=self.max_skeletons,
            behaviours=self.max_behaviours,
            blocks=self.max_blocks,
            pawns=self.max_pawns,
        )


# (option, lowest, highest, why the bound): checked before the server starts.
INTEGER_RANGES: tuple[tuple[str, int, int, str], ...] = (
    ("port", 0, 65535, ""),
    # Binary frames number their character records in 16 bits (docs/protocol.md).
    ("max_characters", 1, 65535, " (binary frames number characters in 16 bits)"),
    ("max_controllers", 1, 2**31 - 1, ""),
    ("max_clients", 1, 2**31 - 1, ""),
    ("max_unread_frames", 1, 10_000, ""),
    ("max_message_bytes", 1, 2**62, ""),
    ("max_bml_bytes", 1, 2**62, ""),
    ("max_pawns", 1, 2**31 - 1, ""),
    ("max_joints", 1, MAX_JOINTS_WIRE, " (binary frames count a character's joints in 16 bits)"),
    ("max_skeleton_depth", 1, 2**31 - 1, ""),
    ("max_skeletons", 1, 2**31 - 1, ""),
    ("max_behaviours", 1, 2**31 - 1, ""),
    ("max_blocks", 1, 2**31 - 1, ""),
    ("max_messages_per_second", 1, 2**31 - 1, ""),
    ("max_reply_bytes_per_second", 1, 2**62, ""),
)

# The limits' options (option, help): each one refuses what would pass it with an error
# naming it (docs/limits.md).
LIMIT_OPTIONS: tuple[tuple[str, str], ...] = (
    ("max_pawns", "pawns in the world"),
    ("max_joints", "joints of a character's skeleton"),
    ("max_skeleton_depth", "joints from a skeleton's root down to its deepest joint"),
    ("max_skeletons", "distinct skeletons among the characters"),
    ("max_behaviours", "behaviours in one BML block"),
    ("max_blocks", "BML blocks pending or running per character"),
    ("max_messages_per_second", "messages a second per client (those beyond are dropped)"),
    (
        "max_reply_bytes_per_second",
        "bytes a second of scene, skeleton and nvbg replies per client",
    ),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `gaze-realizer serve`; their defaults are ServerConfig's."""
    d = ServerConfig()
    parser.add_argument("--host", default=d.host, help=f"interface (default {d.host})")
    parser.add_argument(
        "--port", type=int, default=d.port, help=f"port (default {d.port}; 0 = any)"
    )
    parser.add_argument(
        "--rate", type=float, default=d.rate, help=f"ticks per second (default {d.rate:g})"
    )
    parser.add_argument(
        "--token",
        default=os.environ.get("GAZE_REALIZER_TOKEN"),
        help="the control token: clients must present it, or the watch token (default: env "
        "GAZE_REALIZER_TOKEN; the environment keeps it out of the process list)",
    )
    parser.add_argument(
        "--watch-token",
        default=os.environ.get("GAZE_REALIZER_WATCH_TOKEN"),
        help="a token that may only subscribe and read the scene and skeletons (default: env "
        "GAZE_REALIZER_WATCH_TOKEN; needs --token)",
    )
    parser.add_argument(
        "--auth-seconds",
        type=float,
        default=d.auth_seconds,
        help="close a connection that has not presented a token after this long "
        f"(default {d.auth_seconds:g})",
    )
    parser.add_argument(
        "--origin",
        action="append",
        dest="origins",
        metavar="ORIGIN",
        help="also allow browser pages from this origin, e.g. https://app.example (repeatable; "
        "'*': any); loopback origins, the server's own pages reached by IP address and clients "
        "sending no Origin are always allowed (docs/security.md)",
    )
    parser.add_argument(
        "--profile",
        choices=tuple(profiles.PROFILES),
        default=d.profile,
        help=f"motion profile of characters that name none (default {d.profile}; docs/gaze.md)",
    )
    parser.add_argument("--no-demo", action="store_true", help="start with an empty scene")
    parser.add_argument(
        "--no-viewer", action="store_true", help="do not serve the browser viewer at GET /"
    )
    parser.add_argument("--max-characters", type=int, default=d.max_characters)
    parser.add_argument(
        "--max-controllers", type=int, default=d.max_controllers, help="gaze layers per character"
    )
    parser.add_argument(
        "--max-clients",
        type=int,
        default=d.max_clients,
        help="authenticated connections at most; connections still authenticating do not "
        f"count (default {d.max_clients})",
    )
    parser.add_argument(
        "--max-message-bytes",
        type=int,
        default=d.max_message_bytes,
        help="largest websocket message; a bigger one closes the connection (code 1009)",
    )
    parser.add_argument(
        "--max-bml-bytes",
        type=int,
        default=d.max_bml_bytes,
        help="largest BML text; a bigger one gets a too_large error",
    )
    parser.add_argument(
        "--stuck-seconds",
        type=float,
        default=d.stuck_seconds,
        help="drop a client whose send stays blocked this long",
    )
    parser.add_argument(
        "--max-unread-frames",
        type=int,
        default=d.max_unread_frames,
        help="frames a subscriber may have been sent and not read (its answers to pings say) "
        "before newer ones replace the next, unsent (default %(default)s)",
    )
    parser.add_argument(
        "--time-scale",
        type=float,
        default=d.time_scale,
        help="run simulation time this many times faster than the wall clock (tests, replays)",
    )
    parser.add_argument(
        "--nvbg-rules",
        metavar="DIR",
        help="also include every *.xsl of DIR over the shipped NVBG rules (docs/nvbg.md)",
    )
    parser.add_argument(
        "--latency-stats",
        action="store_true",
        help="stamp each BML message's arrival and the sends of the first frame showing it; "
        "GET /healthz reports the latency (benchmarks)",
    )
    for name, what in LIMIT_OPTIONS:
        default = getattr(d, name)
        parser.add_argument(
            f"--{name.replace('_', '-')}",
            type=int,
            default=default,
            help=f"{what} (default {default}; docs/limits.md)",
        )
    parser.add_argument(
        "--vmc",
        metavar="HOST:PORT[,CHARACTER]",
        help="send a character's pose each tick over the VMC protocol (OSC/UDP) to VSeeFace, "
        "EVMC4U, VMC4UE or VMC4B (default character: the first; loopback hosts only)",
    )
    parser.add_argument(
        "--vmc-allow-remote", action="store_true", help="let --vmc send to a non-loopback host"
    )
    parser.add_argument(
        "--avatars",
        metavar="DIR",
        help='model files (.glb, .gltf, .vrm) that character.create may name as "avatar"',
    )
    parser.add_argument(
        "--nats",
        metavar="URL",
        help="join a cluster over this NATS server (nats://HOST:PORT, with JetStream): this "
        "node owns a share of the characters and serves all of them (docs/cluster.md)",
    )
    parser.add_argument(
        "--node",
        default="",
        help="this node's name in the cluster (letters, digits, - and _; default: host-pid)",
    )
    parser.add_argument(
        "--cluster", default="gaze", help="the cluster's name: its subjects and buckets"
    )
    parser.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING, ERROR")


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    """The ServerConfig an argparse namespace of `add_arguments` describes."""
    for name in ("rate", "time_scale", "stuck_seconds", "auth_seconds"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {value}")
    for name, low, high, why in INTEGER_RANGES:
        value = getattr(args, name)
        if not low <= value <= high:
            raise ValueError(
                f"--{name.replace('_', '-')} must be an integer in {low}..{high}{why}, got {value}"
            )
    avatars = getattr(args, "avatars", None)
    if avatars is not None and not os.path.isdir(avatars):
        raise ValueError(f"--avatars must name a directory of model files, got {avatars!r}")
    vmc = getattr(args, "vmc", None)
    if vmc is not None:
        from server.vmc import parse_target

        parse_target(vmc, args.vmc_allow_remote)  # a VMCError (ValueError) says what is wrong
    Tokens(args.token or None, args.watch_token or None).check()
    nats_url = getattr(args, "nats", None)
    node = getattr(args, "node", "") or f"{socket.gethostname()}-{os.getpid()}"
    node = re.sub(r"[^A-Za-z0-9_-]", "-", node) if not getattr(args, "node", "") else node
    cluster = getattr(args, "cluster", "gaze")
    for what, value in (("--node", node), ("--cluster", cluster)):
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", value):
            raise ValueError(
                f"{what} must be 1 to 64 letters, digits, - or _ (a NATS subject token), "
                f"got {value!r}"
            )
    return ServerConfig(
        host=args.host,
        port=args.port,
        rate=args.rate,
        token=args.token or None,
        watch_token=args.watch_token or None,
        auth_seconds=args.auth_seconds,
        origins=args.origins,
        demo=not args.no_demo,
        max_message_bytes=args.max_message_bytes,
        max_bml_bytes=args.max_bml_bytes,
        max_characters=args.max_characters,
        max_controllers=args.max_controllers,
        max_clients=args.max_clients,
        stuck_seconds=args.stuck_seconds,
        max_unread_frames=args.max_unread_frames,
        time_scale=args.time_scale,
        nvbg_rules=args.nvbg_rules,
        latency_stats=args.latency_stats,
        profile=args.profile,
        **{name: getattr(args, name) for name, _ in LIMIT_OPTIONS},
        vmc=vmc,
        vmc_allow_remote=getattr(args, "vmc_allow_remote", False),
        avatars=avatars,
        viewer=not args.no_viewer,
        nats=nats_url,
        node=node,
        cluster=cluster,
    )
