"""Gaze Warping Transformations (Lance & Marsella; AAMAS 2009 paper §4.2): pure math, no files.

A *keyframed shift* is a set of motion curves (one degree of freedom each, named
``<segment>.<dof>``, e.g. ``head.pitch``), each a sequence of ``n`` keyframes
``(frame, value)``.  A *GWT* holds, per curve, the time scales ``c_1 .. c_{n-1}``
(equation 1) and the spatial offsets ``b_0 .. b_{n-1}`` (equation 2) that turn a
neutral shift into an expressive one.

``c_0`` is undefined in the paper (there is no keyframe before the first).  Here it
is not stored: applying a GWT anchors the first keyframe of the new shift at the
neutral shift's first keyframe time (both shifts start together), and equation 4
averages the ``n - 1`` defined scales (the paper's ``1/n`` over ``i = 0..n`` reads as
"the mean of the defined ``c_i``").

Angles are degrees; positive pitch looks down (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Literal, TypeVar

import numpy as np

DOFS: tuple[str, ...] = ("x", "y", "z", "pitch", "heading", "roll")
ANGLE_DOFS: tuple[str, ...] = ("pitch", "heading", "roll")
# Paper §4.2.3: "head, shoulder, and torso joints ... for the head, chest, and back keys".
SEGMENT_KEYS: Mapping[str, str] = {"head": "HEAD", "shoulders": "CHEST", "torso": "BACK"}
DistillMode = Literal["signed", "as_written"]
DISTILL_MODES: tuple[str, ...] = ("signed", "as_written")
# Fractions of a recorded shift's progress at which keyframes are placed (see keyframe_indices).
PROGRESS_FRACTIONS: tuple[float, ...] = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)
_T = TypeVar("_T")


class GWTError(ValueError):
    """A shift or GWT that cannot be used; the message says what is wrong and what is expected."""


# --- equations 1-4 -------------------------------------------------------------------------


def time_scales(ut: np.ndarray, vt: np.ndarray) -> np.ndarray:
    """Equation 1: ``c_i = (ut_i - ut_{i-1}) / (vt_i - vt_{i-1})`` for ``i = 1 .. n-1``.

    ``ut``, ``vt``: ``(..., n)`` keyframe times of the expressive and neutral curve.
    Returns ``(..., n-1)``.  Keyframe times must strictly increase.
    """
    # Paper eq. 1 (§4.2.1)
    du = np.diff(np.asarray(ut, dtype=float), axis=-1)
    dv = np.diff(np.asarray(vt, dtype=float), axis=-1)
    if np.any(du <= 0) or np.any(dv <= 0):
        raise GWTError("keyframe times must strictly increase in both shifts")
    return du / dv


def spatial_offsets(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Equation 2: ``b_i = u_i - v_i``; ``u``, ``v``: ``(..., n)`` values -> ``(..., n)``."""
    # Paper eq. 2 (§4.2.1)
    return np.asarray(u, dtype=float) - np.asarray(v, dtype=float)


def bias_as_written(b: np.ndarray) -> np.ndarray:
    """Equation 3 as printed: ``p = max_i b_i`` over the last axis of ``b`` ``(..., n)``.

    A raised head has negative offsets, so this yields about 0 for it.
    """
    # Paper eq. 3 (§4.2.3)
    return np.max(np.asarray(b, dtype=float), axis=-1)


def bias_signed(b: np.ndarray) -> np.ndarray:
    """Equation 3 read as "the maximum offset": the ``b_i`` of largest magnitude, with its sign.

    ``b``: ``(..., n)``; returns ``(...)``.  Ties keep the first keyframe's value.
    """
    # Paper eq. 3 (§4.2.3), "the maximum offset for each joint angle", sign kept
    arr = np.asarray(b, dtype=float)
    idx = np.argmax(np.abs(arr), axis=-1)
    return np.take_along_axis(arr, idx[..., None], axis=-1)[..., 0]


def velocity_factor(c: np.ndarray) -> float:
    """Equation 4: ``v = (mean c_i)^-1``; ``c``: defined time scales, any shape (no ``c_0``).

    With no scales at all (single-keyframe curves) the timing is unchanged: 1.
    """
    # Paper eq. 4 (§4.2.3)
    arr = np.asarray(c, dtype=float).ravel()
    if arr.size == 0:
        return 1.0
    mean = float(np.mean(arr))
    if not (math.isfinite(mean) and mean > 0):
        raise GWTError(f"time scales must be finite and > 0 on average, got mean {mean!r}")
    return 1.0 / mean


