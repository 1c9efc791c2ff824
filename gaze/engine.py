"""GazeRig: the batched SmartBody Gaze Controller for N characters sharing one skeleton.

Every character row has `layers` controller slots. A tick (`step`) runs a fixed sequence of
array operations over the active (character, slot) pairs only:

1. the body joints of every active slot are solved in parallel against the previous tick's
   pose (SmartBody's frame-to-frame relaxation; the task weights make it converge);
2. each joint's goal is task-weighted, biased, clamped by its limits, then pursued at its
   speed, then smoothed (`gaze.motion`);
3. the slots are layered over the underlying pose by their blend and fade weights, the
   additive layer (head nods) goes on top, and forward kinematics runs;
4. the eyes are solved the same way against this tick's final head pose, so they hold their
   target while the head moves (the vestibulo-ocular reflex, with no frame of lag).

Internally joint rotations are "aligned": relative to the joint's rest orientation in the
character frame, so that +Z is forward and the limits read as pitch and heading whatever the
skeleton's rest rotations are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gaze import defaults, human, profiles, quat
from gaze.keys import Key
from gaze.layering import LayerPlan, blend_layers, layer_plan
from gaze.limits import ROLL, twist_bound
from gaze.motion import pursue, smoothing_step, step_bound, weighted_goal, whole_weights
from gaze.params import ControllerParams
from gaze.skeleton import Skeleton, cheap_index, forward_kinematics
from gaze.solver import aim, aim_from_centre
from gaze.timing import hint_head_speed

# Direction targets are aimed at as points this far away (meters).
FAR = 1e6

# The working precision of joint state and of the tick: float32, as in the engines we feed;
# it halves the memory traffic of every pass (docs/gaze.md, "Precision").
DTYPE = np.float32

# A quaternion whose squared norm is this close to 1 counts as unit (float32 rounding).
UNIT_TOLERANCE = 1e-6
_UNIT_TOLERANCE = np.array(UNIT_TOLERANCE, dtype=DTYPE)  # the checks' operand (as quat.ONE)

Z_AXIS = np.array([0.0, 0.0, 1.0])

# Joint speeds (rad/s) are stored at most this fast: a faster one would overflow float32
# (sbm:joint-speed="1e300", or a time hint of 1e-300 s) into infinity, and at this speed any
# tick longer than 1e-12 s already allows the half turn that bounds a step (motion.step_bound).
MAX_SPEED = 1e12


def _check_finite(name: str, value: np.ndarray) -> None:
    if not quat.every(np.isfinite(value)):
        raise ValueError(f"{name} contains non-finite values (NaN or infinity); expected finite")


def _unit(name: str, q: np.ndarray, live: Any) -> np.ndarray:
    """`q` `(..., 4)` with its rows that are not unit normalized (in place), or `q` itself
    (read only from here on) when all are unit already; ValueError naming `name` when a row
    `live` selects is not finite.

    A unit norm proves finiteness (NaN and infinity fail the comparison), so the usual input,
    all unit, is checked in this one pass. Only the rows off unit are touched, so a row's
    result never depends on the others in the batch.
    """
    n2 = quat.dot(q, q)
    off = ~(np.abs(n2 - quat.ONE) < _UNIT_TOLERANCE)  # NaN compares False: it is off too
    if not quat.some(off):
        return q
    _check_finite(name, q[live])
    idx = np.flatnonzero(off.ravel(order="F"))
    rows = quat.rows(q, idx)
    n = np.sqrt(n2.ravel(order="F")[idx])
    unit = rows / np.maximum(n, quat.EPS)[:, None]
    fixed = np.where((n > quat.EPS)[:, None], unit, quat.identity(dtype=q.dtype))
    return quat.set_rows(q, idx, fixed.astype(q.dtype))


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape {shape}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


class GazeRig:
    """N characters sharing one Skeleton, each with `layers` controller slots.

    Arrays have `capacity` rows (C); `add_character` grows them as needed. Per-slot arrays
    are `(C, L)`; poses `(C, J, 4)` local rotations, `world_pos` `(C, J, 3)`.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        *,
        layers: int = 8,
        capacity: int = 16,
    ) -> None:
        if not isinstance(skeleton, Skeleton):
            raise ValueError(f"skeleton must be a Skeleton, got {type(skeleton).__name__}")
        if not isinstance(layers, int) or layers < 1:
            raise ValueError(f"layers must be an integer >= 1, got {layers!r}")
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
        self.skeleton = skeleton
        self.layers = layers
        self.capacity = 0
        self._setup_skeleton()
        self._params: dict[tuple[int, int], ControllerParams] = {}
        self._batch: _Batch | None = None
        self._compiled_params: dict[str, dict[str, Any]] = {}
        # The world pose (rows `(K,)`, positions `(K, J, 3)`, rotations `(K, J, 4)`, in each
        # row's root frame) of the rows an additive layer moved last tick, as the gaze left
        # them before the additive: the body solves against it, so that a gaze holding the
        # head on its target does not undo a nod over it (the eyes still solve against the
        # nodding head, which is the VOR).
        self._unadded: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._grow(capacity)

    # -- skeleton constants -------------------------------------------------------------

    def _setup_skeleton(self) -> None:
        sk = self.skeleton
        self._nj = len(sk.names)
        body = np.array(sk.body_joints, dtype=np.int64)
        eyes = np.array(sk.eyes, dtype=np.int64)
        self._body, self._eyes = body, eyes
        self._gj = np.concatenate((body, eyes))
        nb = len(body)
        self._nb = nb
        key_of = {j: k for k in Key for j in sk.key_joints[k]}
        self._gkey = np.array([int(key_of[int(j)]) for j in self._gj], dtype=np.int64)
        # Chain index for task weights: the two eyes share the top index (they are parallel).
        self._chain = np.concatenate((np.arange(nb), [nb, nb])).astype(np.float64)
        # Serial joints per key: a key's limits and bias are shared out over these.
        self._serial = np.array(
            [1 if k == Key.EYES else len(sk.key_joints[Key(k)]) for k in self._gkey], dtype=float
        )
        zero_pos, zero_rot = forward_kinematics(
            sk, np.zeros((1, 3)), quat.identity(1), sk.rest[None]
        )
        zero_pos, zero_rot = zero_pos[0], zero_rot[0]
        self._zero_pos, self._zero_rot = zero_pos.astype(DTYPE), zero_rot.astype(DTYPE)
        parents = sk.parents[self._gj]
        parent_zero = zero_rot[np.maximum(parents, 0)]
        parent_zero[parents < 0] = quat.identity()
        self._zp = parent_zero.astype(DTYPE)
        self._zj = zero_rot[self._gj].astype(DTYPE)
        self._aligned_rest = bool(np.allclose(np.abs(zero_rot[:, 3]), 1.0, atol=1e-12))
        left, right = zero_pos[eyes[0]], zero_pos[eyes[1]]
        iod = float(np.linalg.norm(left - right))
        self._iod = iod
        forward_point = 0.5 * (left + right) + np.array([0.0, 0.0, iod])
        self._fo = np.zeros((len(self._gj), 3), dtype=DTYPE)
        self._fo[:nb] = forward_point - zero_pos[body]
        # Joints whose world pose depends on an eye (their FK reruns after the eyes solve).
        self._below_eyes = bool(np.isin(sk.parents, eyes).any())
        # Cheapest indices (slices where possible) of the (joints, parents) of each phase. The
        # lowest body joint may be the skeleton's root (parent -1): it stands in for its parent
        # there, and `_solve` puts the character's root rotation in its place.
        self._root_body = bool(parents[0] < 0)
        self._sel = {
            name: (cheap_index(self._gj[g]), cheap_index(np.maximum(parents[g], 0)))
            for name, g in (("body", slice(0, nb)), ("eyes", slice(nb, nb + 2)))
        }
        not_eyes = np.ones(self._nj, dtype=bool)
        not_eyes[eyes] = False
        self._not_eyes = cheap_index(np.flatnonzero(not_eyes))
        self._not_eyes_idx = np.flatnonzero(not_eyes)

    # -- storage ------------------------------------------------------------------------

    def _grow(self, capacity: int) -> None:
        self._flush()
        old = self.capacity
        nj, ng, nl, nb = self._nj, len(self._gj), self.layers, self._nb
        rest = self.skeleton.rest
        hstate = _human_state_shapes(nb)
        zp = np.broadcast_to(self._zero_pos, (capacity, nj, 3))
        zr = np.broadcast_to(self._zero_rot, (capacity, nj, 4))
        # Per-slot scalars stay float64; poses and per-joint state are DTYPE.
        fresh: dict[str, np.ndarray] = {
            "alive": np.zeros(capacity, dtype=bool),
            "active": np.zeros((capacity, nl), dtype=bool),
            "weight": np.zeros((capacity, nl)),
            "error_deg": np.zeros((capacity, nl)),
            "acquired": np.zeros((capacity, nl), dtype=bool),
            "settled": np.zeros((capacity, nl), dtype=bool),
            "_still_for": np.zeros((capacity, nl)),
            "_gaze_dir": np.zeros((capacity, nl, 3), dtype=DTYPE),
            "_root_pos": np.zeros((capacity, 3), dtype=DTYPE),
            "_root_rot": quat.identity(capacity, DTYPE),
            "world_pos": zp.copy(),
            "world_rot": zr.copy(),
            "_local": np.broadcast_to(rest, (capacity, nj, 4)).astype(DTYPE),
            "_order": np.zeros((capacity, nl), dtype=np.int64),
            "_fade_to": np.zeros((capacity, nl)),
            "_fade_rate": np.zeros((capacity, nl)),
            "_hint": np.zeros((capacity, nl)),
            "_hint_pending": np.zeros((capacity, nl), dtype=bool),
            "_prio": np.zeros((capacity, nl), dtype=np.int64),
            "_blend": np.zeros((capacity, nl, ng), dtype=DTYPE),
            "_tw": np.zeros((capacity, nl, ng), dtype=DTYPE),
            "_speed": np.zeros((capacity, nl, ng), dtype=DTYPE),
            "_keep": np.zeros((capacity, nl, ng), dtype=DTYPE),
            "_lim": np.zeros((capacity, nl, ng, 4), dtype=DTYPE),
            "_bias": quat.identity((capacity, nl, ng), DTYPE),
            "_off": quat.identity((capacity, nl, ng), DTYPE),
            "_tw_poly": np.zeros((capacity, nl, ng, 4), dtype=DTYPE),
            "_twist": np.zeros((capacity, nl, ng, 2), dtype=DTYPE),
            "_pvec": np.zeros((capacity, nl, 2, 3), dtype=DTYPE),
            "_origin": np.zeros((capacity, nl, ng, 3), dtype=DTYPE),
            "_m": quat.identity((capacity, nl, ng), DTYPE),
            "_y": quat.identity((capacity, nl, ng), DTYPE),
            # The human profile (gaze.human): its compiled parameters ...
            "_human": np.zeros((capacity, nl), dtype=bool),
            "_h_group": np.zeros((capacity, nl, nb), dtype=np.int8),
            "_h_share_torso": np.zeros((capacity, nl, nb)),
            "_h_share_head": np.zeros((capacity, nl, nb)),
            "_h_top": np.zeros((capacity, nl), dtype=np.int64),
            "_h_torso_top": np.zeros((capacity, nl), dtype=np.int64),
            "_h_head_align": np.zeros((capacity, nl)),
            "_h_torso_align": np.zeros((capacity, nl)),
            "_h_head_speed": np.zeros((capacity, nl)),
            "_h_eye_speed": np.zeros((capacity, nl)),
            "_h_time_hint": np.zeros((capacity, nl)),
            # ... whether a shift must be planned, and the shift under way (`human.plan`)
            "_h_need": np.zeros((capacity, nl), dtype=bool),
            **{
                f"_hs_{name}": np.zeros((capacity, nl, *shape), dtype=dtype)
                for name, shape, dtype in hstate
            },
            "shift_onset": np.zeros((capacity, nl), dtype=bool),
            "shift_amplitude": np.zeros((capacity, nl)),
        }
        for name, arr in fresh.items():
            if arr.ndim > 1:  # batch axis innermost: each joint's components contiguous
                arr = np.asfortranarray(arr)
            if old:
                arr[:old] = getattr(self, name)
            setattr(self, name, arr)
        self.capacity = capacity

    def add_character(self) -> int:
        """A free row for a new character in its rest pose; grows capacity when full."""
        free = np.flatnonzero(~self.alive)
        if len(free) == 0:
            row = self.capacity
            self._grow(max(2 * self.capacity, 1))
        else:
            row = int(free[0])
        self._reset_row(row)
        self.alive[row] = True
        return row

    def remove_character(self, row: int) -> None:
        """Free `row`; its controllers stop."""
        self._check_row(row)
        self._reset_row(row)

    def _reset_row(self, row: int) -> None:
        self._flush()
        self._forget_unadded(np.array([row]))
        self.alive[row] = False
        self.active[row] = False
        self.weight[row] = 0.0
        self.error_deg[row] = 0.0
        self.acquired[row] = False
        self.settled[row] = False
        self._hint_pending[row] = False
        self._h_need[row] = False
        self.shift_onset[row] = False
        self._local[row] = self.skeleton.rest
        self.world_pos[row] = self._zero_pos
        self.world_rot[row] = self._zero_rot
        self._root_pos[row] = 0.0
        self._root_rot[row] = quat.identity()
        for layer in range(self.layers):
            self._params.pop((row, layer), None)

    def _check_row(self, row: int) -> None:
        if not isinstance(row, int | np.integer) or not 0 <= row < self.capacity:
            raise ValueError(f"row must be an integer in [0, {self.capacity}), got {row!r}")
        if not self.alive[row]:
            raise ValueError(f"row {row} holds no character")

    def _check_slot(self, row: int, layer: int) -> None:
        self._check_row(row)
        if not isinstance(layer, int | np.integer) or not 0 <= layer < self.layers:
            raise ValueError(f"layer must be an integer in [0, {self.layers}), got {layer!r}")

    # -- controllers --------------------------------------------------------------------

    def params(self, row: int, layer: int) -> ControllerParams | None:
        """The parameters of a slot, or None when it is off."""
        return self._params.get((row, layer)) if self.active[row, layer] else None

    def key_values(self, row: int, layer: int) -> dict[Key, dict[str, Any]]:
        """A running slot's per-key values read back from its joints (paper 3.2).

        Limits (degrees: pitch_up, pitch_down, heading, roll) add up over a key's serial joints,
        as they were shared out; blend, smoothing, task weight and speed (deg/s) are averaged.
        Keys without joints in this skeleton are left out.
        """
        self._check_slot(row, layer)
        if not self.active[row, layer]:
            raise ValueError(f"slot ({row}, {layer}) is not running; start it first")
        self._flush()
        out: dict[Key, dict[str, Any]] = {}
        for key in Key:
            g = np.flatnonzero(self._gkey == int(key))
            if len(g) == 0:
                continue
            serial = self._serial[g][:, None]
            out[key] = {
                "limits": tuple(np.degrees(np.mean(self._lim[row, layer, g] * serial, axis=0))),
                "blend": float(np.mean(self._blend[row, layer, g])),
                "smoothing": float(np.mean(self._keep[row, layer, g])),
                "task_weight": float(np.mean(self._tw[row, layer, g])),
                "speed": float(np.degrees(np.mean(self._speed[row, layer, g]))),
            }
        return out

    def start(
        self, row: int, layer: int, params: ControllerParams, *, order: int, fade_in: float = 0.0
    ) -> None:
        """(Re)configure a slot; it starts from the character's current pose.

        A higher `order` sits above a lower one and overrides it on the keys it covers.
        `fade_in` seconds ramp its weight from 0 to 1 (0 = at once).
        """
        self._check_slot(row, layer)
        fade_in = self._seconds("fade_in", fade_in)
        if isinstance(order, bool) or not isinstance(order, int | np.integer):
            raise ValueError(f"order must be an integer, got {order!r}")
        self._flush()
        self._configure(row, layer, params)
        self._m[row, layer] = self._aligned_current(row)
        self._y[row, layer] = self._m[row, layer]
        self._order[row, layer] = int(order)
        self.weight[row, layer] = 0.0 if fade_in > 0.0 else 1.0
        self._fade_to[row, layer] = 1.0
        self._fade_rate[row, layer] = 1.0 / fade_in if fade_in > 0.0 else 0.0
        self.active[row, layer] = True
        self.error_deg[row, layer] = 180.0
        self.acquired[row, layer] = False
        self.settled[row, layer] = False
        self._still_for[row, layer] = 0.0
        self._gaze_dir[row, layer] = 0.0  # no direction yet: the first tick is never still
        # A (re)started slot's first shift begins from the pose the character shows, not from
        # where the slot last aimed (another layer may have hidden it since).
        self._h_need[row, layer] = True
        self._hs_planned[row, layer] = 0.0
        self._hs_look[row, layer] = human.REPLAN_PERIOD

    def update(self, row: int, layer: int, params: ControllerParams) -> None:
        """Change the parameters of a running slot, keeping its motion state.

        Joints the new range adds start from the character's current pose.
        """
        self._check_slot(row, layer)
        if not self.active[row, layer]:
            raise ValueError(f"slot ({row}, {layer}) is not running; start it first")
        self._flush()
        old = self._params[(row, layer)]
        self._configure(row, layer, params)
        self._still_for[row, layer] = 0.0  # a new shift: it must stop again to settle
        self._h_need[row, layer] = True
        added = (self._in_range(params)) & ~self._in_range(old)
        if np.any(added):
            current = self._aligned_current(row)
            self._m[row, layer, added] = current[added]
            self._y[row, layer, added] = current[added]

    def fade(self, row: int, layer: int, *, to: float, seconds: float) -> None:
        """Fade the slot's weight linearly to `to` (0..1) over `seconds` (0 = at once)."""
        self._check_slot(row, layer)
        if isinstance(to, bool) or not isinstance(to, int | float) or not 0.0 <= to <= 1.0:
            raise ValueError(f"to must be a number in [0, 1], got {to!r}")
        seconds = self._seconds("seconds", seconds)
        self._fade_to[row, layer] = float(to)
        if seconds > 0.0:
            self._fade_rate[row, layer] = abs(float(to) - self.weight[row, layer]) / seconds
        else:
            self._fade_rate[row, layer] = 0.0
            self.weight[row, layer] = float(to)

    def stop(self, row: int, layer: int) -> None:
        """Turn the slot off now."""
        self._check_slot(row, layer)
        self._flush()
        self.active[row, layer] = False
        self.weight[row, layer] = 0.0
        self.error_deg[row, layer] = 0.0
        self.acquired[row, layer] = False
        self.settled[row, layer] = False
        self._hint_pending[row, layer] = False
        self._params.pop((row, layer), None)

    @staticmethod
    def _seconds(name: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name} must be a number of seconds, got {value!r}")
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f"{name} must be finite and >= 0 seconds, got {value!r}")
        return float(value)

    def _in_range(self, params: ControllerParams) -> np.ndarray:
        return (self._gkey >= params.low) & (self._gkey <= params.high)

    def _aligned_current(self, row: int) -> np.ndarray:
        return self._to_aligned_g(self._local[row, self._gj], slice(None))

    def _configure(self, row: int, layer: int, params: ControllerParams) -> None:
        if not isinstance(params, ControllerParams):
            raise ValueError(f"params must be a ControllerParams, got {type(params).__name__}")
        # Crowds share a few parameter sets: compile each once (repr covers every field).
        key = repr(params)
        compiled = self._compiled_params.get(key)
        if compiled is None:
            if len(self._compiled_params) >= 256:
                self._compiled_params.clear()
            compiled = self._compile_params(params)
            self._compiled_params[key] = compiled
        for name, value in compiled.items():
            getattr(self, name)[row, layer] = value
        self._params[(row, layer)] = params

    def _compile_params(self, params: ControllerParams) -> dict[str, Any]:
        """The per-joint arrays of one parameter set, by storage attribute name."""
        keys = [Key(int(k)) for k in self._gkey]
        in_range = self._in_range(params)
        chain = self._chain
        prio_key = params.priority_key
        # The priority joint is the first joint of the priority key, or of the next key up
        # that has joints in this skeleton, else the top joint of the range; the left eye
        # only for a range with no joints in this skeleton (a controller that moves nothing).
        selected = np.flatnonzero(in_range)
        candidates = np.flatnonzero((self._gkey >= prio_key) & in_range)
        if len(candidates):
            prio = int(candidates[0])
        else:
            prio = int(selected[-1]) if len(selected) else len(self._gj) - 2
        p = chain[prio]
        prof = profiles.profile(params.profile)
        # paper 3.2.1: 1, 1/2, 1/3 ... down; in the human profile each joint aims where the
        # laws say, wholly
        weights = np.ones(len(keys)) if prof.human else 1.0 / np.maximum(p + 1.0 - chain, 1.0)
        if params.task_weights is not None:
            given = [params.task_weights.get(k) for k in keys]
            weights = np.array([w if o is None else o for w, o in zip(weights, given, strict=True)])
        # The human profile's speeds are ceilings: a speed given shapes its laws instead.
        head_speed, eye_speed = prof.head_speed, prof.eye_speed
        if not prof.human:
            head_speed = head_speed if params.head_speed is None else params.head_speed
            eye_speed = eye_speed if params.eye_speed is None else params.eye_speed
        nb = self._nb
        blend = np.where(
            in_range, np.array([params.blend.get(k, defaults.BLEND[k]) for k in keys]), 0.0
        )
        body_w = np.where(_active(blend[:nb]), weights[:nb], 0.0)
        speed = np.full(len(keys), min(math.radians(eye_speed), MAX_SPEED))
        speed[:nb] = _body_speeds(math.radians(head_speed), body_w)
        smooth = np.array([params.smoothing.get(k, prof.smoothing[k]) for k in keys])
        lim = np.empty((len(keys), 4))
        bias = np.empty((len(keys), 4))
        off = quat.identity(len(keys))
        o = params.offset
        offset_q = _offset_quat(o.direction, o.angle, o.roll)
        for g, k in enumerate(keys):
            given = params.limits.get(k)
            base = prof.limits[k]
            vals = (
                base
                if given is None
                else (
                    base[0] if given.pitch_up is None else given.pitch_up,
                    base[1] if given.pitch_down is None else given.pitch_down,
                    base[2] if given.heading is None else given.heading,
                    base[3] if given.roll is None else given.roll,
                )
            )
            lim[g] = np.radians(vals) / self._serial[g]
            b = params.bias.get(k)
            bq = quat.identity() if b is None else quat.from_euler(b.pitch, b.heading, b.roll)
            bias[g] = quat.power(bq, 1.0 / self._serial[g])
            if in_range[g] and (o.keys is None or k in o.keys):
                off[g] = offset_q
        aim_q = quat.conj(quat.mul(off[prio], bias[prio]))
        to_joint = quat.conj(self._zj[prio].astype(np.float64))
        return {
            "_blend": blend,
            "_tw": weights,
            "_tw_poly": quat.slerp_poly(weights),
            "_twist": twist_bound(lim[:, ROLL]),
            # The aim direction and ray origin in the priority joint's frame (rest rotation
            # folded in): `_measure` then needs one rotation per slot.
            "_pvec": np.stack(
                (
                    quat.rotate(to_joint, quat.forward(aim_q)),
                    quat.rotate(to_joint, self._fo[prio].astype(np.float64)),
                )
            ),
            "_speed": speed,
            "_keep": np.minimum(smooth, MAX_KEEP),
            "_lim": lim,
            "_bias": bias,
            "_off": off,
            "_origin": quat.rotate(quat.mul(off, bias), self._fo),
            "_prio": prio,
            "_hint": 0.0 if params.time_hint is None else params.time_hint,
            "_hint_pending": params.time_hint is not None and not prof.human,
            **self._compile_human(params, prof.human, blend[:nb] > 0.0),
        }

    def _compile_human(
        self, params: ControllerParams, on: bool, moving: np.ndarray
    ) -> dict[str, Any]:
        """The human profile's per-slot values (gaze.human.plan's parameters): which body
        joints (`moving` `(B,)`) belong to the torso and which to the head, and what share of
        the torso's and the head's turn each takes, rising along the chain."""
        keys = self._gkey[: self._nb]
        group = np.where(keys <= Key.CHEST, human.TORSO, human.HEAD)
        group = np.where(moving, group, human.NONE).astype(np.int8)
        share_torso = np.zeros(self._nb)
        share_head = np.zeros(self._nb)
        torso = np.flatnonzero(group == human.TORSO)
        head = np.flatnonzero(group == human.HEAD)
        share_torso[torso] = np.arange(1, len(torso) + 1) / max(len(torso), 1)
        # The head's joints carry on from the torso's top, up to the head's own turn.
        up = np.arange(1, len(head) + 1) / max(len(head), 1)
        share_head[head] = up
        if len(torso):
            share_torso[head] = 1.0 - up
        # A priority key in the body asks for that key to reach the target (the paper's
        # priority joint): its group aligns fully.
        prio = params.priority
        head_align = params.head_align or 0.0
        torso_align = params.torso_align or 0.0
        if prio is not None and prio <= Key.HEAD:
            head_align = 1.0
        if prio is not None and prio <= Key.CHEST:
            torso_align = 1.0
        nan = math.nan
        return {
            "_human": on,
            "_h_group": group,
            "_h_share_torso": share_torso,
            "_h_share_head": share_head,
            "_h_top": int(head[-1]) if len(head) else -1,
            "_h_torso_top": int(torso[-1]) if len(torso) else -1,
            "_h_head_align": head_align,
            "_h_torso_align": torso_align,
            "_h_head_speed": nan if params.head_speed is None else params.head_speed,
            "_h_eye_speed": nan if params.eye_speed is None else params.eye_speed,
            "_h_time_hint": nan if params.time_hint is None else params.time_hint,
        }

    # -- the tick -----------------------------------------------------------------------

    def step(
        self,
        dt: float,
        root_pos: Any,
        root_rot: Any,
        base_pose: Any,
        targets: Any,
        target_is_direction: Any,
        additive: Any = None,
        additive_rows: Any = None,
        measure: bool = True,
    ) -> np.ndarray:
        """Advance every character by `dt` seconds; returns the final local pose `(C, J, 4)`.

        `root_pos` `(C, 3)` and `root_rot` `(C, 4)` place the characters, `base_pose`
        `(C, J, 4)` is the underlying local pose, `targets` `(C, L, 3)` world points (world
        directions where `target_is_direction` `(C, L)` is True), `additive` `(C, J, 4)` local
        rotations applied over the gaze output (in each joint's frame): on the body before the
        eyes solve, on the eyes after it. With `additive_rows` `(K,)` (increasing row
        indices), `additive` is `(K, J, 4)` for those rows alone: one character nodding in a
        crowd costs one row's work, not the crowd's. With `measure` False the tick skips the
        error measure: `error_deg`, `acquired` and `settled` keep their values (a caller that
        reads them only while some gaze awaits its target saves the measure on other ticks).
        Bad input raises ValueError before any state changes.
        """
        inputs = self.checked(
            dt, root_pos, root_rot, base_pose, targets, target_is_direction, additive, additive_rows
        )
        # Row-major, as callers index and reshape it (`(C, J, 4)` -> `(C J, 4)` is a view).
        return quat.row_major(self.advance(inputs, measure=measure))

    def checked(
        self,
        dt: float,
        root_pos: Any,
        root_rot: Any,
        base_pose: Any,
        targets: Any,
        target_is_direction: Any,
        additive: Any = None,
        additive_rows: Any = None,
    ) -> StepInputs:
        """`step`'s inputs checked and in the engine's storage, without changing any state:
        ValueError saying what is wrong, else what `advance` takes."""
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite number of seconds, got {dt!r}")
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0 seconds, got {dt!r}")
        c, nl, nj = self.capacity, self.layers, self._nj
        alive = self.alive
        root_pos = _array("root_pos", root_pos, (c, 3)).astype(DTYPE)
        root_rot = _array("root_rot", root_rot, (c, 4)).astype(DTYPE)
        base_pose = _array("base_pose", base_pose, (c, nj, 4))
        targets = _array("targets", targets, (c, nl, 3))
        try:
            is_dir = np.asarray(target_is_direction, dtype=bool)
        except (TypeError, ValueError):
            raise ValueError("target_is_direction must be a boolean array (C, L)") from None
        if is_dir.shape != (c, nl):
            raise ValueError(f"target_is_direction must have shape {(c, nl)}, got {is_dir.shape}")
        # Every row alive (the usual crowd) needs no gather before the finiteness checks.
        live = slice(None) if quat.every(alive) else alive
        # Whole arrays first: the usual input is finite everywhere, and one reduction over a
        # whole array is much cheaper than gathering the rows or slots that count.
        if not quat.every(np.isfinite(root_pos)):
            _check_finite("root_pos", root_pos[live])
        root_rot = _unit("root_rot", root_rot, live)
        # The output starts as the base pose, in the engine's storage order. Each layer reads
        # its joints' base rotations from it before it writes them, and nothing writes a gaze
        # joint before its own layer, so it serves as the base pose too.
        local = _unit("base_pose", quat.component_major(base_pose, DTYPE), live)
        if not quat.every(np.isfinite(targets)):
            _check_finite("targets", targets[self.active])
        add_rows = None
        if additive is not None:
            add_live = live
            if additive_rows is not None:
                add_rows = self._additive_rows(additive_rows)
                add_live = slice(None)
            shape = (c if add_rows is None else len(add_rows), nj, 4)
            additive = _array("additive", additive, shape)
            additive = _unit("additive", quat.component_major(additive, DTYPE), add_live)
        elif additive_rows is not None:
            raise ValueError("additive_rows was given without additive")
        return StepInputs(float(dt), root_pos, root_rot, local, targets, is_dir, additive, add_rows)

    def advance(self, inputs: StepInputs, *, measure: bool = True) -> np.ndarray:
        """One tick on inputs `checked` made for this rig. Returns the final local pose
        `(C, J, 4)` as the rig keeps it (float32, component-major; the next tick replaces it),
        which `step` returns as float64."""
        if not isinstance(measure, bool | np.bool_):
            raise ValueError(f"measure must be True or False, got {measure!r}")
        if len(inputs.root_pos) != self.capacity:
            raise ValueError(
                f"inputs hold {len(inputs.root_pos)} rows, the rig {self.capacity}; check again"
            )
        dt, root_pos, root_rot, local = inputs.dt, inputs.root_pos, inputs.root_rot, inputs.local
        # The active slots' targets (compiling the batch changes no state), cast.
        batch = self._compiled()
        tdir = batch.tdir
        self._advance_fades(dt)
        self._follow_roots(root_pos, root_rot)
        at = batch.at
        tdir[:] = inputs.is_dir[at]
        if batch.hsel is not None:
            batch.hdir = quat.some(tdir)
        batch.weight[:] = self.weight[at]
        world_t = np.asfortranarray(inputs.targets[at], dtype=DTYPE)
        if quat.some(tdir):
            norm = np.sqrt(_norm2(world_t))[:, None]
            far = world_t * (FAR / np.maximum(norm, quat.EPS))
            world_t = np.where(tdir[:, None], far, world_t)
        if quat.some(batch.hint_pending):
            self._apply_time_hints(batch, world_t)

        if batch.dt != dt:
            batch.step = np.asfortranarray(step_bound(batch.speed, dt))
            batch.smooth = np.asfortranarray(smoothing_step(batch.keep, dt))
            batch.smooth_poly = quat.slerp_poly(batch.smooth)
            batch.dt = dt
        if quat.some(self.shift_onset):
            self.shift_onset[:] = False
        self._tick(batch, inputs, world_t)
        self._local = local
        if measure:
            self._measure(batch, world_t, dt)
        return local

    def _tick(self, b: _Batch, inputs: StepInputs, world_t: np.ndarray) -> None:
        """Solve, layer and pose every row: writes the local pose into `inputs.local` and the
        world pose into `world_pos` and `world_rot`."""
        root_pos, root_rot, local = inputs.root_pos, inputs.root_rot, inputs.local
        additive, at = inputs.additive, inputs.additive_rows
        nb, sk = self._nb, self.skeleton
        body, eyes = slice(0, nb), slice(nb, nb + 2)
        # The body solves against last tick's pose (SmartBody's frame-to-frame relaxation).
        # Human-profile slots aim each joint along where its laws say (gaze.human).
        solve_pos, solve_rot = self._unadded_pose(root_pos, root_rot)
        aims = None
        if b.hsel is not None:
            aims = self._human_body(b, world_t, inputs.dt, solve_pos, solve_rot)
        self._solve(b, body, world_t, solve_pos, solve_rot, root_rot, aims)
        self._layer(b, body, self._body, local)
        self._unadded = None
        if additive is not None:
            self._keep_unadded(root_pos, root_rot, local, at)
            _add(local, additive, at, self._not_eyes, self._not_eyes_idx)
        world_pos, world_rot = forward_kinematics(sk, root_pos, root_rot, local)
        # The eyes solve against this tick's head: they hold the target as it moves (VOR).
        eye_t = world_t if b.hsel is None else self._human_eyes(b, world_t, world_pos, inputs.dt)
        self._solve(b, eyes, eye_t, world_pos, world_rot, root_rot)
        self._layer(b, eyes, self._eyes, local)
        if additive is not None:
            _add(local, additive, at, self._eyes, self._eyes)
        if self._below_eyes:
            world_pos, world_rot = forward_kinematics(sk, root_pos, root_rot, local)
        else:  # only the eyes moved since: their world rotations as forward kinematics rounds them
            eyes, parents = self._sel["eyes"]
            if isinstance(eyes, slice):  # (a view: written in place)
                quat.mul_pairs(world_rot[:, parents], local[:, eyes], out=world_rot[:, eyes])
            else:
                world_rot[:, eyes] = quat.mul_pairs(world_rot[:, parents], local[:, eyes])
        self.world_pos, self.world_rot = world_pos, world_rot

    def _keep_unadded(
        self, root_pos: np.ndarray, root_rot: np.ndarray, local: np.ndarray, at: np.ndarray | None
    ) -> None:
        """Keep the world pose of the rows `at` (all for None) of `local` before the additive
        layer, in their roots' frames (`_unadded`)."""
        rows = np.arange(self.capacity) if at is None else at
        if not len(rows):
            return
        r_pos, r_rot = root_pos[rows], root_rot[rows]
        pos, rot = forward_kinematics(self.skeleton, r_pos, r_rot, local[rows])
        inv = quat.conj(r_rot)[:, None, :]
        self._unadded = (rows, quat.rotate(inv, pos - r_pos[:, None, :]), quat.mul(inv, rot))

    def _unadded_pose(
        self, root_pos: np.ndarray, root_rot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Last tick's world pose `(C, J, 3)`, `(C, J, 4)` as the body solves against it: the
        rows an additive layer moved as they were before it, carried to where their roots are
        now."""
        if self._unadded is None:
            return self.world_pos, self.world_rot
        rows, rel_pos, rel_rot = self._unadded
        pos, rot = self.world_pos.copy(order="K"), self.world_rot.copy(order="K")
        r_rot = root_rot[rows][:, None, :]
        pos[rows] = root_pos[rows][:, None, :] + quat.rotate(r_rot, rel_pos)
        rot[rows] = quat.mul(r_rot, rel_rot)
        return pos, rot

    def _forget_unadded(self, rows: np.ndarray) -> None:
        """Rows reset for a new character start from their world pose, not from `_unadded`."""
        if self._unadded is None:
            return
        kept, pos, rot = self._unadded
        keep = ~np.isin(kept, rows)
        self._unadded = (kept[keep], pos[keep], rot[keep]) if keep.any() else None

    def _additive_rows(self, value: Any) -> np.ndarray:
        try:
            rows = np.asarray(value)
        except (TypeError, ValueError):
            rows = np.empty(0, dtype=object)
        if rows.ndim != 1 or (rows.size and rows.dtype.kind not in "iu"):
            raise ValueError("additive_rows must be a 1-D array of character row indices")
        rows = rows.astype(np.int64)
        if rows.size and (rows[0] < 0 or rows[-1] >= self.capacity or np.any(np.diff(rows) <= 0)):
            raise ValueError(
                f"additive_rows must increase strictly within 0..{self.capacity - 1}, got {rows}"
            )
        return rows

    def _follow_roots(self, root_pos: np.ndarray, root_rot: np.ndarray) -> None:
        """Carry last tick's pose along with characters whose root moved (or who are new), so
        the body solves against where the character is now."""
        if not (quat.some(root_pos != self._root_pos) or quat.some(root_rot != self._root_rot)):
            return  # the usual tick: two whole-array tests instead of two per-row reductions
        moved = np.flatnonzero(
            (root_pos != self._root_pos).any(axis=1) | (root_rot != self._root_rot).any(axis=1)
        )
        delta = quat.mul(root_rot[moved], quat.conj(self._root_rot[moved]))[:, None, :]
        self._carry_shifts(moved, delta[:, 0])
        rel = self.world_pos[moved] - self._root_pos[moved][:, None, :]
        self.world_pos[moved] = root_pos[moved][:, None, :] + quat.rotate(delta, rel)
        self.world_rot[moved] = quat.mul(delta, self.world_rot[moved])
        self._root_pos[moved] = root_pos[moved]
        self._root_rot[moved] = root_rot[moved]

    def _carry_shifts(self, moved: np.ndarray, delta: np.ndarray) -> None:
        """Turn the human shifts of the characters `moved` `(K,)` by their roots' turns
        `delta` `(K, 4)`: the shifts' directions are in the world, and a character turned
        (move_character) carries its shift along."""
        b = self._batch
        if b is None or b.hsel is None:
            return
        rows = b.sc[b.hsel]
        mine = np.isin(rows, moved)
        if not quat.some(mine):
            return
        turn = delta[np.searchsorted(moved, rows[mine])].astype(np.float64)
        for name in _HUMAN_DIRECTIONS:
            values = b.hstate[name]
            per_joint = values.ndim == 3
            values[mine] = quat.rotate(turn[:, None] if per_joint else turn, values[mine])

    def _advance_fades(self, dt: float) -> None:
        w, to = self.weight, self._fade_to
        moving = self.active & (self._fade_rate > 0.0) & (w != to)
        # The usual tick: no fade under way (a finished one keeps its rate).
        if not quat.some(moving):
            return
        step = self._fade_rate * dt
        new = np.where(w < to, np.minimum(w + step, to), np.maximum(w - step, to))
        self.weight = np.where(moving, new, w)

    def _compiled(self) -> _Batch:
        """The active slots' parameters and motion state, gathered once until they change."""
        if self._batch is None:
            sc, sl = np.nonzero(self.active)
            idx = (sc, sl)
            flat = sl * self.capacity + sc
            row_run = _row_run(sc)
            one_layer = row_run is not None and quat.every(sl == sl[0])
            off, bias = _take(self._off, flat), _take(self._bias, flat)
            ident = quat.identity(dtype=DTYPE)
            keep, lim, tw = (_take(a, flat) for a in (self._keep, self._lim, self._tw))
            prio_vectors = _take(self._pvec, flat)
            joint = self._gj[self._prio[idx]]
            nb = self._nb
            self._batch = _Batch(
                unsmoothed={0: not quat.some(keep[:, :nb]), nb: not quat.some(keep[:, nb:])},
                whole={0: whole_weights(tw[:, :nb]), nb: whole_weights(tw[:, nb:])},
                has_off=not quat.every(off == ident),
                has_bias=not quat.every(bias == ident),
                twist=_take(self._twist, flat),
                sc=sc,
                sl=sl,
                row_run=row_run,
                # One layer over a run of rows (a crowd's one gaze each): a view, no gather.
                at=(row_run, int(sl[0])) if one_layer else idx,
                tdir=np.zeros(len(sc), dtype=bool),
                weight=np.zeros(len(sc), dtype=DTYPE),
                order=self._order[idx],
                plan=layer_plan(sc, self._order[idx], sl),
                origin=_take(self._origin, flat),
                off=off,
                bias=bias,
                tw=tw,
                tw_poly=_take(self._tw_poly, flat),
                speed=_take(self._speed, flat),
                keep=keep,
                lim=lim,
                blend=_take(self._blend, flat),
                m=_phases(_take(self._m, flat), nb),
                y=_phases(_take(self._y, flat), nb),
                hint_pending=self._hint_pending[idx],
                prio_flat=joint * self.capacity + sc,
                slot_flat=flat,
                prio_vectors=prio_vectors,
                prio_origin=quat.some(prio_vectors[:, 1]),
            )
            hsel = np.flatnonzero(self._human[idx])
            if len(hsel):
                at = (sc[hsel], sl[hsel])
                b = self._batch
                b.hsel = hsel
                # Component-major (Fortran order, as the poses they meet): the per-joint work
                # of a tick reads each component as one contiguous block.
                b.hparams = {
                    name: np.asfortranarray(getattr(self, f"_h_{name}")[at])
                    for name in _HUMAN_PARAMS
                }
                for name in ("share_torso", "share_head"):  # in the per-joint work's precision
                    b.hparams[name] = b.hparams[name].astype(DTYPE, order="F")
                torso = b.hparams["group"] == human.TORSO  # a factor: cheaper than a select
                b.hparams["torso"] = torso.astype(DTYPE, order="F")
                b.hstate = {
                    name: np.asfortranarray(getattr(self, f"_hs_{name}")[at])
                    for name in _HUMAN_STATE
                }
                b.hneed = self._h_need[at]
                b.heasing = quat.some(b.hstate["eases"] > 0.0)
                b.hall = len(hsel) == len(sc)
                b.hrows = row_run if b.hall and row_run is not None else sc[hsel]
                b.hdir = False
        return self._batch

    def _flush(self) -> None:
        """Write the compiled motion state back to the per-slot arrays and drop the batch."""
        b = self._batch
        if b is None:
            return
        nb = self._nb
        _put(self._m, b.slot_flat, np.concatenate((b.m[0], b.m[nb]), axis=1))
        _put(self._y, b.slot_flat, np.concatenate((b.y[0], b.y[nb]), axis=1))
        _put(self._speed, b.slot_flat, b.speed)
        self._hint_pending[b.sc, b.sl] = b.hint_pending
        if b.hsel is not None:
            at = (b.sc[b.hsel], b.sl[b.hsel])
            for name, values in b.hstate.items():
                getattr(self, f"_hs_{name}")[at] = values
            self._h_need[at] = b.hneed
        self._batch = None

    def _solve(
        self,
        b: _Batch,
        g: slice,
        world_t: np.ndarray,
        world_pos: np.ndarray,
        world_rot: np.ndarray,
        root_rot: np.ndarray,
        aims: np.ndarray | None = None,
    ) -> None:
        """Advance the motion state of the gaze joints `g` of every active slot by one tick:
        toward the slots' targets `world_t` `(M, 3)` (world points, or `(M, G, 3)` one per
        joint), the human slots' joints with `aims` `(H, G, 3)` along those world directions
        instead (their rays turned parallel to them: a target infinitely far away)."""
        if len(b.sc) == 0:
            return
        joint_sel, parent_sel = self._sel["body" if g.start == 0 else "eyes"]
        if b.row_run is not None:
            parent_rot = world_rot[b.row_run, parent_sel]
            centre = world_pos[b.row_run, joint_sel]
        else:
            parent_rot = quat.take(world_rot[:, parent_sel], b.sc)
            centre = quat.take(world_pos[:, joint_sel], b.sc)
        if g.start == 0 and self._root_body:  # the root's parent frame is the character's
            parent_rot = np.array(parent_rot, order="F")  # (maybe a view of world_rot)
            parent_rot[:, 0] = root_rot[b.row_run] if b.row_run is not None else root_rot[b.sc]
        if not self._aligned_rest:
            parent_rot = quat.mul(parent_rot, quat.conj(self._zp[g]))
        if aims is not None and b.hall:
            ray = aim_from_centre(quat.rotate_inv(parent_rot, aims), unit=True)
        else:
            wt = world_t[:, None, :] if world_t.ndim == 2 else world_t
            rel = wt - centre
            if quat.some(b.tdir):
                rel = np.where(b.tdir[:, None, None], wt, rel)
            local_t = quat.rotate_inv(parent_rot, rel)
            # The eyes' rays start at their centres (their origin offset is always zero).
            ray = aim(local_t, b.origin[:, g]) if g.start == 0 else aim_from_centre(local_t)
            if aims is not None:  # a batch of both profiles
                ray[b.hsel] = aim_from_centre(quat.rotate_inv(parent_rot[b.hsel], aims), unit=True)
        if b.bias_tick is None:
            off = b.off[:, g] if b.has_off else None
            bias = b.bias[:, g] if b.has_bias else None
        else:  # human slots easing a bias or an offset in or out
            off, bias = b.off_tick[:, g], b.bias_tick[:, g]
        k = g.start
        goal = weighted_goal(
            ray,
            off,
            b.tw[:, g],
            bias,
            b.lim[:, g],
            b.twist[:, g],
            weight_poly=b.tw_poly[:, g],
            whole=b.whole[k],
        )
        # The new states replace the old ones (pursue returns fresh arrays): no copying back.
        if b.unsmoothed[k] and b.hall:  # human slots alone: their laws pace them, no speed step
            b.m[k] = b.y[k] = goal
        elif b.unsmoothed[k]:  # no smoothing in this phase: the output is the speed state
            b.m[k] = b.y[k] = pursue(goal, b.m[k], None, b.step[:, g], None)[0]
        else:
            b.m[k], b.y[k] = pursue(
                goal, b.m[k], b.y[k], b.step[:, g], b.smooth[:, g], s_poly=b.smooth_poly[:, g]
            )

    def _human_targets(
        self, b: _Batch, world_t: np.ndarray, world_pos: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The human slots' mid-eye points `(H, 3)`, unit directions to their targets from
        there `(H, 3)` and distances `(H,)`, from the pose `world_pos`."""
        eyes = world_pos[b.hrows, self._sel["eyes"][0]]
        mid = np.add(eyes[:, 0], eyes[:, 1], dtype=np.float64)  # (the sum cast in its call)
        mid *= 0.5
        target = world_t if b.hall else world_t[b.hsel]
        rel = target - mid
        if b.hdir:
            rel = np.where(b.tdir[b.hsel][:, None], target, rel)
        dist = np.sqrt(_norm2(rel))
        return mid, rel * (1.0 / np.maximum(dist, 1e-300))[:, None], dist

    def _human_body(
        self,
        b: _Batch,
        world_t: np.ndarray,
        dt: float,
        world_pos: np.ndarray,
        world_rot: np.ndarray,
    ) -> np.ndarray:
        """The world directions `(H, B, 3)` the human slots' body joints aim along this tick,
        from their shifts (planned first where one begins), from last tick's pose as the body
        solves against it (`world_pos`, `world_rot`)."""
        hs, nb = b.hsel, self._nb
        _, to_target, _ = self._human_targets(b, world_t, world_pos)
        # Each joint turns its ray parallel to a direction, from where the ray starts now
        # toward the target: a share of a shift turns the ray by that share of the angle,
        # and the whole of it meets the target.
        rot = world_rot[b.hrows, self._sel["body"][0]]
        if not self._aligned_rest:
            rot = quat.mul(rot, quat.conj(self._zj[:nb]))
        start = world_pos[b.hrows, self._sel["body"][0]] + quat.rotate(rot, self._fo[:nb])
        target = (world_t if b.hall else world_t[hs])[:, None, :]
        rel = target - start
        if b.hdir:
            rel = np.where(b.tdir[hs][:, None, None], target, rel)
        to_joint = human.unit(rel)
        need = b.hneed | human.shifted(b.hstate, to_target, dt)
        if quat.some(need):
            self._human_plan(b, np.flatnonzero(need), to_target, to_joint, rot)
            b.hneed = np.zeros_like(need)
        dirs, progress = human.body_directions(b.hstate, b.hparams, to_target, to_joint, dt)
        self._human_ease(b, slice(0, nb), progress)
        if b.bias_tick is not None or b.has_bias or b.has_off:
            dirs = self._human_posture(b, rot.astype(np.float64), dirs)
        return dirs.astype(DTYPE, copy=False)  # the solve runs in the engine's precision

    def _human_posture(self, b: _Batch, rot: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Body aims `dirs` `(H, B, 3)` carried by the biases and offsets of the joints below
        each in the slot's range, so that postures add up along the chain (each joint aims
        along a world direction, which would otherwise undo its parents' bias) as far as the
        joint is not to reach the target itself: a joint taking the whole shift (its share
        1, as a priority key's) aims at the target whatever its parents' posture, as the
        paper's priority joint does; `rot` the body joints' aligned world rotations
        `(H, B, 4)`."""
        hs = b.hsel
        off = b.off if b.off_tick is None else b.off_tick
        bias = b.bias if b.bias_tick is None else b.bias_tick
        post = quat.mul(off[hs, : self._nb], bias[hs, : self._nb]).astype(np.float64)
        moving = (b.hparams["group"] != human.NONE)[..., None]
        post = np.where(moving, post, quat.identity())
        # Each joint's posture as a rotation of the world: W P W^-1.
        world = quat.mul(quat.mul(rot, post), quat.conj(rot))
        group = b.hparams["group"]
        carried = quat.identity(len(hs))
        keep = 1.0 - b.hstate["share"]
        out = np.array(dirs)
        for j in range(1, self._nb):
            # The head keeps its bearing as the torso bows (it is carried by the postures of
            # the neck and head alone), as the paper's head does.
            same = (group[:, j] == group[:, j - 1])[:, None]
            carried = np.where(same, quat.mul(world[:, j - 1], carried), quat.identity())
            out[:, j] = quat.rotate(quat.power(carried, keep[:, j]), dirs[:, j])
        return out

    def _human_eyes(
        self, b: _Batch, world_t: np.ndarray, world_pos: np.ndarray, dt: float
    ) -> np.ndarray:
        """Targets `(M, 3)` for the eyes: the human slots' along their saccades or pursuit,
        from this tick's head (`world_pos`), the others' the slots' own."""
        mid, to_target, dist = self._human_targets(b, world_t, world_pos)
        dirs, progress = human.eye_directions(b.hstate, to_target, dt)
        # Vergence moves with the saccade (van Leeuwen et al. 1998), from where the eyes
        # converged when the shift began: in inverse distance (diopters), as it adds up.
        near = b.hstate["eye_vergence"]
        reach = near + (1.0 / np.maximum(dist, 1.0 / FAR) - near) * progress
        dist = 1.0 / np.maximum(reach, 1.0 / FAR)
        is_dir = b.tdir if b.hall else b.tdir[b.hsel]
        points = human.aim_points(mid, dist, dirs, is_dir, FAR).astype(DTYPE)
        if b.hall:
            out = points
        else:
            out = np.array(world_t)
            out[b.hsel] = points
        nb = self._nb
        if b.heasing:
            self._human_ease(b, slice(nb, nb + 2), np.repeat(progress[:, None], 2, axis=1))
        return out

    def _head_posture(
        self, rot: np.ndarray, post: np.ndarray, group: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The world rotations `(H, 4)` by which the postures `post` `(H, B, 4)` (offset then
        bias, in each joint's frame) of the head group's joints below its top, and of its top,
        turn the head's forward; `rot` the body joints' aligned world rotations `(H, B, 4)`."""
        world = quat.mul(quat.mul(rot, post), quat.conj(rot))
        head = group == human.HEAD
        top = np.where(head, np.arange(self._nb), -1).max(axis=1)
        rows = np.arange(len(rot))
        carried = quat.identity(len(rot))
        for j in range(self._nb):
            below = (head[:, j] & (j < top))[:, None]
            carried = np.where(below, quat.mul(world[:, j], carried), carried)
        own = np.where((top >= 0)[:, None], world[rows, np.maximum(top, 0)], quat.identity())
        return carried, own

    def _human_ease(self, b: _Batch, g: slice, progress: np.ndarray) -> None:
        """The bias and offset of the gaze joints `g` of the human slots that change them,
        eased from where they were to the slots' own along each joint's `progress` `(H, G_g)`
        through its shift; into `b.bias_tick` and `b.off_tick`, which `_solve` uses."""
        st = b.hstate
        if g.start == 0:
            b.bias_tick = b.off_tick = None
        if not b.heasing:
            return
        eases = st["eases"] > 0.0
        if b.bias_tick is None:
            b.bias_tick, b.off_tick = np.array(b.bias), np.array(b.off)
        at = b.hsel[eases]
        t = progress[eases]
        bias = quat.slerp(st["bias_start"][eases, g], b.bias[at, g], t)
        off = quat.slerp(st["off_start"][eases, g], b.off[at, g], t)
        st["bias_now"][eases, g] = bias
        st["off_now"][eases, g] = off
        b.bias_tick[at, g] = bias
        b.off_tick[at, g] = off

    def _human_plan(
        self,
        b: _Batch,
        k: np.ndarray,
        to_target: np.ndarray,
        to_joint: np.ndarray,
        body_rot: np.ndarray,
    ) -> None:
        """Begin a shift for the human slots `k` (positions in `b.hsel`): from where each
        joint aimed last (a slot shifting again) or points in last tick's pose (a new one); the
        directions to the target from the mid-eye point `to_target` `(H, 3)` and from each
        body joint's ray `to_joint` `(H, B, 3)`; `body_rot` the body joints' aligned world
        rotations `(H, B, 4)`."""
        at = b.hsel[k]
        rows, nb = b.sc[at], self._nb
        eyes = self.world_rot[rows][:, self._eyes]
        if not self._aligned_rest:
            eyes = quat.mul(eyes, quat.conj(self._zj[nb:]))
        rot = np.concatenate((body_rot[k], eyes), axis=1).astype(np.float64)
        st = b.hstate
        # A slot that shifts again goes on from where it aimed and the bias and offset it had
        # reached; a new one from the pose as it is, easing its bias and offset in.
        again = st["planned"][k] > 0.0
        ahead = quat.forward(rot)
        body_start = np.where(again[:, None, None], st["aim"][k], ahead[:, :nb])
        eyes = human.unit(ahead[:, nb] + ahead[:, nb + 1])
        eye_start = np.where(again[:, None], st["eye_dir"][k], eyes)
        ident = quat.identity()
        bias_from = np.where(again[:, None, None], st["bias_now"][k], ident)
        off_from = np.where(again[:, None, None], st["off_now"][k], ident)
        bias_to, off_to = b.bias[at].astype(np.float64), b.off[at].astype(np.float64)
        turn = np.degrees(
            quat.angle_between(bias_from, bias_to) + quat.angle_between(off_from, off_to)
        )
        group = b.hparams["group"][k]
        extra = (
            np.max(turn[:, nb:], axis=1),
            np.sum(np.where(group == human.HEAD, turn[:, :nb], 0.0), axis=1),
            np.sum(np.where(group == human.TORSO, turn[:, :nb], 0.0), axis=1),
        )
        up = quat.rotate(rot[:, nb - 1], np.array([0.0, 1.0, 0.0]))
        p = {name: values[k] for name, values in b.hparams.items()}
        posture = None
        if quat.some(turn[:, :nb] > 0.0) or not quat.every(bias_to == ident):
            posture = self._head_posture(rot[:, :nb], quat.mul(off_to, bias_to)[:, :nb], group)
        new = human.plan(
            eye_start,
            body_start,
            to_target[k],
            to_joint[k],
            up,
            p["group"],
            p["share_torso"],
            p["share_head"],
            p["top"],
            p["torso_top"],
            p["head_align"],
            p["torso_align"],
            p["head_speed"],
            p["eye_speed"],
            p["time_hint"],
            extra,
            posture,
        )
        new["planned"] = np.ones(len(k))
        # How near the eyes converge now (1 / m), from the angle between them.
        verge = quat.angle_between(rot[:, nb], rot[:, nb + 1])
        new["eye_vergence"] = 2.0 * np.tan(0.5 * verge) / max(self._iod, 1e-9)
        new["bias_start"], new["off_start"] = bias_from, off_from
        new["bias_now"], new["off_now"] = bias_from, off_from
        still = [np.all(q == ident, axis=(1, 2)) for q in (bias_from, bias_to, off_from, off_to)]
        new["eases"] = (~(still[0] & still[1] & still[2] & still[3])).astype(np.float64)
        for name, values in new.items():
            st[name][k] = values
        b.heasing = quat.some(st["eases"] > 0.0)
        slots = (rows, b.sl[at])
        self.shift_onset[slots] = True
        self.shift_amplitude[slots] = new["amplitude"]

    def _layer(self, b: _Batch, g: slice, joints: np.ndarray, local: np.ndarray) -> None:
        """Blend the slots' outputs for the gaze joints `g` over the base pose held in `local`
        `(C, J, 4)` for these joints, writing them into `local`."""
        if len(b.sc) == 0:
            return
        alpha = b.blend[:, g] * b.weight[:, None]
        joint_sel = self._sel["body" if g.start == 0 else "eyes"][0]
        # One slot per row over a run of rows (a crowd below capacity): slices, no gathers.
        run = b.row_run if b.plan.dense else None
        base = self._to_aligned_g(local[slice(None) if run is None else run, joint_sel], g)
        rows, blended = blend_layers(b.plan, alpha, b.y[g.start], base)
        if run is not None:
            local[run, joint_sel] = self._from_aligned_g(blended, g)
        elif len(rows) == len(local):
            local[:, joint_sel] = self._from_aligned_g(blended, g)
        else:
            local[rows[:, None], joints[None, :]] = self._from_aligned_g(blended, g)

    def _to_aligned_g(self, local: np.ndarray, g: slice) -> np.ndarray:
        """Local rotations of the gaze joints `g` `(..., K, 4)` in the aligned frame."""
        if self._aligned_rest:
            return local
        return quat.mul(quat.mul(self._zp[g], local), quat.conj(self._zj[g]))

    def _from_aligned_g(self, aligned: np.ndarray, g: slice) -> np.ndarray:
        if self._aligned_rest:
            return aligned
        return quat.mul(quat.mul(quat.conj(self._zp[g]), aligned), self._zj[g])

    def _apply_time_hints(self, b: _Batch, world_t: np.ndarray) -> None:
        pend = np.flatnonzero(b.hint_pending)
        rows, layers = b.sc[pend], b.sl[pend]
        nb = self._nb
        top = self._body[-1]
        head_rot = self.world_rot[rows, top]
        if not self._aligned_rest:
            head_rot = quat.mul(head_rot, quat.conj(self._zj[nb - 1]))
        head_pos = self.world_pos[rows, top] + quat.rotate(head_rot, self._fo[nb - 1])
        to_target = np.where(b.tdir[pend][:, None], world_t[pend], world_t[pend] - head_pos)
        weights = np.where(_active(b.blend[pend, :nb]), b.tw[pend, :nb], 0.0)
        speed = hint_head_speed(
            quat.rotate_inv(head_rot, to_target),
            weights,
            b.lim[pend, :nb],
            b.keep[pend, :nb],
            self._hint[rows, layers],
        )
        b.speed[pend, :nb] = _body_speeds(speed[:, None], weights)
        b.dt = 0.0
        b.hint_pending[pend] = False

    def _measure(self, b: _Batch, world_t: np.ndarray, dt: float) -> None:
        """error_deg, acquired and settled of the active slots, from this tick's final pose
        (`stop` and `_reset_row` clear them for the others)."""
        if len(b.sc) == 0:
            return
        flat = self.world_rot.T.reshape(4, -1)  # (4, J C), a view of the storage order
        rot = flat.take(b.prio_flat, axis=1).T
        pos = self.world_pos.T.reshape(3, -1).take(b.prio_flat, axis=1).T
        to_target = world_t - pos
        if b.prio_origin:
            turned = quat.rotate(rot[:, None, :], b.prio_vectors)
            to_target -= turned[:, 1]
            gaze_dir = turned[:, 0]
        else:  # the rays start at the joint centres (priority on the eyes): one vector each
            gaze_dir = quat.rotate(rot, b.prio_vectors[:, 0])
        if quat.some(b.tdir):
            to_target = np.where(b.tdir[:, None], world_t, to_target)
        # atan2(|d x t|, d.t) keeps small errors exact in float32, where arccos would not.
        sine = np.sqrt(_norm2(quat.cross(gaze_dir, to_target)))
        along = quat.einsum("...i,...i->...", gaze_dir, to_target)
        err = np.degrees(np.arctan2(sine, along))
        err[_norm2(to_target) < 1e-12] = 0.0
        at = b.slot_flat
        _put(self.error_deg, at, err)
        acquired = err <= defaults.ACQUIRED_DEG
        _put(self.acquired, at, acquired)
        # Settled: the gaze direction has all but stopped turning (its chord this tick is the
        # angle turned) for a while, the slot fully faded in.
        chord = gaze_dir - _take(self._gaze_dir, at)
        still = _norm2(chord) <= (math.radians(defaults.SETTLED_DEG_PER_S) * dt) ** 2
        still &= b.weight >= 1.0
        still_for = np.where(still, _take(self._still_for, at) + dt, 0.0)
        _put(self._still_for, at, still_for)
        _put(self._gaze_dir, at, gaze_dir)
        _put(self.settled, at, (still_for >= defaults.SETTLED_SECONDS - 1e-9) & ~acquired)


@dataclass
class StepInputs:
    """One tick's inputs, checked (`GazeRig.checked`) and in the engine's storage, for C rows.

    root_pos `(C, 3)` and root_rot `(C, 4)` (unit) float32; local `(C, J, 4)` float32 in
    component-major order, the base pose that the tick overwrites with its output; targets
    `(C, L, 3)` float64 and is_dir `(C, L)`; additive `(C, J, 4)`, or `(K, J, 4)` for the
    increasing rows additive_rows `(K,)`, float32 component-major, or None.
    """

    dt: float
    root_pos: np.ndarray
    root_rot: np.ndarray
    local: np.ndarray
    targets: np.ndarray
    is_dir: np.ndarray
    additive: np.ndarray | None
    additive_rows: np.ndarray | None


@dataclass
class _Batch:
    """The active (character, slot) pairs of one tick, M of them, gathered into arrays.

    Per-joint arrays are `(M, G, ...)` over the gaze joints, body first, then the two eyes.
    """

    sc: np.ndarray
    sl: np.ndarray
    row_run: slice | None  # sc is one run of consecutive rows: gathers become slices
    at: tuple[Any, Any]  # (sc, sl), or (row_run, layer) when that is the same: `(C, L)` index
    tdir: np.ndarray
    weight: np.ndarray  # the slots' fade weights, refreshed in place every tick
    order: np.ndarray
    plan: LayerPlan
    origin: np.ndarray
    off: np.ndarray
    bias: np.ndarray
    tw: np.ndarray
    tw_poly: np.ndarray  # quat.slerp_poly(tw): the task weights' slerp correction, (M, G, 4)
    speed: np.ndarray
    keep: np.ndarray
    lim: np.ndarray
    blend: np.ndarray
    m: dict[int, np.ndarray]  # by phase (its first gaze joint): `(M, G_phase, 4)`
    y: dict[int, np.ndarray]
    hint_pending: np.ndarray
    prio_flat: np.ndarray  # priority joint * capacity + row: the index into world arrays' .T
    slot_flat: np.ndarray  # layer * capacity + row: the index into per-slot arrays (_take)
    prio_vectors: np.ndarray  # (M, 2, 3): the priority joint's aim direction and ray origin
    prio_origin: bool  # some priority joint's ray starts off its centre
    unsmoothed: dict[int, bool]  # by the first gaze joint of a phase: no smoothing anywhere
    whole: dict[int, bool | None]  # by phase likewise: motion.whole_weights of its task weights
    has_off: bool
    has_bias: bool
    twist: np.ndarray
    dt: float = 0.0  # the tick length `step` and `smooth` were computed for
    step: np.ndarray | None = None
    smooth: np.ndarray | None = None
    smooth_poly: np.ndarray | None = None
    # The human profile's slots: their positions in the batch (None: there are none), their
    # parameters and the shift under way (gaze.human), and whether each must plan one.
    hsel: np.ndarray | None = None
    hparams: dict[str, np.ndarray] = field(default_factory=dict)
    hstate: dict[str, np.ndarray] = field(default_factory=dict)
    hneed: np.ndarray | None = None
    hall: bool = False  # every slot of the batch is a human one, in order
    hrows: Any = None  # their rows: a slice where they are a run, else indices
    hdir: bool = False  # some slot of the batch aims at a direction this tick
    heasing: bool = False  # some slot eases a bias or an offset (`eases`; plans change it)
    # This tick's biases and offsets where human slots ease them (else None: `bias`, `off`).
    bias_tick: np.ndarray | None = None
    off_tick: np.ndarray | None = None


# gaze.human.plan's parameters as the rig stores them (`_h_<name>`, per slot) ...
_HUMAN_PARAMS = (
    "group",
    "share_torso",
    "share_head",
    "top",
    "torso_top",
    "head_align",
    "torso_align",
    "head_speed",
    "eye_speed",
    "time_hint",
)
# ... and the state of its shifts (`_hs_<name>`), with each one's shape after (C, L).
_HUMAN_STATE = (
    "eye_start",
    "eye_dir",
    "eye_t",
    "eye_dur",
    "eye_peak",
    "eye_k",
    "body_start",
    "tops",
    "body_side",
    "eye_side",
    "share",
    "head_vertical",
    "head_more",
    "head_lat",
    "torso_lat",
    "span",
    "t",
    "look",
    "done_t",
    "plan_dir",
    "prev_dir",
    "amplitude",
    # where each body joint aimed last (bias and offset apart), and whether that is known
    "aim",
    "planned",
    # the bias and offset each gaze joint eases from over the shift, and where they are now
    "bias_start",
    "off_start",
    "bias_now",
    "off_now",
    "eases",
    "eye_vergence",
)


# The state's world directions: a character's turn carries them along (`_carry_shifts`).
_HUMAN_DIRECTIONS = (
    "eye_start",
    "eye_dir",
    "eye_side",
    "body_start",
    "tops",
    "body_side",
    "aim",
    "plan_dir",
    "prev_dir",
)


# The per-joint state of the body's shifts is kept in the engine's precision (it is the
# bulk of a tick's human work); the eyes' and the slots' scalars in float64.
_HUMAN_BODY_STATE = ("body_start", "body_side", "aim", "share")


def _human_state_shapes(nb: int) -> list[tuple[str, tuple[int, ...], type]]:
    """The shapes after (C, L) and dtypes of the human shift state, for `nb` body joints."""
    vectors = ("eye_start", "eye_dir", "eye_side", "plan_dir", "prev_dir")
    shapes = {name: (3,) for name in vectors}
    shapes["tops"] = (2, 3)  # the head's top joint's, then the torso's
    shapes |= {"body_start": (nb, 3), "body_side": (nb, 3), "share": (nb,), "aim": (nb, 3)}
    shapes |= {name: (nb + 2, 4) for name in ("bias_start", "off_start", "bias_now", "off_now")}
    return [
        (name, shapes.get(name, ()), DTYPE if name in _HUMAN_BODY_STATE else np.float64)
        for name in _HUMAN_STATE
    ]


def _add(
    local: np.ndarray, additive: np.ndarray, at: np.ndarray | None, sel: Any, idx: Any
) -> None:
    """Apply `additive` to the joints `sel` (a cheap index; `idx` the same as an array) of
    the rows `at` of `local` (all rows for None), in each joint's frame."""
    if at is None:
        local[:, sel] = quat.mul(local[:, sel], additive[:, sel])
    elif len(at):
        where = (at[:, None], idx[None, :])
        local[where] = quat.mul(local[where], additive[:, idx])


# Per-30 Hz-frame retention of the smoothing is capped so that a joint always moves on
# (SmartBody's 0.01 per-frame floor, made independent of the frame rate).
MAX_KEEP = 0.99


def _phases(a: np.ndarray, nb: int) -> dict[int, np.ndarray]:
    """A batch array `(M, G, ...)` split into the body's joints and the eyes', each an array of
    its own, by the phase's first gaze joint."""
    return {0: np.asfortranarray(a[:, :nb]), nb: np.asfortranarray(a[:, nb:])}


def _take(a: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """`a[rows, layers]` `(M, ...)` for a per-slot array `a` `(C, L, ...)` in Fortran order,
    by the slots' index into its first two axes, `flat` = layer * C + row (a batch keeps it:
    `slot_flat`), gathered straight into Fortran order (a plain gather comes back in C order)."""
    t = a.T  # (..., L, C), C order
    return t.reshape(*t.shape[:-2], -1).take(flat, axis=-1).T


def _put(a: np.ndarray, flat: np.ndarray, values: np.ndarray) -> None:
    """`a[rows, layers] = values` by the slots' `flat` index (`_take`'s inverse)."""
    t = a.T.view()
    t.shape = (*t.shape[:-2], -1)  # raises rather than copy: the write must reach `a`
    t[..., flat] = values.T


def _norm2(v: np.ndarray) -> np.ndarray:
    """Squared lengths `(...)` of vectors `(..., 3)`."""
    return quat.einsum("...i,...i->...", v, v)


def _row_run(rows: np.ndarray) -> slice | None:
    """Sorted `rows` `(M,)` (np.nonzero's order) as a slice when they are consecutive rows,
    each once."""
    if len(rows) == 0:
        return None
    first, last = int(rows[0]), int(rows[-1])
    # Sorted rows spanning len(rows) values are consecutive unless one repeats.
    if last - first != len(rows) - 1 or not quat.every(rows[1:] != rows[:-1]):
        return None
    return slice(first, last + 1)


def _active(blend: np.ndarray) -> np.ndarray:
    """Which joints take part in a controller: in its joint range, with a blend weight. Only
    those share the head speed, and only those count toward a time hint's travel."""
    return blend > 0.0


def _body_speeds(head_speed: Any, weights: np.ndarray) -> np.ndarray:
    """Per-joint speeds `(..., B)`: the head speed shared by task weight over active joints."""
    total = np.sum(weights, axis=-1, keepdims=True)
    shared = head_speed * weights / np.maximum(total, quat.EPS)  # paper 3.2.4
    return np.minimum(shared, MAX_SPEED)


def _offset_quat(direction: float, angle: float, roll: float) -> np.ndarray:
    """The aversion rotation: swing `angle` toward polar `direction` (0 up, 90 right), then roll."""
    d = math.radians(direction)
    # SmartBody set_offset_polar: swing axis Rz(d) * (-1, 0, 0); 0 tilts +Z up, 90 turns it right.
    axis = np.array([-math.cos(d), -math.sin(d), 0.0])
    swing = quat.from_axis_angle(axis, math.radians(angle))
    twist = quat.from_axis_angle(Z_AXIS, math.radians(roll))
    return quat.mul(swing, twist)
