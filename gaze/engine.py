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
from typing import Any

import numpy as np

from gaze import defaults, quat
from gaze.keys import Key
from gaze.layering import blend_layers
from gaze.motion import pursue, weighted_goal
from gaze.params import ControllerParams
from gaze.skeleton import Skeleton, forward_kinematics
from gaze.solver import aim
from gaze.timing import hint_head_speed

# Direction targets are aimed at as points this far away (meters).
FAR = 1e6

Z_AXIS = np.array([0.0, 0.0, 1.0])


def _check_finite(name: str, value: np.ndarray) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name} contains non-finite values (NaN or infinity); expected finite")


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

    def __init__(self, skeleton: Skeleton, *, layers: int = 8, capacity: int = 16) -> None:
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
        self._zero_pos, self._zero_rot = zero_pos, zero_rot
        parents = sk.parents[self._gj]
        self._gparent = parents
        parent_zero = np.where((parents >= 0)[:, None], zero_rot[np.maximum(parents, 0)], 0.0)
        parent_zero[parents < 0] = quat.identity()
        self._zp = parent_zero
        self._zj = zero_rot[self._gj]
        self._aligned_rest = bool(np.allclose(np.abs(zero_rot[:, 3]), 1.0, atol=1e-12))
        left, right = zero_pos[eyes[0]], zero_pos[eyes[1]]
        iod = float(np.linalg.norm(left - right))
        forward_point = 0.5 * (left + right) + np.array([0.0, 0.0, iod])
        self._fo = np.zeros((len(self._gj), 3))
        self._fo[:nb] = forward_point - zero_pos[body]
        # Joints whose world pose depends on an eye (their FK reruns after the eyes solve).
        depth_of = {int(j): d for d, lvl in enumerate(sk.levels) for j in lvl}
        self._eye_levels = max(depth_of[int(e)] for e in eyes)
        self._below_eyes = any(
            any(int(p) in (int(eyes[0]), int(eyes[1])) for p in sk.parents[lvl])
            for lvl in sk.levels
        )
        self._eye_parent = sk.parents[eyes]

    # -- storage ------------------------------------------------------------------------

    def _grow(self, capacity: int) -> None:
        old = self.capacity
        nj, ng, nl = self._nj, len(self._gj), self.layers
        rest = self.skeleton.rest
        zp = np.broadcast_to(self._zero_pos, (capacity, nj, 3))
        zr = np.broadcast_to(self._zero_rot, (capacity, nj, 4))
        fresh: dict[str, np.ndarray] = {
            "alive": np.zeros(capacity, dtype=bool),
            "active": np.zeros((capacity, nl), dtype=bool),
            "weight": np.zeros((capacity, nl)),
            "error_deg": np.zeros((capacity, nl)),
            "acquired": np.zeros((capacity, nl), dtype=bool),
            "world_pos": zp.copy(),
            "world_rot": zr.copy(),
            "_cpos": zp.copy(),
            "_crot": zr.copy(),
            "_local": np.broadcast_to(rest, (capacity, nj, 4)).copy(),
            "_order": np.zeros((capacity, nl), dtype=np.int64),
            "_fade_to": np.zeros((capacity, nl)),
            "_fade_rate": np.zeros((capacity, nl)),
            "_hint": np.zeros((capacity, nl)),
            "_hint_pending": np.zeros((capacity, nl), dtype=bool),
            "_head_speed": np.zeros((capacity, nl)),
            "_prio": np.zeros((capacity, nl), dtype=np.int64),
            "_blend": np.zeros((capacity, nl, ng)),
            "_tw": np.zeros((capacity, nl, ng)),
            "_speed": np.zeros((capacity, nl, ng)),
            "_keep": np.zeros((capacity, nl, ng)),
            "_lim": np.zeros((capacity, nl, ng, 4)),
            "_bias": quat.identity((capacity, nl, ng)),
            "_off": quat.identity((capacity, nl, ng)),
            "_origin": np.zeros((capacity, nl, ng, 3)),
            "_m": quat.identity((capacity, nl, ng)),
            "_y": quat.identity((capacity, nl, ng)),
        }
        for name, arr in fresh.items():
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
        self.alive[row] = False
        self.active[row] = False
        self.weight[row] = 0.0
        self.error_deg[row] = 0.0
        self.acquired[row] = False
        self._hint_pending[row] = False
        self._local[row] = self.skeleton.rest
        self._cpos[row] = self._zero_pos
        self._crot[row] = self._zero_rot
        self.world_pos[row] = self._zero_pos
        self.world_rot[row] = self._zero_rot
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

    def update(self, row: int, layer: int, params: ControllerParams) -> None:
        """Change the parameters of a running slot, keeping its motion state.

        Joints the new range adds start from the character's current pose.
        """
        self._check_slot(row, layer)
        if not self.active[row, layer]:
            raise ValueError(f"slot ({row}, {layer}) is not running; start it first")
        old = self._params[(row, layer)]
        self._configure(row, layer, params)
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
        self.active[row, layer] = False
        self.weight[row, layer] = 0.0
        self.acquired[row, layer] = False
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
        return self._to_aligned(self._local[row, self._gj])

    def _to_aligned(self, local: np.ndarray) -> np.ndarray:
        """Local joint rotations of the gaze joints `(..., G, 4)` in the aligned frame."""
        if self._aligned_rest:
            return local
        return quat.mul(quat.mul(self._zp, local), quat.conj(self._zj))

    def _configure(self, row: int, layer: int, params: ControllerParams) -> None:
        if not isinstance(params, ControllerParams):
            raise ValueError(f"params must be a ControllerParams, got {type(params).__name__}")
        keys = [Key(int(k)) for k in self._gkey]
        in_range = self._in_range(params)
        chain = self._chain
        prio_key = params.priority_key
        # The priority joint is the first joint of the priority key, or of the next key up
        # that has joints in this skeleton.
        candidates = np.flatnonzero((self._gkey >= prio_key) & in_range)
        prio = int(candidates[0]) if len(candidates) else len(self._gj) - 2
        p = chain[prio]
        weights = 1.0 / np.maximum(p + 1.0 - chain, 1.0)  # paper 3.2.1: 1, 1/2, 1/3 ... down
        if params.task_weights is not None:
            given = [params.task_weights.get(k) for k in keys]
            weights = np.array([w if o is None else o for w, o in zip(weights, given, strict=True)])
        head_speed = defaults.HEAD_SPEED if params.head_speed is None else params.head_speed
        eye_speed = defaults.EYE_SPEED if params.eye_speed is None else params.eye_speed
        nb = self._nb
        body_w = np.where(in_range[:nb], weights[:nb], 0.0)
        speed = np.full(len(keys), math.radians(eye_speed))
        speed[:nb] = _body_speeds(math.radians(head_speed), body_w)
        blend = np.array([params.blend.get(k, defaults.BLEND[k]) for k in keys])
        smooth = np.array([params.smoothing.get(k, defaults.SMOOTHING[k]) for k in keys])
        lim = np.empty((len(keys), 4))
        bias = np.empty((len(keys), 4))
        off = quat.identity(len(keys))
        o = params.offset
        offset_q = _offset_quat(o.direction, o.angle, o.roll)
        for g, k in enumerate(keys):
            given = params.limits.get(k)
            base = defaults.LIMITS[k]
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
        self._blend[row, layer] = np.where(in_range, blend, 0.0)
        self._tw[row, layer] = weights
        self._speed[row, layer] = speed
        self._keep[row, layer] = np.minimum(smooth, MAX_KEEP)
        self._lim[row, layer] = lim
        self._bias[row, layer] = bias
        self._off[row, layer] = off
        self._origin[row, layer] = quat.rotate(quat.mul(off, bias), self._fo)
        self._prio[row, layer] = prio
        self._head_speed[row, layer] = math.radians(head_speed)
        self._hint[row, layer] = 0.0 if params.time_hint is None else params.time_hint
        self._hint_pending[row, layer] = params.time_hint is not None
        self._params[(row, layer)] = params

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
    ) -> np.ndarray:
        """Advance every character by `dt` seconds; returns the final local pose `(C, J, 4)`.

        `root_pos` `(C, 3)` and `root_rot` `(C, 4)` place the characters, `base_pose`
        `(C, J, 4)` is the underlying local pose, `targets` `(C, L, 3)` world points (world
        directions where `target_is_direction` `(C, L)` is True), `additive` `(C, J, 4)` local
        rotations applied over the gaze output (in each joint's frame) before the eyes solve.
        """
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite number of seconds, got {dt!r}")
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0 seconds, got {dt!r}")
        c, nl, nj = self.capacity, self.layers, self._nj
        alive = self.alive
        root_pos = _array("root_pos", root_pos, (c, 3))
        root_rot = _array("root_rot", root_rot, (c, 4))
        base_pose = _array("base_pose", base_pose, (c, nj, 4))
        targets = _array("targets", targets, (c, nl, 3))
        try:
            is_dir = np.asarray(target_is_direction, dtype=bool)
        except (TypeError, ValueError):
            raise ValueError("target_is_direction must be a boolean array (C, L)") from None
        if is_dir.shape != (c, nl):
            raise ValueError(f"target_is_direction must have shape {(c, nl)}, got {is_dir.shape}")
        _check_finite("root_pos", root_pos[alive])
        _check_finite("root_rot", root_rot[alive])
        _check_finite("base_pose", base_pose[alive])
        _check_finite("targets", targets[self.active])
        if additive is not None:
            additive = _array("additive", additive, (c, nj, 4))
            _check_finite("additive", additive[alive])
            additive = quat.normalize(additive)
        root_rot = quat.normalize(root_rot)
        base_pose = quat.normalize(base_pose)

        self._advance_fades(dt)
        sc, sl = np.nonzero(self.active)
        inv_root = quat.conj(root_rot[sc])
        tdir = is_dir[sc, sl]
        world_t = targets[sc, sl]
        rel = np.where(tdir[:, None], world_t, world_t - root_pos[sc])
        t_char = quat.rotate(inv_root, rel)
        norm = np.maximum(np.linalg.norm(t_char, axis=-1, keepdims=True), quat.EPS)
        t_char = np.where(tdir[:, None], t_char / norm * FAR, t_char)

        pending = self._hint_pending[sc, sl]
        if np.any(pending):
            self._apply_time_hints(sc[pending], sl[pending], t_char[pending], tdir[pending])

        local = base_pose.copy()
        nb = self._nb
        body_g = np.arange(nb)
        self._solve(sc, sl, body_g, t_char, tdir, self._cpos, self._crot, dt)
        self._layer(sc, sl, body_g, self._body, base_pose, local)
        if additive is not None:
            not_eyes = np.ones(nj, dtype=bool)
            not_eyes[self._eyes] = False
            local[:, not_eyes] = quat.mul(local[:, not_eyes], additive[:, not_eyes])
        ident_pos = np.zeros((c, 3))
        ident_rot = quat.identity(c)
        cpos, crot = forward_kinematics(self.skeleton, ident_pos, ident_rot, local)

        eye_g = np.arange(nb, nb + 2)
        self._solve(sc, sl, eye_g, t_char, tdir, cpos, crot, dt)
        self._layer(sc, sl, eye_g, self._eyes, base_pose, local)
        if additive is not None:
            local[:, self._eyes] = quat.mul(local[:, self._eyes], additive[:, self._eyes])
        if self._below_eyes:
            cpos, crot = forward_kinematics(self.skeleton, ident_pos, ident_rot, local)
        else:
            crot[:, self._eyes] = quat.mul(crot[:, self._eye_parent], local[:, self._eyes])

        self._local = local
        self._cpos, self._crot = cpos, crot
        self.world_pos = root_pos[:, None, :] + quat.rotate(root_rot[:, None, :], cpos)
        self.world_rot = quat.mul(root_rot[:, None, :], crot)
        self._measure(sc, sl, t_char, tdir)
        return local.copy()

    def _advance_fades(self, dt: float) -> None:
        w, to = self.weight, self._fade_to
        step = self._fade_rate * dt
        moving = self.active & (self._fade_rate > 0.0)
        new = np.where(w < to, np.minimum(w + step, to), np.maximum(w - step, to))
        self.weight = np.where(moving, new, w)

    def _solve(
        self,
        sc: np.ndarray,
        sl: np.ndarray,
        g: np.ndarray,
        t_char: np.ndarray,
        tdir: np.ndarray,
        cpos: np.ndarray,
        crot: np.ndarray,
        dt: float,
    ) -> None:
        """Advance the motion state of gaze joints `g` of the slots (sc, sl) by one tick."""
        joints = self._gj[g]
        parents = self._gparent[g]
        parent_rot = crot[sc[:, None], parents[None, :]]
        if not self._aligned_rest:
            parent_rot = quat.mul(parent_rot, quat.conj(self._zp[g]))
        centre = cpos[sc[:, None], joints[None, :]]
        rel = t_char[:, None, :] - np.where(tdir[:, None, None], 0.0, centre)
        local_t = quat.rotate(quat.conj(parent_rot), rel)
        idx = (sc[:, None], sl[:, None], g[None, :])
        ray = aim(local_t, self._origin[idx])
        goal = weighted_goal(ray, self._off[idx], self._tw[idx], self._bias[idx], self._lim[idx])
        m, y = pursue(goal, self._m[idx], self._y[idx], self._speed[idx], self._keep[idx], dt)
        self._m[idx] = m
        self._y[idx] = y

    def _layer(
        self,
        sc: np.ndarray,
        sl: np.ndarray,
        g: np.ndarray,
        joints: np.ndarray,
        base_pose: np.ndarray,
        local: np.ndarray,
    ) -> None:
        """Blend the slots' outputs for gaze joints `g` over the base pose, into `local`."""
        if len(sc) == 0:
            return
        idx = (sc[:, None], sl[:, None], g[None, :])
        alpha = self._blend[idx] * self.weight[sc, sl][:, None]
        rows, blended = blend_layers(
            sc,
            self._order[sc, sl],
            sl,
            alpha,
            self._y[idx],
            self._to_aligned_g(base_pose[:, joints], g),
        )
        local[rows[:, None], joints[None, :]] = self._from_aligned_g(blended, g)

    def _to_aligned_g(self, local: np.ndarray, g: np.ndarray) -> np.ndarray:
        if self._aligned_rest:
            return local
        return quat.mul(quat.mul(self._zp[g], local), quat.conj(self._zj[g]))

    def _from_aligned_g(self, aligned: np.ndarray, g: np.ndarray) -> np.ndarray:
        if self._aligned_rest:
            return aligned
        return quat.mul(quat.mul(quat.conj(self._zp[g]), aligned), self._zj[g])

    def _apply_time_hints(
        self, rows: np.ndarray, layers: np.ndarray, t_char: np.ndarray, tdir: np.ndarray
    ) -> None:
        nb = self._nb
        top = self._body[-1]
        head_rot = self._crot[rows, top]
        if not self._aligned_rest:
            head_rot = quat.mul(head_rot, quat.conj(self._zj[nb - 1]))
        head_pos = self._cpos[rows, top] + quat.rotate(head_rot, self._fo[nb - 1])
        to_target = np.where(tdir[:, None], t_char, t_char - head_pos)
        forward = quat.rotate(head_rot, Z_AXIS)
        idx = (rows[:, None], layers[:, None], np.arange(nb)[None, :])
        active_body = self._blend[idx] > 0.0
        speed = hint_head_speed(
            forward,
            to_target,
            np.where(active_body, self._tw[idx], 0.0),
            self._lim[idx],
            self._keep[idx],
            self._hint[rows, layers],
        )
        self._speed[idx] = _body_speeds(speed[:, None], np.where(active_body, self._tw[idx], 0.0))
        self._head_speed[rows, layers] = speed
        self._hint_pending[rows, layers] = False

    def _measure(
        self, sc: np.ndarray, sl: np.ndarray, t_char: np.ndarray, tdir: np.ndarray
    ) -> None:
        """error_deg and acquired of the active slots, from this tick's final pose."""
        self.error_deg[~self.active] = 0.0
        self.acquired[~self.active] = False
        if len(sc) == 0:
            return
        g = self._prio[sc, sl]
        j = self._gj[g]
        rot = self._crot[sc, j]
        if not self._aligned_rest:
            rot = quat.mul(rot, quat.conj(self._zj[g]))
        aim_q = quat.conj(quat.mul(self._off[sc, sl, g], self._bias[sc, sl, g]))
        direction = quat.rotate(quat.mul(rot, aim_q), Z_AXIS)
        origin = self._cpos[sc, j] + quat.rotate(rot, self._fo[g])
        to_target = np.where(tdir[:, None], t_char, t_char - origin)
        cos = np.sum(direction * to_target, axis=-1) / np.maximum(
            np.linalg.norm(to_target, axis=-1), quat.EPS
        )
        err = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        near = np.linalg.norm(to_target, axis=-1) < 1e-6
        err = np.where(near, 0.0, err)
        self.error_deg[sc, sl] = err
        self.acquired[sc, sl] = err <= defaults.ACQUIRED_DEG


# Per-30 Hz-frame retention of the smoothing is capped so that a joint always moves on
# (SmartBody's 0.01 per-frame floor, made independent of the frame rate).
MAX_KEEP = 0.99


def _body_speeds(head_speed: Any, weights: np.ndarray) -> np.ndarray:
    """Per-joint speeds `(..., B)`: the head speed shared by task weight over active joints."""
    total = np.sum(weights, axis=-1, keepdims=True)
    return head_speed * weights / np.maximum(total, quat.EPS)  # paper 3.2.4


def _offset_quat(direction: float, angle: float, roll: float) -> np.ndarray:
    """The aversion rotation: swing `angle` toward polar `direction` (0 up, 90 right), then roll."""
    d = math.radians(direction)
    # SmartBody set_offset_polar: swing axis Rz(d) * (-1, 0, 0); 0 tilts +Z up, 90 turns it right.
    axis = np.array([-math.cos(d), -math.sin(d), 0.0])
    swing = quat.from_axis_angle(axis, math.radians(angle))
    twist = quat.from_axis_angle(Z_AXIS, math.radians(roll))
    return quat.mul(swing, twist)
