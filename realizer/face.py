"""Face channels: expression weights 0..1 named as ARKit blendshapes, per character row.

Each rig group keeps a `Faces` over its rows: the blink schedule of every row (the next
spontaneous blink, the start of the last blink, a counter into the row's own random stream),
the face actions (`faceLexeme`, `face`, `blink`) running on them, and the channels `(C, K)` of
the last tick. A tick is a fixed number of numpy operations over all rows; the formulas are
gaze.lids'. Random draws are a hash of the row's seed (from the character's name) and its
counter: no generator objects, no global state, the same blinks on every run.
"""

from __future__ import annotations

import itertools

import numpy as np

from gaze import lids, quat

from . import layers

CHANNELS: tuple[str, ...] = (
    "eyeBlinkLeft",
    "eyeBlinkRight",
    "eyeWideLeft",
    "eyeWideRight",
    "eyeSquintLeft",
    "eyeSquintRight",
    "eyeLookUpLeft",
    "eyeLookUpRight",
    "eyeLookDownLeft",
    "eyeLookDownRight",
    "eyeLookInLeft",
    "eyeLookInRight",
    "eyeLookOutLeft",
    "eyeLookOutRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
)
INDEX = {name: k for k, name in enumerate(CHANNELS)}
K = len(CHANNELS)
BLINK = np.array([INDEX["eyeBlinkLeft"], INDEX["eyeBlinkRight"]])
LOOK_UP = np.array([INDEX["eyeLookUpLeft"], INDEX["eyeLookUpRight"]])
LOOK_DOWN = np.array([INDEX["eyeLookDownLeft"], INDEX["eyeLookDownRight"]])
# Positive heading turns toward the character's left: out for the left eye, in for the right.
LOOK_LEFTWARD = np.array([INDEX["eyeLookOutLeft"], INDEX["eyeLookInRight"]])
LOOK_RIGHTWARD = np.array([INDEX["eyeLookInLeft"], INDEX["eyeLookOutRight"]])


def _weights(**named: float) -> np.ndarray:
    out = np.zeros(K)
    for name, value in named.items():
        out[INDEX[name]] = value
    return out


# What each action moves at amount 1 (design choices after the FACS action units named).
ACTIONS: dict[str, np.ndarray] = {
    "WIDEN_EYES": _weights(eyeWideLeft=1.0, eyeWideRight=1.0),  # AU5
    "CLOSE_EYES": _weights(eyeBlinkLeft=1.0, eyeBlinkRight=1.0),  # AU43
    "BLINK": _weights(eyeBlinkLeft=1.0, eyeBlinkRight=1.0),  # AU45
    "RAISE_BROWS": _weights(browInnerUp=1.0, browOuterUpLeft=1.0, browOuterUpRight=1.0),
    "RAISE_LEFT_BROW": _weights(browInnerUp=0.5, browOuterUpLeft=1.0),
    "RAISE_RIGHT_BROW": _weights(browInnerUp=0.5, browOuterUpRight=1.0),
    "LOWER_BROWS": _weights(browDownLeft=1.0, browDownRight=1.0),  # AU4
    "LOWER_LEFT_BROW": _weights(browDownLeft=1.0),
    "LOWER_RIGHT_BROW": _weights(browDownRight=1.0),
    # Inner brows up, the brows drawn a little down and together: AU1 + a little AU4.
    "OBLIQUE_BROWS": _weights(browInnerUp=1.0, browDownLeft=0.25, browDownRight=0.25),
    "AU1": _weights(browInnerUp=1.0),
    "AU2": _weights(browOuterUpLeft=1.0, browOuterUpRight=1.0),
    "AU7": _weights(eyeSquintLeft=1.0, eyeSquintRight=1.0),
}
_LEFT = np.array([name.endswith("Left") for name in CHANNELS])
_RIGHT = np.array([name.endswith("Right") for name in CHANNELS])


def action_weights(action: str, side: str, amount: float) -> np.ndarray:
    """The channel weights `(K,)` of an action at `amount` on `side` (BOTH, LEFT, RIGHT): a
    one-sided action keeps its side's channels and half of the unsided ones (browInnerUp)."""
    weights = ACTIONS[action] * float(np.clip(amount, 0.0, 1.0))
    if side == "BOTH":
        return weights
    other = _RIGHT if side == "LEFT" else _LEFT
    own = _LEFT if side == "LEFT" else _RIGHT
    return np.where(other, 0.0, np.where(own, weights, 0.5 * weights))


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser (Steele, Lea & Flood 2014), on uint64 arrays `(...)`."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def uniform(seed: np.ndarray, counter: np.ndarray, stream: int) -> np.ndarray:
    """Draws in (0, 1) `(R,)`, one per row: a hash of its seed, counter and `stream`."""
    with np.errstate(over="ignore"):
        key = seed * np.uint64(0x9E3779B97F4A7C15) + counter * np.uint64(0xD1B54A32D192ED03)
        bits = _mix(key + np.uint64(stream) * np.uint64(0x8CB92BA72F3D8DD7))
    return ((bits >> np.uint64(11)).astype(np.float64) + 0.5) / 2.0**53


