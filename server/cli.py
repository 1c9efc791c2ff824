"""The `gaze-realizer` console command.

Each subcommand lives in the module named for what it does; this file only
wires them together, importing a module when its subcommand is chosen so
that `gaze-realizer --help` stays fast.  A subcommand module exposes
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# (name, module, one-line help)
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("serve", "server.app", "run the realizer server (with its demo scene)"),
    ("send", "server.client", "send a BML file to a running server and print its feedback"),
    ("watch", "server.watch", "show live feedback and joint angles of one character"),
    ("record", "server.record", "record characters of a running server as a glTF animation"),
    ("render", "realizer.offline", "render frames offline, with no clock, to JSON lines"),
    ("avatar", "realizer.avatar_import", "read a rigged glTF/VRM model into avatar skeleton JSON"),
    ("bench", "server.bench", "measure the gaze engine (and with --server, the service)"),
    ("performance", "server.performance", "run the benchmarks and write docs/performance.md"),
    ("soak", "server.soak", "run a server under a mixed load for minutes and judge its memory"),
    ("gwt", "server.gwt_cli", "derive and distill Gaze Warping Transformations"),
    ("gallery", "realizer.gallery", "render every gaze class x GWT style to BVH files"),
    ("report", "realizer.report", "measure gaze kinematics against the literature: table, plots"),
)


def build_parser(chosen: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every subcommand listed; `chosen` also gets its arguments."""
    parser = argparse.ArgumentParser(
        prog="gaze-realizer",
        description="A real-time BML gaze realizer (SmartBody Gaze Controller).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name == chosen:
            importlib.import_module(module).add_arguments(p)
    return parser


def _chosen_command(argv: Sequence[str]) -> str | None:
    names = {name for name, _, _ in COMMANDS}
    return next((a for a in argv if a in names), None)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_chosen_command(args_list))
    args = parser.parse_args(args_list)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
