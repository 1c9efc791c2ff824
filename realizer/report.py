"""`gaze-realizer report kinematics`: the amplitude battery of each motion profile against the
literature's bands, as a Markdown table and PNG plots (matplotlib, the `report` extra).

The battery is realizer.kinematics'; the blink timeline is a minute of a human-profile
character shifting its gaze, read from the face channels of its frames.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gaze import laws, profiles

from . import kinematics
from .frames import frame_dict
from .world import World

# The saccades drawn in the velocity plot, and the amplitudes of the share plots.
PROFILE_AMPLITUDES = (5, 10, 20, 30, 40)
BLINK_SECONDS = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The report subcommand's options."""
    parser.add_argument("what", choices=("kinematics",), help="what to report")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--profile",
        choices=("both", *profiles.PROFILES),
        default="both",
        help="motion profile to measure (default: both)",
    )


def run(args: argparse.Namespace) -> int:
    """Write the table and the plots into --out; 0 on success, 2 with a message if not."""
    try:
        import matplotlib
    except ImportError:
        print(
            "gaze-realizer report: the plots need matplotlib: pip install 'gaze-realizer[report]'",
            file=sys.stderr,
        )
        return 2
    matplotlib.use("Agg")
    names = tuple(profiles.PROFILES) if args.profile == "both" else (args.profile,)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(f"gaze-realizer report: {err}", file=sys.stderr)
        return 2
    written = write(args.out, names)
    for path in written:
        print(path)
    return 0


def write(out: Path, names: Sequence[str]) -> list[Path]:
    """The report of profiles `names` into directory `out`: the paths written."""
    recordings = {name: kinematics.record(name) for name in names}
    measures = {
        name: {r.shift: kinematics.measure(r) for r in recs} for name, recs in recordings.items()
    }
    paths = [out / "kinematics.md"]
    paths[0].write_text(table(measures), encoding="utf-8")
    paths.append(_velocity_plot(out / "saccade-velocity.png", recordings))
    paths.append(_main_sequence_plot(out / "main-sequence.png", measures))
    paths.append(_share_plot(out / "head-torso-share.png", measures))
    if any(profiles.profile(name).human for name in names):
        paths.append(_blink_plot(out / "blinks.png"))
    return paths


def table(measures: dict[str, dict[kinematics.Shift, dict[str, float]]]) -> str:
    """The Markdown table of every band, measured in each profile."""
    names = list(measures)
    head = "| band | measure | literature | source | " + " | ".join(names) + " |"
    rule = "|---|---|---|---|" + "---|" * len(names)
    rows = [head, rule]
    passed = dict.fromkeys(names, 0)
    for band in kinematics.BANDS:
        cells = []
        for name in names:
            value, ok = band.check(measures[name])
            passed[name] += ok
            cells.append(f"{'pass' if ok else '**fail**'}: {value}")
        rows.append(
            f"| {band.code} | {band.what} | {band.band} | {band.source} | "
            + " | ".join(cells)
            + " |"
        )
    total = len(kinematics.BANDS)
    summary = ", ".join(f"{name} {passed[name]} of {total}" for name in names)
    intro = (
        "# Gaze kinematics against the literature\n\n"
        "Written by `gaze-realizer report kinematics`: the amplitude battery of "
        "realizer.kinematics (eye-only, head and whole-body shifts of 5-90 degrees, horizontal "
        "and vertical) realized at 1 kHz in each motion profile, measured against the bands of "
        f"gaze-physiology.md §5. Bands met: {summary}.\n\n"
    )
    return intro + "\n".join(rows) + "\n"


def _figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (7.0, 4.0)):
    import matplotlib.pyplot as plt

    return plt.subplots(rows, cols, figsize=size, squeeze=False)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _velocity_plot(path: Path, recordings: dict[str, list[kinematics.Recording]]) -> Path:
    fig, axes = _figure(1, len(recordings), (5.5 * len(recordings), 4.0))
    for ax, (name, recs) in zip(axes[0], recordings.items(), strict=True):
        for rec in recs:
            if (
                rec.shift.influence != "EYES"
                or rec.shift.pitch
                or rec.shift.heading not in (PROFILE_AMPLITUDES)
            ):
                continue
            dt = rec.t[1] - rec.t[0]
            speed = kinematics.angular_speed(rec.gaze, dt)
            ax.plot(1000 * rec.t[1:150], speed[:149], label=f"{rec.shift.heading:g} deg")
            peak = float(laws.itti_peak_velocity(rec.shift.heading))
            ax.axhline(peak, color="grey", linewidth=0.5, linestyle=":")
        ax.set_title(f"{name}: eye-only saccades (dotted: Itti peak)")
        ax.set_xlabel("ms")
        ax.set_ylabel("gaze velocity, deg/s")
        ax.legend(fontsize=8)
    return _save(fig, path)


