"""The amplitude battery: gaze shifts of every size realized offline and measured against the
literature's bands (../shared/reference/gaze-physiology.md §5).

`record` realizes a battery of shifts (eye-only, head and whole-body; horizontal and vertical)
in one World at a high tick rate, one character per shift, and keeps each character's gaze,
eye-in-head, head and torso directions tick by tick; `measure` turns one recording into the
kinematic measures (durations, peak velocities, latencies, shares); `bands` checks them
against the bands. `gaze-realizer report kinematics` (realizer.report) writes the table and
the plots; tests/test_gaze_bands.py asserts the bands.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from gaze import laws, quat
from gaze.keys import Key
from gaze.skeleton import forward_kinematics

from .world import World

# Eyes count as moving above this angular velocity, the head and torso above theirs (deg/s):
# gaze-physiology §5, "define onset and offset by a velocity threshold".
EYE_THRESHOLD = 30.0
HEAD_THRESHOLD = 10.0
# A direction turning slower than this (deg/s) is at rest: the ends of a movement.
REST_THRESHOLD = 1.0
# Targets of the battery stand this far from the eyes (m): far enough for no vergence to speak of.
DISTANCE = 5.0
EYE_HEIGHT = 1.61
SPACING = 3.0

Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Shift:
    """One shift of the battery: from straight ahead to `heading` (left +) and `pitch` (up +)
    degrees, moving the keys of BML `influence`."""

    influence: str
    heading: float
    pitch: float = 0.0

    @property
    def amplitude(self) -> float:
        return float(np.degrees(_angle(Z, _direction(self.heading, self.pitch))))

    @property
    def name(self) -> str:
        return f"{self.influence} {self.heading:+g}/{self.pitch:+g}"


def battery() -> list[Shift]:
    """Eye-only shifts of 5-40 deg, head (NECK) shifts of 5-90 deg, whole-body (WAIST) shifts
    of 10-90 deg, horizontal, and vertical eye-only and head shifts of 5-30 deg up and down."""
    out = [Shift("EYES", a) for a in (5, 10, 15, 20, 30, 40)]
    out += [Shift("NECK", a) for a in (5, 10, 15, 20, 30, 40, 60, 90)]
    out += [Shift("WAIST", a) for a in (10, 20, 30, 40, 60, 90)]
    out += [Shift("EYES", 0, p) for p in (5, 10, 20, -10, -20)]
    out += [Shift("NECK", 0, p) for p in (10, 20, 30, -10, -30)]
    return out


@dataclass
class Recording:
    """A shift's trace, one row a tick: `t` (T,) s, and directions (T, 3) in the character's
    frame: `gaze` (the left eye's +Z), `head` (the skull's), `torso` (the chest's top joint's),
    `target` (from the left eye to the target); `eye_in_head` (T,) deg."""

    shift: Shift
    t: np.ndarray
    gaze: np.ndarray
    head: np.ndarray
    torso: np.ndarray
    target: np.ndarray
    eye_in_head: np.ndarray = field(default_factory=lambda: np.zeros(0))


def record(
    profile: str, shifts: Sequence[Shift] | None = None, rate: float = 1000.0, seconds: float = 1.5
) -> list[Recording]:
    """Realize `shifts` (the battery) in motion `profile` at `rate` Hz for `seconds`, all in one
    World, each from straight ahead at t = 0."""
    shifts = battery() if shifts is None else list(shifts)
    world = World(rate=rate, max_characters=max(1, len(shifts)), profile=profile)
    names = [f"k{i}" for i in range(len(shifts))]
    targets = []
    for i, (name, shift) in enumerate(zip(names, shifts, strict=True)):
        origin = np.array([SPACING * i, 0.0, 0.0])
        world.add_character(name, "smartbody", origin)
        target = (
            origin
            + np.array([0.0, EYE_HEIGHT, 0.0])
            + DISTANCE * _direction(shift.heading, shift.pitch)
        )
        targets.append(target - origin)
        world.set_pawn(f"t{i}", target)
        world.submit_bml(
            f'<bml id="b"><gazeShift id="g" target="t{i}" influence="{shift.influence}"/></bml>',
            name,
        )
    skeleton = world.skeleton(names[0])
    eye = skeleton.eyes[0]
    head = skeleton.key_joints[Key.HEAD][-1]
    chest = skeleton.key_joints[Key.CHEST][-1]
    ticks = round(seconds * rate)
    t = np.arange(1, ticks + 1) / rate
    dirs = np.zeros((3, ticks, len(shifts), 3))
    eye_pos = np.zeros((ticks, len(shifts), 3))
    for k in range(ticks):
        world.tick()
        snap = world.snapshot()
        local = snap.stacked.reshape(len(shifts), -1, 4)
        pos, rot = forward_kinematics(
            skeleton, np.zeros((len(shifts), 3)), quat.identity(len(shifts)), local
        )
        eye_pos[k] = pos[:, eye]
        for n, joint in enumerate((eye, head, chest)):
            dirs[n, k] = quat.rotate(rot[:, joint], Z)
    out = []
    for i, shift in enumerate(shifts):
        gaze, head_dir, torso = dirs[0, :, i], dirs[1, :, i], dirs[2, :, i]
        eye_in_head = np.degrees(_angle(gaze, head_dir))
        to_target = targets[i] - eye_pos[:, i]
        to_target /= np.linalg.norm(to_target, axis=-1, keepdims=True)
        out.append(Recording(shift, t, gaze, head_dir, torso, to_target, eye_in_head))
    return out


def measure(rec: Recording) -> dict[str, float]:
    """The kinematic measures of one recording (degrees, seconds, deg/s); NaN where a measure
    does not apply (no head movement to time, say)."""
    dt = rec.t[1] - rec.t[0]
    gaze_speed = angular_speed(np.vstack((Z, rec.gaze)), dt)
    head_speed = angular_speed(np.vstack((Z, rec.head)), dt)
    torso_speed = angular_speed(np.vstack((Z, rec.torso)), dt)
    amplitude = rec.shift.amplitude
    out: dict[str, float] = {"amplitude": amplitude}
    moving = np.flatnonzero(gaze_speed > EYE_THRESHOLD)
    # The eye saccade: the first run of samples above the threshold.
    if len(moving):
        start = moving[0]
        stops = np.flatnonzero(gaze_speed[start:] <= EYE_THRESHOLD)
        end = start + (stops[0] if len(stops) else len(gaze_speed) - start)
        peak = start + int(np.argmax(gaze_speed[start:end]))
        vpk = float(gaze_speed[peak])
        # The whole movement: the run of samples moving at all (above REST_THRESHOLD) around
        # the saccade. Its first and last velocities tell a step at onset or landing; over it
        # the peak/mean ratio is taken, the mean the angle covered over its duration.
        still = gaze_speed <= REST_THRESHOLD
        before = np.flatnonzero(still[:start])
        first = before[-1] + 1 if len(before) else 0
        after = np.flatnonzero(still[end:])
        last = end + after[0] if len(after) else len(gaze_speed)
        span = np.degrees(_angle(rec.gaze[max(first - 1, 0)], rec.gaze[last - 1]))
        out |= {
            "eye_onset": start * dt,
            "saccade_duration": (end - start) * dt,
            "eye_peak_velocity": vpk,
            "time_to_peak": (peak - start + 0.5) / max(end - start, 1),
            "peak_over_mean": vpk * (last - first) * dt / max(span, 1e-9),
            "velocity_step": float(max(gaze_speed[first], gaze_speed[last - 1]) / vpk),
            "max_eye_velocity": float(gaze_speed.max()),
        }
    head_moving = np.flatnonzero(head_speed > HEAD_THRESHOLD)
    out["head_onset"] = head_moving[0] * dt if len(head_moving) else math.nan
    out["head_latency"] = out["head_onset"] - out.get("eye_onset", math.nan)
    out["head_peak_velocity"] = float(head_speed.max())
    out["head_share"] = float(np.degrees(_angle(Z, rec.head[-1]))) / amplitude
    torso_moving = np.flatnonzero(torso_speed > HEAD_THRESHOLD)
    out["torso_onset"] = torso_moving[0] * dt if len(torso_moving) else math.nan
    out["torso"] = float(np.degrees(_angle(Z, rec.torso[-1])))
    out["eye_in_head_final"] = float(rec.eye_in_head[-1])
    out["eye_in_head_max"] = float(rec.eye_in_head.max())
    out["final_error"] = float(np.degrees(_angle(rec.gaze[-1], rec.target[-1])))
    # After the eyes land (gaze within 1 deg of the target), gaze stays on target while the
    # head finishes (the VOR).
    on = np.flatnonzero(np.degrees(_angle(rec.gaze, rec.target)) < 1.0)
    if len(on):
        after = slice(on[0] + int(0.02 / dt), None)
        out["error_after_landing"] = float(
            np.degrees(_angle(rec.gaze[after], rec.target[after])).max()
        )
        head_after = head_speed[after]
        eye_after = _speed_of(rec.eye_in_head, dt)[after]
        turning = head_after > 20.0
        out["vor_gain"] = (
            float(np.median(eye_after[turning] / head_after[turning]))
            if turning.any()
            else math.nan
        )
    return out


@dataclass(frozen=True)
class Band:
    """A literature band: `check` takes every measure by shift and returns (value shown, pass)."""

    code: str
    what: str
    band: str
    source: str
    check: Callable[[dict[Shift, dict[str, float]]], tuple[str, bool]]


def _pick(m: dict[Shift, dict[str, float]], influence: str, heading: float, pitch: float = 0.0):
    return m[Shift(influence, heading, pitch)]


def _all(values: list[tuple[float, float, float]], fmt: str = "{:.0f}") -> tuple[str, bool]:
    """(value, low, high) triples: shown as the values, passing when each is within."""
    shown = ", ".join(fmt.format(v) for v, _, _ in values)
    return shown, all(lo <= v <= hi for v, lo, hi in values)


def _duration_band(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    rows = []
    for a in (5, 10, 20, 30):
        d = 1000 * _pick(m, "EYES", a)["saccade_duration"]
        centre = 1000 * float(laws.saccade_duration(a))
        tol = max(10.0, 0.25 * centre)
        rows.append((d, centre - tol, centre + tol))
    return _all(rows, "{:.0f} ms")


def _peak_band(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    # PMC6143243 normative means +- 2 SD, horizontal 5/15/30 deg
    rows = [
        (_pick(m, "EYES", 5)["eye_peak_velocity"], 155, 271),
        (_pick(m, "EYES", 15)["eye_peak_velocity"], 252, 452),
        (_pick(m, "EYES", 30)["eye_peak_velocity"], 321, 589),
    ]
    return _all(rows, "{:.0f} deg/s")


def _vertical_peak_band(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    # PMC6143243 vertical means +- 2 SD at 5/10/20 deg
    rows = [
        (_pick(m, "EYES", 0, 5)["eye_peak_velocity"], 136, 280),
        (_pick(m, "EYES", 0, 10)["eye_peak_velocity"], 203, 403),
        (_pick(m, "EYES", 0, 20)["eye_peak_velocity"], 249, 533),
    ]
    return _all(rows, "{:.0f} deg/s")


def _ceiling(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    top = max(v.get("max_eye_velocity", 0.0) for v in m.values())
    return f"{top:.0f} deg/s", top <= laws.MAX_EYE_DEG_PER_S


def _saturation(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    r = _pick(m, "EYES", 40)["eye_peak_velocity"] / _pick(m, "EYES", 20)["eye_peak_velocity"]
    return f"{r:.2f}", r <= 1.25


def _profile_peak(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    values = [_pick(m, "EYES", a)["time_to_peak"] for a in (5, 10, 15, 20)]
    shown = ", ".join(f"{100 * v:.0f} %" for v in values)
    ok = all(0.30 <= v <= 0.55 for v in values) and all(
        b <= a + 0.02 for a, b in itertools.pairwise(values)
    )
    return shown, ok


def _no_steps(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    # the velocity of the first and the last moving sample, at 1 kHz
    values = [_pick(m, "EYES", a)["velocity_step"] for a in (5, 10, 20, 30)]
    return ", ".join(f"{100 * v:.0f} %" for v in values), all(v < 0.10 for v in values)


def _peak_mean(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    return _all(
        [(_pick(m, "EYES", a)["peak_over_mean"], 1.4, 2.0) for a in (5, 10, 20, 30)], "{:.2f}"
    )


def _latency(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    rows = [(1000 * _pick(m, "NECK", a)["head_latency"], 1.0, 150.0) for a in (20, 30, 40, 60, 90)]
    return _all(rows, "{:.0f} ms")


def _vor(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    rows = [(_pick(m, "NECK", a)["error_after_landing"], 0.0, 1.0) for a in (30, 60, 90)]
    return _all(rows, "{:.2f} deg")


def _vor_gain(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    rows = [(_pick(m, "NECK", a)["vor_gain"], 0.9, 1.1) for a in (30, 60, 90)]
    return _all(rows, "{:.2f}")


def _small_head(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    return _all([(100 * _pick(m, "NECK", a)["head_share"], 0, 30) for a in (5, 10, 15)], "{:.0f} %")


def _large_head(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    at60, at90 = _pick(m, "NECK", 60), _pick(m, "NECK", 90)
    rows = [
        (100 * at60["head_share"], 40, 100),
        (at60["eye_in_head_final"], 0, 45),
        (100 * at90["head_share"], 50, 100),
    ]
    return _all(rows, "{:.0f}")


def _monotone(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    amps = (10, 15, 20, 30, 40, 60, 90)
    share = [_pick(m, "NECK", a)["head_share"] * a for a in amps]
    peak = [_pick(m, "NECK", a)["head_peak_velocity"] for a in amps]
    rho = min(_spearman(amps, share), _spearman(amps, peak))
    return f"rho {rho:.2f}", rho > 0.9


def _head_velocity(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    return _all([(_pick(m, "NECK", a)["head_peak_velocity"], 50, 300) for a in (30, 60, 90)])


def _vertical_head(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    r = _pick(m, "NECK", 0, 30)["head_share"] / max(_pick(m, "NECK", 30)["head_share"], 1e-9)
    return f"{r:.2f}", r <= 0.8


def _torso_small(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    return _all([(_pick(m, "WAIST", a)["torso"], 0, 1) for a in (10, 20, 30)], "{:.1f} deg")


def _torso_large(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    rows = [(_pick(m, "WAIST", 60)["torso"], 1.3, 3.9), (_pick(m, "WAIST", 90)["torso"], 3.0, 9.0)]
    return _all(rows, "{:.1f} deg")


def _torso_after_head(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    rows = [_pick(m, "WAIST", a) for a in (60, 90)]
    gaps = [1000 * (r["torso_onset"] - r["head_onset"]) for r in rows]
    return ", ".join(f"{g:.0f} ms" for g in gaps), all(g > 0 for g in gaps)


def _accuracy(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    worst = max(v["final_error"] for s, v in m.items() if s.influence != "EYES" or s.amplitude < 30)
    return f"{worst:.3f} deg", worst < 0.5


def _omr(m: dict[Shift, dict[str, float]]) -> tuple[str, bool]:
    worst = max(v["eye_in_head_max"] for v in m.values())
    return f"{worst:.1f} deg", worst <= 45.5


BANDS: tuple[Band, ...] = (
    Band(
        "E1",
        "saccade duration at 5/10/20/30 deg",
        "2.2 A + 21 ms +- max(10 ms, 25 %)",
        "Carpenter 1988 via Knox",
        _duration_band,
    ),
    Band(
        "E2",
        "peak velocity, horizontal 5/15/30 deg",
        "155-271, 252-452, 321-589 deg/s",
        "PMC6143243 (mean +- 2 SD)",
        _peak_band,
    ),
    Band(
        "E2v",
        "peak velocity, vertical 5/10/20 deg",
        "136-280, 203-403, 249-533 deg/s",
        "PMC6143243 (mean +- 2 SD)",
        _vertical_peak_band,
    ),
    Band("E2c", "fastest eye velocity anywhere", "<= 700 deg/s", "Fuchs 1967", _ceiling),
    Band(
        "E2s",
        "peak velocity 40 deg / 20 deg",
        "<= 1.25 (saturation)",
        "Itti et al. 2003",
        _saturation,
    ),
    Band(
        "E3a",
        "time to peak, 5/10/15/20 deg",
        "30-55 %, not rising with A",
        "Van Opstal & Van Gisbergen 1987",
        _profile_peak,
    ),
    Band(
        "E3b",
        "velocity at onset and landing / peak",
        "< 10 % (no step)",
        "gaze-physiology E3",
        _no_steps,
    ),
    Band("E3c", "peak / mean velocity", "1.4-2.0", "Evinger et al. 1984", _peak_mean),
    Band("E4", "eye-in-head, every shift", "<= 45 deg (OMR)", "Guitton & Volle 1987", _omr),
    Band("A", "final gaze error", "< 0.5 deg", "gaze-physiology §5", _accuracy),
    Band(
        "H1",
        "head latency after the eyes, 20-90 deg",
        "1-150 ms (eyes first)",
        "J-STAGE jibi1954 24 p559",
        _latency,
    ),
    Band("H2", "gaze error after landing, 30/60/90 deg", "< 1 deg", "Cullen et al. 2004", _vor),
    Band("H2g", "VOR gain after landing, 30/60/90 deg", "0.9-1.1", "Cullen et al. 2004", _vor_gain),
    Band(
        "H3", "head share of 5/10/15 deg shifts", "<= 30 %", "Freedman & Sparks 1997", _small_head
    ),
    Band(
        "H4",
        "head share 60 deg, eye-in-head 60 deg, head share 90 deg",
        ">= 40 %, <= 45 deg, >= 50 %",
        "Tomlinson & Bahra 1986; Guitton & Volle 1987",
        _large_head,
    ),
    Band(
        "H5",
        "head amplitude and peak velocity vs A",
        "Spearman rho > 0.9",
        "Zangemeister et al. 1981",
        _monotone,
    ),
    Band(
        "H5v",
        "head peak velocity, 30/60/90 deg",
        "50-300 deg/s",
        "gaze-physiology H5",
        _head_velocity,
    ),
    Band(
        "H6",
        "head share vertical 30 / horizontal 30",
        "<= 0.8",
        "Freedman & Sparks 1997",
        _vertical_head,
    ),
    Band("T1", "torso at 10/20/30 deg", "<= 1 deg", "McCluskey & Cullen 2007", _torso_small),
    Band("T1b", "torso at 60/90 deg", "2.6, 6.0 deg +- 50 %", "Pejsa et al. 2015", _torso_large),
    Band(
        "T1c",
        "torso onset after head onset, 60/90 deg",
        "> 0 ms",
        "McCluskey & Cullen 2007",
        _torso_after_head,
    ),
)


def bands(recordings: Sequence[Recording]) -> list[tuple[Band, str, bool]]:
    """Each band with the value it was measured at and whether it passes."""
    measures = {r.shift: measure(r) for r in recordings}
    return [(b, *b.check(measures)) for b in BANDS]


def _direction(heading: float, pitch: float) -> np.ndarray:
    h, p = math.radians(heading), math.radians(pitch)
    return np.array([math.sin(h) * math.cos(p), math.sin(p), math.cos(h) * math.cos(p)])


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def angular_speed(dirs: np.ndarray, dt: float) -> np.ndarray:
    """Angular speed (deg/s) `(T,)` between successive directions `(T + 1, 3)`."""
    return np.degrees(_angle(dirs[:-1], dirs[1:])) / dt


def _speed_of(angle_deg: np.ndarray, dt: float) -> np.ndarray:
    """|d angle / dt| (deg/s) `(T,)` of a scalar angle `(T,)`, 0 at the first sample."""
    return np.abs(np.diff(angle_deg, prepend=angle_deg[0])) / dt


def _spearman(x: Sequence[float], y: Sequence[float]) -> float:
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    if np.std(rx) == 0 or np.std(ry) == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])