# --- data -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Curve:
    """One motion curve's keyframes: ``frames`` ``(n,)`` increasing, ``values`` ``(n,)``."""

    frames: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        f = np.asarray(self.frames, dtype=float)
        v = np.asarray(self.values, dtype=float)
        if f.ndim != 1 or f.shape != v.shape or f.size == 0:
            raise GWTError(f"a curve needs n >= 1 (frame, value) keyframes, got {f.shape} frames")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(v))):
            raise GWTError("curve frames and values must be finite numbers")
        if np.any(np.diff(f) <= 0):
            raise GWTError(f"curve keyframe frames must strictly increase, got {f.tolist()}")
        object.__setattr__(self, "frames", f)
        object.__setattr__(self, "values", v)


@dataclass(frozen=True)
class Shift:
    """A keyframed gaze shift: named curves at ``fps`` frames per second."""

    curves: Mapping[str, Curve]
    fps: float = 30.0
    name: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise GWTError(f"fps must be a positive number, got {self.fps!r}")
        for name in self.curves:
            check_curve_name(name)


@dataclass(frozen=True)
class CurveWarp:
    """One curve's GWT: time scales ``c`` ``(n-1,)`` (c_1..c_{n-1}), offsets ``b`` ``(n,)``."""

    c: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.c, dtype=float)
        b = np.asarray(self.b, dtype=float)
        if b.ndim != 1 or b.size == 0 or c.shape != (b.size - 1,):
            raise GWTError(
                f"a curve warp needs n offsets and n-1 time scales, got {c.shape}, {b.shape}"
            )
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(b))):
            raise GWTError("time scales and offsets must be finite numbers")
        if np.any(c <= 0):
            raise GWTError(f"time scales must be > 0, got {c.tolist()}")
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "b", b)

    @property
    def retimes(self) -> bool:
        """True when some c_i differs from 1."""
        return bool(np.any(self.c != 1.0))

    @property
    def offsets(self) -> bool:
        """True when some b_i differs from 0."""
        return bool(np.any(self.b != 0.0))


@dataclass(frozen=True)
class GWT:
    """A Gaze Warping Transformation: one ``CurveWarp`` per motion curve."""

    curves: Mapping[str, CurveWarp]
    name: str = ""


@dataclass(frozen=True)
class Distilled:
    """Controller parameters distilled from a GWT (paper §4.2.3).

    ``bias``: key name (HEAD, CHEST, BACK) -> {"pitch", "heading", "roll"} degrees;
    ``speed_factor``: the multiplier of the controller's speeds (equation 4).
    """

    bias: Mapping[str, Mapping[str, float]]
    speed_factor: float


def check_curve_name(name: str) -> tuple[str, str]:
    """Split ``segment.dof``; GWTError naming the curve and the valid dofs if malformed."""
    segment, _, dof = name.rpartition(".")
    if not segment or dof not in DOFS:
        raise GWTError(f"curve name {name!r} must be '<segment>.<dof>' with dof one of {DOFS}")
    return segment, dof


# --- derive, apply, compose, distill --------------------------------------------------------


def derive(neutral: Shift, expressive: Shift, name: str = "") -> GWT:
    """The GWT that turns ``neutral`` into ``expressive`` (equations 1 and 2, per curve).

    Both shifts must have the same curves with the same number of keyframes per curve.
    """
    missing = sorted(set(neutral.curves) ^ set(expressive.curves))
    if missing:
        raise GWTError(f"both shifts need the same curves; only in one of them: {missing}")
    warps = {}
    for key in sorted(neutral.curves):
        v, u = neutral.curves[key], expressive.curves[key]
        if v.frames.size != u.frames.size:
            raise GWTError(
                f"curve {key!r}: the neutral shift has {v.frames.size} keyframes, "
                f"the expressive one {u.frames.size}; they must match"
            )
        u_frames = u.frames * (neutral.fps / expressive.fps)
        warps[key] = CurveWarp(
            c=time_scales(u_frames, v.frames), b=spatial_offsets(u.values, v.values)
        )
    return GWT(curves=warps, name=name)


def apply(gwt: GWT, neutral: Shift, name: str = "") -> Shift:
    """Layer ``gwt`` onto a new neutral shift: retime its keyframes by ``c``, offset them by ``b``.

    The first keyframe keeps the neutral time (c_0 undefined, see the module doc);
    curves the GWT does not name pass through unchanged.
    """
    out = {}
    for key, curve in neutral.curves.items():
        warp = gwt.curves.get(key)
        if warp is None:
            out[key] = curve
            continue
        if warp.b.size != curve.frames.size:
            raise GWTError(
                f"curve {key!r}: the GWT has {warp.b.size} keyframes, the shift {curve.frames.size}"
            )
        steps = np.diff(curve.frames) * warp.c
        frames = curve.frames[0] + np.concatenate(([0.0], np.cumsum(steps)))
        out[key] = Curve(frames=frames, values=curve.values + warp.b)
    return Shift(curves=out, fps=neutral.fps, name=name)