def _main_sequence_plot(path: Path, measures: dict) -> Path:
    fig, axes = _figure(1, 2, (11.0, 4.0))
    a = np.linspace(1, 45, 100)
    speed, time = axes[0][0], axes[0][1]
    speed.plot(a, laws.itti_peak_velocity(a), color="black", label="Itti et al. 2003")
    for amp, low, high in ((5, 155, 271), (15, 252, 452), (30, 321, 589)):
        speed.plot([amp, amp], [low, high], color="grey", linewidth=4, alpha=0.5)
    time.plot(a, 1000 * laws.saccade_duration(a), color="black", label="2.2 A + 21 ms")
    time.fill_between(
        a,
        1000 * laws.saccade_duration(a) - np.maximum(10, 0.25 * 1000 * laws.saccade_duration(a)),
        1000 * laws.saccade_duration(a) + np.maximum(10, 0.25 * 1000 * laws.saccade_duration(a)),
        color="grey",
        alpha=0.3,
    )
    for name, m in measures.items():
        eyes = sorted((s.heading, v) for s, v in m.items() if s.influence == "EYES" and not s.pitch)
        speed.plot(
            [h for h, _ in eyes], [v["eye_peak_velocity"] for _, v in eyes], "o-", label=name
        )
        time.plot(
            [h for h, _ in eyes], [1000 * v["saccade_duration"] for _, v in eyes], "o-", label=name
        )
    speed.set_title("peak velocity (bars: normative mean +- 2 SD)")
    speed.set_xlabel("amplitude, deg")
    speed.set_ylabel("deg/s")
    speed.legend(fontsize=8)
    time.set_title("duration (band: +- max(10 ms, 25 %))")
    time.set_xlabel("amplitude, deg")
    time.set_ylabel("ms")
    time.legend(fontsize=8)
    return _save(fig, path)


def _share_plot(path: Path, measures: dict) -> Path:
    fig, axes = _figure(1, 2, (11.0, 4.0))
    head, torso = axes[0][0], axes[0][1]
    a = np.linspace(0, 90, 181)
    head.plot(a, 100 * laws.head_amplitude(a) / np.maximum(a, 1e-9), color="black", label="law")
    torso.plot(a, laws.torso_amplitude(a), color="black", label="law (Pejsa et al. 2015)")
    for name, m in measures.items():
        neck = sorted((s.heading, v) for s, v in m.items() if s.influence == "NECK" and not s.pitch)
        waist = sorted((s.heading, v) for s, v in m.items() if s.influence == "WAIST")
        head.plot([h for h, _ in neck], [100 * v["head_share"] for _, v in neck], "o-", label=name)
        torso.plot([h for h, _ in waist], [v["torso"] for _, v in waist], "o-", label=name)
    head.set_title("head share of horizontal shifts (influence NECK)")
    head.set_xlabel("amplitude, deg")
    head.set_ylabel("%")
    head.legend(fontsize=8)
    torso.set_title("torso turn (influence WAIST)")
    torso.set_xlabel("amplitude, deg")
    torso.set_ylabel("deg")
    torso.legend(fontsize=8)
    return _save(fig, path)


def _blink_plot(path: Path, seconds: float = BLINK_SECONDS, rate: float = 60.0) -> Path:
    """A human-profile character shifting between two targets 50 degrees apart every 2.5 s,
    and one 10 degrees off now and then: its eyeBlinkLeft channel over time."""
    world = World(rate=rate, profile=profiles.HUMAN)
    world.add_character("Brad")
    for name, heading in (("left", 25.0), ("right", -25.0), ("near", -15.0)):
        h = math.radians(heading)
        world.set_pawn(name, (2.0 * math.sin(h), 1.6, 2.0 * math.cos(h)))
    order = ("left", "right", "left", "near")
    t, blink, shifts = [], [], []
    for k in range(round(seconds * rate)):
        if k % round(2.5 * rate) == 0:
            target = order[(k // round(2.5 * rate)) % len(order)]
            world.submit_bml(f'<bml id="s{k}"><gazeShift id="g" target="{target}"/></bml>', "Brad")
            shifts.append(k / rate)
        world.tick()
        frame = frame_dict(world.snapshot())
        t.append(world.time)
        blink.append(frame["characters"]["Brad"]["channels"]["eyeBlinkLeft"])
    fig, axes = _figure(1, 1, (11.0, 3.0))
    ax = axes[0][0]
    ax.plot(t, blink, color="black", linewidth=0.8)
    for s in shifts:
        ax.axvline(s, color="tab:blue", linewidth=0.6, alpha=0.6)
    ax.set_title("eyeBlinkLeft of a human-profile character (blue: gaze shifts)")
    ax.set_xlabel("s")
    ax.set_ylabel("weight")
    return _save(fig, path)