def normal(seed: np.ndarray, counter: np.ndarray) -> np.ndarray:
    """Standard normal draws `(R,)` (Box-Muller on two of the row's uniform streams)."""
    u1, u2 = uniform(seed, counter, 1), uniform(seed, counter, 2)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


# A blink start this long ago is no blink at all.
_NEVER = -1e9
MU, SIGMA = lids.interval_params()


class Faces:
    """The face state of the C rows of one rig group.

    seed, draws (C,) uint64: each row's random stream; spontaneous, evoked (C,) bool: whether
    the row blinks on its own and on gaze shifts (the human profile); next_blink, blink_start
    and prior_start (C,) s: the next spontaneous blink, the start of the last blink and of the
    one before it (still reopening when the last began); channels (C, K) the weights of the
    last tick, in CHANNELS order. Face actions are
    kept as records and turned into arrays `(M, ...)` only when one starts or ends.
    """

    def __init__(self, capacity: int) -> None:
        self.seed = np.zeros(capacity, dtype=np.uint64)
        self.draws = np.zeros(capacity, dtype=np.uint64)
        self.spontaneous = np.zeros(capacity, dtype=bool)
        self.evoked = np.zeros(capacity, dtype=bool)
        self.next_blink = np.full(capacity, np.inf)
        self.blink_start = np.full(capacity, _NEVER)
        self.prior_start = np.full(capacity, _NEVER)
        self.channels = np.zeros((capacity, K))
        self._actions: dict[int, tuple[int, float, float, float, float, np.ndarray]] = {}
        self._stops: dict[int, float] = {}
        self._ids = itertools.count()
        self._arrays: tuple[np.ndarray, ...] | None = None

    def resize(self, capacity: int) -> None:
        """Grow to `capacity` rows, keeping the old ones."""
        old = len(self.seed)
        for name, fill in (
            ("seed", 0),
            ("draws", 0),
            ("spontaneous", False),
            ("evoked", False),
            ("next_blink", np.inf),
            ("blink_start", _NEVER),
            ("prior_start", _NEVER),
        ):
            array = getattr(self, name)
            grown = np.full(capacity, fill, dtype=array.dtype)
            grown[:old] = array
            setattr(self, name, grown)
        channels = np.zeros((capacity, K))
        channels[:old] = self.channels
        self.channels = channels

    def add(self, row: int, seed: int, blinks: bool, now: float) -> None:
        """Row `row` starts with its own random stream; `blinks`: spontaneously and on gaze
        shifts, the first spontaneous blink one interval after `now`."""
        self.seed[row] = np.uint64(seed)
        self.draws[row] = 0
        self.spontaneous[row] = self.evoked[row] = blinks
        self.blink_start[row] = self.prior_start[row] = _NEVER
        self.channels[row] = 0.0
        self.next_blink[row] = np.inf
        if blinks:
            rows = np.array([row])
            self.next_blink[row] = now + self._interval(rows)[0]

    def remove_row(self, row: int) -> None:
        """Forget a row: no blinks, no actions."""
        self.spontaneous[row] = self.evoked[row] = False
        self.next_blink[row] = np.inf
        for action in [a for a, rec in self._actions.items() if rec[0] == row]:
            self.remove(action)

    def start(
        self, row: int, start: float, peak: float, relax: float, end: float, weights: np.ndarray
    ) -> int:
        """A face action on `row` with `weights` `(K,)` over its envelope (simulation s); its
        id."""
        action = next(self._ids)
        self._actions[action] = (row, start, peak, relax, end, weights)
        self._arrays = None
        return action

    def interrupt(self, action: int, now: float) -> None:
        """Fade an action out from `now` (over layers.INTERRUPT_FADE_S); `remove` it after."""
        if action in self._actions:
            self._stops[action] = now
            self._arrays = None

    def remove(self, action: int) -> None:
        self._actions.pop(action, None)
        self._stops.pop(action, None)
        self._arrays = None

    def _interval(self, rows: np.ndarray) -> np.ndarray:
        """The next inter-blink interval (s) of each of `rows` `(R,)`, using one draw each."""
        draws = normal(self.seed[rows], self.draws[rows])
        self.draws[rows] += np.uint64(1)
        return lids.interval_s(draws, MU, SIGMA)

    def step(self, t: float, eyes: np.ndarray, shift_deg: np.ndarray) -> None:
        """The channels at time `t` from the eye angles `eyes` `(C, 2, 2)` (left, right eye;
        pitch, heading in degrees, relative to the head) and the amplitude `shift_deg` `(C,)`
        of the gaze shifts that began this tick (0 where none did)."""
        self._blinks(t, shift_deg)
        # A blink begun while the last one reopened closes the lids again from where they are.
        closure = np.maximum(
            lids.blink_closure(t - self.blink_start), lids.blink_closure(t - self.prior_start)
        )
        out = self._actions_at(t)
        pitch, heading = eyes[..., 0], eyes[..., 1]
        lid = lids.lid_pitch(pitch)
        out[:, LOOK_DOWN] += lids.look_weight(lid, lids.LOOK_DOWN_DEG)
        out[:, LOOK_UP] += lids.look_weight(-lid, lids.LOOK_UP_DEG)
        out[:, LOOK_LEFTWARD] += lids.look_weight(heading, lids.LOOK_SIDE_DEG)
        out[:, LOOK_RIGHTWARD] += lids.look_weight(-heading, lids.LOOK_SIDE_DEG)
        # A blink (or an action closing the lids) closes them from where they rest.
        follow = lids.downgaze_narrowing(pitch)
        closing = np.clip(closure[:, None] + out[:, BLINK], 0.0, 1.0)
        out[:, BLINK] = follow + (1.0 - follow) * closing
        np.clip(out, 0.0, 1.0, out=out)
        self.channels = np.nan_to_num(out, nan=0.0)

    def _blinks(self, t: float, shift_deg: np.ndarray) -> None:
        """Begin the blinks due at `t`: spontaneous ones whose time has come, and those a gaze
        shift evokes, unless the lids are still closing or closed in a blink (a reopening one
        closes again); each begun blink (and each one skipped) draws the next interval."""
        due = self.spontaneous & (t >= self.next_blink)
        shifted = np.flatnonzero(self.evoked & (shift_deg > 0.0))
        evoke = np.zeros_like(due)
        if len(shifted):
            chance = uniform(self.seed[shifted], self.draws[shifted], 3)
            self.draws[shifted] += np.uint64(1)
            evoke[shifted] = chance < lids.evoked_probability(shift_deg[shifted])
        if not (due.any() or evoke.any()):
            return
        busy = t - self.blink_start < lids.CLOSE_S + lids.CLOSED_S
        begin = (due | evoke) & ~busy
        self.prior_start[begin] = self.blink_start[begin]
        self.blink_start[begin] = t
        redraw = np.flatnonzero((due | begin) & self.spontaneous)
        if len(redraw):
            self.next_blink[redraw] = t + self._interval(redraw)

    def _actions_at(self, t: float) -> np.ndarray:
        """The running actions' weights summed per row `(C, K)`."""
        out = np.zeros((len(self.seed), K))
        if not self._actions:
            return out
        if self._arrays is None:
            ids = list(self._actions)
            recs = [self._actions[a] for a in ids]
            self._arrays = (
                np.array([r[0] for r in recs], dtype=np.intp),
                np.array([r[1:5] for r in recs], dtype=float).reshape(-1, 4),
                np.array([r[5] for r in recs]).reshape(-1, K),
                np.array([self._stops.get(a, np.inf) for a in ids]),
            )
        rows, times, weights, stops = self._arrays
        level = lids.envelope(t, *times.T) * layers.fade_weight(t, stops)
        np.add.at(out, rows, level[:, None] * weights)
        return out


def eye_angles(pose: np.ndarray, rest: np.ndarray, eye_joints: np.ndarray) -> np.ndarray:
    """(pitch, heading) degrees `(C, 2, 2)` of the two eyes of poses `(C, J, 4)`, each eye's
    local rotation taken relative to its rest rotation `(J, 4)`."""
    local = np.asarray(pose[:, eye_joints], dtype=np.float64)
    turn = quat.mul(quat.conj(np.asarray(rest[eye_joints], dtype=np.float64)), local)
    pitch, heading, _ = quat.to_euler(turn)
    return np.stack([pitch, heading], axis=-1)