def compose(gwts: Iterable[GWT], name: str = "") -> GWT:
    """Compose GWTs that transform different things into one.

    Each curve's timing (c) and its offsets (b) may each come from at most one GWT: a
    velocity GWT retimes every curve and a posture GWT offsets a few, so they compose;
    two GWTs that both offset (or both retime) the same curve are refused (paper §4.2.2).
    """
    timing: dict[str, tuple[str, CurveWarp]] = {}
    spatial: dict[str, tuple[str, CurveWarp]] = {}
    sizes: dict[str, int] = {}
    for index, gwt in enumerate(gwts):
        label = gwt.name or f"#{index}"
        for key, warp in gwt.curves.items():
            sizes.setdefault(key, warp.b.size)
            for wanted, table in ((warp.retimes, timing), (warp.offsets, spatial)):
                if not wanted:
                    continue
                if key in table:
                    raise GWTError(
                        f"cannot compose {table[key][0]!r} and {label!r}: both change curve {key!r}"
                    )
                table[key] = (label, warp)
    out = {}
    for key in sorted(sizes):
        t, s = timing.get(key), spatial.get(key)
        if t and s and t[1].b.size != s[1].b.size:
            raise GWTError(f"curve {key!r}: {t[0]!r} and {s[0]!r} have different keyframe counts")
        size = (t or s)[1].b.size if (t or s) else sizes[key]
        c = t[1].c if t else np.ones(size - 1)
        b = s[1].b if s else np.zeros(size)
        out[key] = CurveWarp(c=c, b=b)
    return GWT(curves=out, name=name)


def distill(gwt: GWT, mode: DistillMode = "signed") -> Distilled:
    """Controller parameters from a GWT (paper §4.2.3).

    The head, shoulders and torso angle curves give the HEAD, CHEST and BACK key bias
    (equation 3, ``mode`` "signed" by default or "as_written"); every curve's time
    scales give one speed factor (equation 4).  Position curves are not used: the
    controller has no translation parameters.
    """
    if mode not in DISTILL_MODES:
        raise GWTError(f"distill mode {mode!r} is unknown; expected one of {DISTILL_MODES}")
    pick = bias_signed if mode == "signed" else bias_as_written
    bias: dict[str, dict[str, float]] = {}
    for key_name in SEGMENT_KEYS.values():
        bias[key_name] = {dof: 0.0 for dof in ANGLE_DOFS}
    for curve, warp in gwt.curves.items():
        segment, dof = check_curve_name(curve)
        key_name = SEGMENT_KEYS.get(segment)
        if key_name is not None and dof in ANGLE_DOFS:
            bias[key_name][dof] = float(pick(warp.b))
    scales = [warp.c for warp in gwt.curves.values()]
    speed = velocity_factor(np.concatenate(scales)) if scales else 1.0
    return Distilled(bias=bias, speed_factor=speed)


# --- keyframes from recordings --------------------------------------------------------------


def keyframe_indices(
    samples: np.ndarray, fractions: Iterable[float] = PROGRESS_FRACTIONS
) -> np.ndarray:
    """Frame indices where a recorded shift first reaches each fraction of its progress.

    ``samples``: ``(F, m)`` values of m curves over F frames.  Progress is the distance
    from the first frame's pose divided by the largest distance reached, so the same
    fractions in a neutral and an expressive recording mark corresponding moments.
    Returns ``(k,)`` strictly increasing indices, one per fraction: a fraction reached on
    the same frame as the one before moves to the next frame, so every recording of a
    shift gets the same number of keyframes.
    """
    arr = np.asarray(samples, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < 2:
        raise GWTError(f"a recording needs (frames >= 2, curves) samples, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GWTError("recorded samples must be finite numbers")
    dist = np.linalg.norm(arr - arr[0], axis=1)
    peak = float(dist.max())
    if peak <= 0.0:
        raise GWTError("the recording does not move: every frame equals the first")
    progress = dist / peak
    indices: list[int] = []
    for f in fractions:
        reached = int(np.argmax(progress >= min(max(f, 0.0), 1.0) - 1e-12))
        indices.append(max(reached, indices[-1] + 1) if indices else reached)
    if indices and indices[-1] >= arr.shape[0]:
        raise GWTError(
            f"a recording of {arr.shape[0]} frames is too short for {len(indices)} keyframes"
        )
    return np.asarray(indices, dtype=int)


def shift_from_samples(samples: Mapping[str, np.ndarray], fps: float, name: str = "") -> Shift:
    """A keyframed shift from densely sampled curves ``name -> (F,)``, keyed where
    ``keyframe_indices`` (over all curves together) puts the keyframes."""
    keys = sorted(samples)
    if not keys:
        raise GWTError("a recording needs at least one curve")
    matrix = np.stack([np.asarray(samples[k], dtype=float) for k in keys], axis=1)
    idx = keyframe_indices(matrix)
    curves = {k: Curve(frames=idx.astype(float), values=matrix[idx, j]) for j, k in enumerate(keys)}
    return Shift(curves=curves, fps=fps, name=name)


# --- JSON (dicts; file reading lives in server/gwt_cli.py) ----------------------------------

SHIFT_FORMAT = "gaze-realizer/shift"
GWT_FORMAT = "gaze-realizer/gwt"
DISTILLED_FORMAT = "gaze-realizer/gwt-params"


def _number(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GWTError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _named(key: str, make: Callable[..., _T], **fields: np.ndarray) -> _T:
    """``make(**fields)``, its GWTError prefixed with the curve: a file has many curves."""
    try:
        return make(**fields)
    except GWTError as exc:
        raise GWTError(f"curve {key!r}: {exc}") from None


def _expect_format(obj: object, fmt: str) -> dict:
    if not isinstance(obj, dict):
        raise GWTError(f"expected a JSON object with format {fmt!r}, got {type(obj).__name__}")
    if obj.get("format") != fmt:
        raise GWTError(f"expected format {fmt!r}, got {obj.get('format')!r}")
    if obj.get("version", 1) != 1:
        raise GWTError(f"{fmt}: version {obj.get('version')!r} is not supported; expected 1")
    if not isinstance(obj.get("curves"), dict) or not obj["curves"]:
        raise GWTError(f"{fmt}: 'curves' must be a non-empty object")
    return obj


def shift_from_json(obj: object) -> Shift:
    """Parse a keyframed shift object (format ``gaze-realizer/shift``, docs/gwt.md).

    ``{"format": ..., "fps": 30, "curves": {"head.pitch": [[frame, value], ...]}}``
    """
    data = _expect_format(obj, SHIFT_FORMAT)
    curves = {}
    for key, points in data["curves"].items():
        check_curve_name(key)
        if not isinstance(points, list) or not all(
            isinstance(p, list | tuple) and len(p) == 2 for p in points
        ):
            raise GWTError(f"curve {key!r}: expected a list of [frame, value] pairs")
        frames = [_number(p[0], f"curve {key!r} frame") for p in points]
        values = [_number(p[1], f"curve {key!r} value") for p in points]
        curves[key] = _named(key, Curve, frames=np.array(frames), values=np.array(values))
    fps = _number(data.get("fps", 30.0), "fps")
    return Shift(curves=curves, fps=fps, name=str(data.get("name", "")))


def shift_to_json(shift: Shift) -> dict:
    """The JSON object of a keyframed shift (see shift_from_json)."""
    return {
        "format": SHIFT_FORMAT,
        "version": 1,
        "name": shift.name,
        "fps": shift.fps,
        "curves": {
            k: [[float(f), float(v)] for f, v in zip(c.frames, c.values, strict=True)]
            for k, c in sorted(shift.curves.items())
        },
    }


def gwt_from_json(obj: object) -> GWT:
    """Parse a GWT object: ``{"format": "gaze-realizer/gwt", "curves": {name: {"c", "b"}}}``.

    ``c`` lists c_0..c_{n-1} with c_0 written as null (undefined, see the module doc).
    """
    data = _expect_format(obj, GWT_FORMAT)
    warps = {}
    for key, entry in data["curves"].items():
        check_curve_name(key)
        if not isinstance(entry, dict) or not isinstance(entry.get("c"), list):
            raise GWTError(f"curve {key!r}: expected an object with lists 'c' and 'b'")
        c, b = entry["c"], entry.get("b")
        if not isinstance(b, list) or len(c) != len(b) or not c or c[0] is not None:
            raise GWTError(f"curve {key!r}: 'c' and 'b' need the same length n >= 1 and c[0] null")
        warps[key] = _named(
            key,
            CurveWarp,
            c=np.array([_number(x, f"curve {key!r} c") for x in c[1:]]),
            b=np.array([_number(x, f"curve {key!r} b") for x in b]),
        )
    return GWT(curves=warps, name=str(data.get("name", "")))


def gwt_to_json(gwt: GWT) -> dict:
    """The JSON object of a GWT (see gwt_from_json)."""
    return {
        "format": GWT_FORMAT,
        "version": 1,
        "name": gwt.name,
        "curves": {
            k: {"c": [None, *map(float, w.c)], "b": list(map(float, w.b))}
            for k, w in sorted(gwt.curves.items())
        },
    }


def distilled_to_json(distilled: Distilled, mode: DistillMode = "signed", name: str = "") -> dict:
    """The JSON object of distilled controller parameters."""
    return {
        "format": DISTILLED_FORMAT,
        "version": 1,
        "name": name,
        "mode": mode,
        "speed_factor": distilled.speed_factor,
        "bias": {k: dict(v) for k, v in distilled.bias.items()},
    }
