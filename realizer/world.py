"""The world: characters, pawns, their BML blocks and layered gaze controllers.

No sockets, no asyncio, no clock: `tick()` advances simulation time by 1/rate s. A tick
admits the blocks submitted since the last one (MERGE and REPLACE start now, APPEND after
everything the character has planned), pops the events that fell due (sync points, block ends,
slot releases), resolves every gaze target from the joint table in one gather, steps each rig
(one per distinct skeleton) once for all its characters, then reports the gazes that acquired
their targets. Feedback comes back from the call that caused it, in order.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from bml.errors import BMLError
from bml.parser import parse_block
from bml.plan import Block
from gaze.params import ControllerParams
from gaze.skeleton import Skeleton, SkeletonError, preset

from . import feedback as fb
from . import targets
from .blocks import (
    DONE,
    PENDING,
    RANK_BLOCK_END,
    RANK_RELEASE,
    RANK_SYNC,
    RUNNING,
    BehaviourRun,
    BlockRun,
    EventQueue,
    due_tick,
)
from .controllers import covers, gaze_params, retarget_params
from .errors import WorldError
from .feedback import Feedback
from .heads import HeadMovements
from .layers import INTERRUPT_FADE_S as HEAD_FADE_S
from .pawns import PawnTable
from .rigs import RigGroup
from .snapshot import Snapshot

__all__ = ["Feedback", "Snapshot", "World", "WorldError"]

# An interrupted gaze fades back to what lies under it over this long instead of snapping.
GAZE_INTERRUPT_FADE_S = 0.3
DROPPED = "dropped"
GAZES = ("gaze", "gazeShift")
MAX_NAME = 200


@dataclass(eq=False)
class Slot:
    """A controller layer of one character: who drives it and what it is for."""

    layer: int
    params: ControllerParams
    owner: BehaviourRun | None
    handle: str | None = None
    rest: bool = False  # a gazeShift that ended: part of the character's rest gaze
    releasing: bool = False  # fading out after an interruption


@dataclass(eq=False)
class Character:
    name: str
    group: RigGroup
    heads: HeadMovements
    row: int
    skeleton_name: str
    slots: dict[int, Slot] = field(default_factory=dict)
    handles: dict[str, Slot] = field(default_factory=dict)
    blocks: list[BlockRun] = field(default_factory=list)  # pending and running, in order


class World:
    """Characters and pawns stepped at a fixed rate; see the module docstring."""

    def __init__(
        self,
        *,
        rate: float = 60.0,
        max_characters: int = 1000,
        max_controllers: int = 8,
        speech_rate_wpm: float = 150.0,
    ) -> None:
        if not (isinstance(rate, int | float) and math.isfinite(rate) and rate > 0):
            raise WorldError("bad_value", f"rate must be a finite tick rate > 0 Hz, got {rate!r}")
        limits = {"max_characters": max_characters, "max_controllers": max_controllers}
        for label, value in limits.items():
            if not (isinstance(value, int) and value >= 1):
                raise WorldError("bad_value", f"{label} must be an integer >= 1, got {value!r}")
        if not (math.isfinite(speech_rate_wpm) and speech_rate_wpm > 0):
            raise WorldError(
                "bad_value", f"speech_rate_wpm must be > 0 words/minute, got {speech_rate_wpm!r}"
            )
        self.rate = float(rate)
        self.max_characters = max_characters
        self.max_controllers = max_controllers
        self.speech_rate_wpm = float(speech_rate_wpm)
        self.tick_index = 0
        self._groups: list[RigGroup] = []
        self._heads: list[HeadMovements] = []
        self._group_of_key: dict[str, RigGroup] = {}
        self._presets: dict[str, Skeleton] = {}
        self._chars: dict[str, Character] = {}
        self._by_row: dict[tuple[int, int], Character] = {}
        self._pawns = PawnTable()
        self._events = EventQueue()
        self._submitted: list[BlockRun] = []
        self._seq = 0
        self._order = 0

    @property
    def time(self) -> float:
        """Simulation time (s) of the last tick."""
        return self.tick_index / self.rate

    # ----- characters and pawns -------------------------------------------------------

    def add_character(
        self,
        name: str,
        skeleton: str | dict | Skeleton = "smartbody",
        position: Sequence[float] = (0.0, 0.0, 0.0),
        rotation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        """Create character `name` with a skeleton (preset name, skeleton JSON or Skeleton) at a
        root position (meters) and rotation [x, y, z, w]. WorldError: duplicate_character,
        bad_skeleton, bad_value, limit."""
        _check_name(name, "character")
        if name in self._chars:
            raise WorldError("duplicate_character", f"a character named {name!r} already exists")
        if name in self._pawns.rows:
            raise WorldError(
                "duplicate_character", f"{name!r} is a pawn; a character needs a name of its own"
            )
        if len(self._chars) >= self.max_characters:
            raise WorldError(
                "limit", f"the world holds max_characters={self.max_characters} characters already"
            )
        pos = _vector(position, 3, f"position of {name}")
        rot = _rotation(rotation, f"rotation of {name}")
        skel, label = self._skeleton_of(skeleton)
        group = self._group_for(skel)
        row = group.add(pos, rot)
        char = Character(name, group, self._heads[group.source - 1], row, label)
        self._chars[name] = char
        self._by_row[(group.source, row)] = char

    def remove_character(self, name: str) -> list[Feedback]:
        """Remove a character; its blocks end (interrupted) and gazes at it keep the last point."""
        char = self._character(name)
        out: list[Feedback] = []
        for run in [r for r in self._submitted if r.character == name]:
            self._submitted.remove(run)
            out.append(fb.block_end(name, run.id, self.time, "interrupted"))
        for run in list(char.blocks):
            self._interrupt_block(char, run, out, fade=False)
        del self._chars[name]
        del self._by_row[(char.group.source, char.row)]
        char.heads.remove_row(char.row)
        self._freeze_references(char.group.source, char.row)
        char.group.remove(char.row)
        return out

    def move_character(
        self,
        name: str,
        position: Sequence[float] | None = None,
        rotation: Sequence[float] | None = None,
    ) -> None:
        """Set a character's root position and/or rotation."""
        char = self._character(name)
        if position is not None:
            char.group.root_pos[char.row] = _vector(position, 3, f"position of {name}")
        if rotation is not None:
            char.group.root_rot[char.row] = _rotation(rotation, f"rotation of {name}")
        char.group.refresh_row(char.row)

    def set_pawn(
        self,
        name: str,
        position: Sequence[float],
        rotation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        """Create or move pawn `name` (a gaze target) to a world position and rotation."""
        _check_name(name, "pawn")
        if name in self._chars:
            raise WorldError(
                "duplicate_character", f"{name!r} is a character; a pawn needs a name of its own"
            )
        pos = _vector(position, 3, f"position of pawn {name}")
        rot = _rotation(rotation, f"rotation of pawn {name}")
        self._pawns.set(name, pos, rot)

    def remove_pawn(self, name: str) -> None:
        """Remove a pawn; gazes at it keep looking at where it was."""
        if name not in self._pawns.rows:
            raise WorldError(
                "unknown_pawn", f"no pawn named {name!r}; pawns: {sorted(self._pawns.rows)}"
            )
        row = self._pawns.rows[name]
        self._freeze_references(targets.PAWN_SOURCE, row)
        self._pawns.remove(name)

    def set_pose(self, name: str, joints: Mapping[str, Sequence[float]]) -> None:
        """Set the underlying pose: local rotations [x, y, z, w] by joint name; joints not named
        take their rest rotation."""
        char = self._character(name)
        skel = char.group.skeleton
        pose = np.array(skel.rest, dtype=float, copy=True)
        if not isinstance(joints, Mapping):
            raise WorldError("bad_value", f"a pose maps joint names to [x,y,z,w], got {joints!r}")
        for joint, value in joints.items():
            try:
                index = skel.index(joint)
            except SkeletonError:
                raise WorldError(
                    "bad_value", f"{name} has no joint {joint!r}; joints: {', '.join(skel.names)}"
                ) from None
            pose[index] = _rotation(value, f"rotation of joint {joint}")
        char.group.base[char.row] = pose

    def skeleton(self, name: str) -> Skeleton:
        """The skeleton of a character."""
        return self._character(name).group.skeleton

    def scene(self) -> dict:
        """Characters (name, skeleton, position, rotation) and pawns (name, position, rotation)."""
        chars = [
            {
                "name": c.name,
                "skeleton": c.skeleton_name,
                "position": c.group.root_pos[c.row].tolist(),
                "rotation": c.group.root_rot[c.row].tolist(),
            }
            for c in self._chars.values()
        ]
        pawns = [
            {
                "name": n,
                "position": self._pawns.positions[r].tolist(),
                "rotation": self._pawns.rotations[r].tolist(),
            }
            for n, r in self._pawns.rows.items()
        ]
        return {"characters": chars, "pawns": pawns}

    # ----- BML --------------------------------------------------------------------------

    def submit_bml(self, text: str, character: str | None = None) -> list[Feedback]:
        """Parse a BML block now and queue it for the next tick by its composition.

        Returns the immediate feedback: the block's warnings, or a warningFeedback when the
        document cannot run at all. The character is `character` or the block's characterId;
        WorldError (unknown_character) if neither names a known character, (bad_bml) if the
        document cannot be parsed and names no known character.
        """
        if character is not None and character not in self._chars:
            raise self._unknown(character)
        try:
            block = parse_block(text, speech_rate_wpm=self.speech_rate_wpm)
        except BMLError as err:
            if character is None:
                raise WorldError("bad_bml", f"{err.type}: {err.message}") from None
            where = err.block_id or "bml"
            return [fb.warning(character, err.type, where, err.message, err.block_id, "rejected")]
        return self.submit_block(block, character)

    def submit_block(self, block: Block, character: str | None = None) -> list[Feedback]:
        """Queue an already parsed block (bml.plan.Block) for the next tick, as submit_bml does
        after parsing: its warnings come back now. WorldError (unknown_character) if neither
        `character` nor the block's characterId names a known character."""
        name = character or block.character
        if name is None:
            raise WorldError(
                "unknown_character",
                f"block {block.id!r} names no character (characterId) and none was given",
            )
        if name not in self._chars:
            raise self._unknown(name)
        out = [fb.warning(name, w.type, w.id, w.text, block.id) for w in block.warnings]
        char = self._chars[name]
        if any(r.id == block.id for r in char.blocks + self._submitted if r.character == name):
            text_ = f"block {block.id!r} is already pending or running for {name}; block ignored"
            out.append(fb.warning(name, "PARSING_FAILURE", block.id, text_, block.id, "rejected"))
            return out
        self._seq += 1
        self._submitted.append(BlockRun(block, name, self._seq))
        return out

    def tick(self) -> list[Feedback]:
        """Advance one tick of 1/rate s; the feedback of this tick, in order."""
        self.tick_index += 1
        out: list[Feedback] = []
        submitted, self._submitted = self._submitted, []
        for run in submitted:
            self._admit(run, out)
        self._run_events(out)
        self._step_rigs()
        self._report_acquired(out)
        return out

    def shutdown(self) -> list[Feedback]:
        """End (interrupted) everything pending or running; the end feedback."""
        out: list[Feedback] = []
        for run in self._submitted:
            out.append(fb.block_end(run.character, run.id, self.time, "interrupted"))
        self._submitted = []
        for char in self._chars.values():
            for run in list(char.blocks):
                self._interrupt_block(char, run, out, fade=True)
        return out

    def snapshot(self) -> Snapshot:
        """The state after the last tick, for streaming."""
        chars = list(self._chars.values())
        poses = {id(g): g.pose.copy() for g in self._groups}
        return Snapshot(
            tick=self.tick_index,
            time=self.time,
            characters=tuple(c.name for c in chars),
            positions=np.array([c.group.root_pos[c.row] for c in chars]).reshape(-1, 3),
            rotations=np.array([c.group.root_rot[c.row] for c in chars]).reshape(-1, 4),
            joints=tuple(poses[id(c.group)][c.row] for c in chars),
            joint_names=tuple(c.group.skeleton.names for c in chars),
        )

    # ----- block lifecycle ----------------------------------------------------------------

    def _admit(self, run: BlockRun, out: list[Feedback]) -> None:
        char = self._chars[run.character]
        composition = run.block.composition
        if composition == "REPLACE":
            for other in list(char.blocks):
                self._interrupt_block(char, other, out, fade=True)
        waits = {b for b in char.blocks if b.state != DONE} if composition == "APPEND" else set()
        char.blocks.append(run)
        if waits:
            run.waits_for = waits
        else:
            self._start_block(run, out)

    def _start_block(self, run: BlockRun, out: list[Feedback]) -> None:
        run.state = RUNNING
        run.start_tick = self.tick_index
        out.append(fb.block_start(run.character, run.id, self.time))
        out.append(fb.prediction(run.character, run.block, self.time))
        last = run.block.end
        for behaviour in run.block.behaviours:
            brun = BehaviourRun(run, behaviour)
            run.behaviours.append(brun)
            for name, local in behaviour.sync.items():
                last = max(last, local)
                if behaviour.kind == "gaze" and name == "ready":
                    continue  # reported when the gaze acquires its target, or at relax
                self._events.push(
                    due_tick(run.start_tick, local, self.rate), RANK_SYNC, "sync", (brun, name)
                )
        self._events.push(
            due_tick(run.start_tick, last, self.rate), RANK_BLOCK_END, "block_end", run
        )

    def _run_events(self, out: list[Feedback]) -> None:
        while (event := self._events.pop_due(self.tick_index)) is not None:
            kind, payload = event
            if kind == "sync":
                self._on_sync(*payload, out)
            elif kind == "block_end":
                self._on_block_end(payload, out)
            elif kind == "release_slot":
                self._on_release_slot(*payload)
            else:
                char, move_id = payload
                if self._chars.get(char.name) is char:
                    char.heads.remove(move_id)

    def _on_sync(self, brun: BehaviourRun, name: str, out: list[Feedback]) -> None:
        run = brun.block
        if run.state != RUNNING or brun.state in (DONE, DROPPED):
            return
        char = self._chars[run.character]
        kind = brun.behaviour.kind
        if name == "start" and brun.state == PENDING:
            brun.state = RUNNING
            if kind in GAZES and not self._gaze_start(char, brun, out):
                brun.state = DROPPED
                return
            if kind == "head":
                self._head_start(char, brun)
        if kind == "gaze" and name in ("relax", "end"):
            self._report(brun, "ready", out)
            if name == "relax":
                self._gaze_relax(char, brun)
        if name == "end":
            self._finish_behaviour(char, brun)
        self._report(brun, name, out)

    def _on_block_end(self, run: BlockRun, out: list[Feedback]) -> None:
        if run.state != RUNNING:
            return
        char = self._chars[run.character]
        for brun in run.behaviours:
            if brun.state not in (DONE, DROPPED):
                self._finish_behaviour(char, brun)
        run.state = DONE
        char.blocks.remove(run)
        out.append(fb.block_end(run.character, run.id, self.time, "complete"))
        for waiting in [b for b in char.blocks if b.state == PENDING]:
            waiting.waits_for.discard(run)
            if not waiting.waits_for:
                self._start_block(waiting, out)

    def _interrupt_block(
        self, char: Character, run: BlockRun, out: list[Feedback], *, fade: bool
    ) -> None:
        if run.state == RUNNING:
            for brun in run.behaviours:
                if brun.state == RUNNING:
                    self._interrupt_behaviour(char, brun, fade)
                brun.state = DONE
        run.state = DONE
        char.blocks.remove(run)
        out.append(fb.block_end(char.name, run.id, self.time, "interrupted"))

    def _report(self, brun: BehaviourRun, name: str, out: list[Feedback]) -> None:
        if name in brun.reported or name not in brun.behaviour.sync:
            return
        brun.reported.add(name)
        run = brun.block
        local = (self.tick_index - run.start_tick) / self.rate
        out.append(fb.sync(run.character, run.id, brun.behaviour.id, name, local, self.time))

    def _warn_dropped(
        self, char: Character, brun: BehaviourRun, type_: str, text: str, out: list[Feedback]
    ) -> None:
        run = brun.block
        ident = f"{run.id}:{brun.behaviour.id}"
        out.append(fb.warning(char.name, type_, ident, f"{text}; behaviour dropped", run.id))

    # ----- behaviours ---------------------------------------------------------------------

    def _gaze_start(self, char: Character, brun: BehaviourRun, out: list[Feedback]) -> bool:
        spec = brun.behaviour.gaze
        group, row = char.group, char.row
        slot = char.handles.get(spec.handle) if spec.handle else None
        target = None
        if spec.target is not None:
            target, problem = self._resolve_target(spec.target)
            if target is None:
                self._warn_dropped(char, brun, "NO_SUCH_TARGET", problem, out)
                return False
        elif slot is None:
            problem = f"gaze {brun.behaviour.id} has no target"
            if spec.handle:
                problem += f" and handle {spec.handle!r} names no running gaze of {char.name}"
            self._warn_dropped(char, brun, "NO_SUCH_TARGET", problem, out)
            return False
        try:
            params = retarget_params(slot.params, spec) if slot else gaze_params(spec)
        except ValueError as err:
            self._warn_dropped(char, brun, "CANNOT_CREATE_BEHAVIOR", str(err), out)
            return False
        if slot is not None:
            group.rig.update(row, slot.layer, params)
            if spec.fade_in:
                group.rig.fade(row, slot.layer, to=1.0, seconds=spec.fade_in)
            elif spec.fade_out:
                group.rig.fade(row, slot.layer, to=0.0, seconds=spec.fade_out)
            if slot.owner is not None:
                slot.owner.layer = None
            if slot.rest:
                slot.rest = spec.permanent
            slot.params = params
        else:
            layer = self._free_layer(char)
            if layer is None:
                text = (
                    f"{char.name} already runs max_controllers={self.max_controllers} gaze "
                    "controllers"
                )
                self._warn_dropped(char, brun, "CANNOT_CREATE_BEHAVIOR", text, out)
                return False
            self._order += 1
            group.rig.start(row, layer, params, order=self._order, fade_in=spec.fade_in or 0.0)
            slot = Slot(layer, params, None, handle=spec.handle)
            char.slots[layer] = slot
            if spec.handle:
                char.handles[spec.handle] = slot
        slot.owner = brun
        brun.layer = slot.layer
        if target is not None:
            self._aim(group, row, slot.layer, target)
        group.awaiting[row, slot.layer] = brun.behaviour.kind == "gaze"
        return True

    def _gaze_relax(self, char: Character, brun: BehaviourRun) -> None:
        slot = self._owned_slot(char, brun)
        if slot is None:
            return
        char.group.awaiting[char.row, slot.layer] = False
        spec, sync = brun.behaviour.gaze, brun.behaviour.sync
        if spec.permanent:
            return
        seconds = spec.fade_out or (sync.get("end", 0.0) - sync.get("relax", 0.0))
        if seconds > 0:
            char.group.rig.fade(char.row, slot.layer, to=0.0, seconds=seconds)

    def _finish_behaviour(self, char: Character, brun: BehaviourRun) -> None:
        brun.state = DONE
        if brun.head is not None:
            char.heads.remove(brun.head)
            brun.head = None
        slot = self._owned_slot(char, brun)
        if slot is None:
            return
        char.group.awaiting[char.row, slot.layer] = False
        slot.owner = None
        brun.layer = None
        if brun.behaviour.gaze.permanent:
            slot.rest = True
            for other in [s for s in char.slots.values() if s.rest and s is not slot]:
                if covers(slot.params, other.params):
                    self._stop_slot(char, other)
        else:
            self._stop_slot(char, slot)

    def _interrupt_behaviour(self, char: Character, brun: BehaviourRun, fade: bool) -> None:
        if brun.head is not None:
            char.heads.interrupt(brun.head, self.time)
            self._events.push(
                self.tick_index + math.ceil(HEAD_FADE_S * self.rate),
                RANK_RELEASE,
                "release_head",
                (char, brun.head),
            )
            brun.head = None
        slot = self._owned_slot(char, brun)
        if slot is None:
            return
        char.group.awaiting[char.row, slot.layer] = False
        slot.owner = None
        brun.layer = None
        if not fade:
            self._stop_slot(char, slot)
            return
        slot.releasing = True
        if slot.handle:
            char.handles.pop(slot.handle, None)
        char.group.rig.fade(char.row, slot.layer, to=0.0, seconds=GAZE_INTERRUPT_FADE_S)
        self._events.push(
            self.tick_index + math.ceil(GAZE_INTERRUPT_FADE_S * self.rate),
            RANK_RELEASE,
            "release_slot",
            (char, slot),
        )

    def _on_release_slot(self, char: Character, slot: Slot) -> None:
        if self._chars.get(char.name) is char and char.slots.get(slot.layer) is slot:
            self._stop_slot(char, slot)

    def _head_start(self, char: Character, brun: BehaviourRun) -> None:
        spec, sync = brun.behaviour.head, brun.behaviour.sync
        t0 = brun.block.start_tick / self.rate
        start = t0 + sync.get("start", 0.0)
        end = t0 + sync.get("end", sync.get("start", 0.0))
        stroke = t0 + sync.get("stroke", (sync.get("start", 0.0) + sync.get("end", 0.0)) / 2)
        brun.head = char.heads.start(
            char.row, spec.lexeme, start, end, stroke, spec.repetition, spec.amount
        )

    # ----- slots and targets --------------------------------------------------------------

    def _owned_slot(self, char: Character, brun: BehaviourRun) -> Slot | None:
        slot = char.slots.get(brun.layer) if brun.layer is not None else None
        return slot if slot is not None and slot.owner is brun else None

    def _free_layer(self, char: Character) -> int | None:
        for layer in range(self.max_controllers):
            if layer not in char.slots:
                return layer
        releasing = [s for s in char.slots.values() if s.releasing]
        if releasing:
            self._stop_slot(char, releasing[0])
            return releasing[0].layer
        return None

    def _stop_slot(self, char: Character, slot: Slot) -> None:
        char.group.rig.stop(char.row, slot.layer)
        char.group.kind[char.row, slot.layer] = targets.NONE
        char.group.awaiting[char.row, slot.layer] = False
        del char.slots[slot.layer]
        if slot.handle and char.handles.get(slot.handle) is slot:
            del char.handles[slot.handle]

    def _resolve_target(self, spec: object) -> tuple[tuple | None, str]:
        """(kind, point, source, row, joint_a, joint_b) of a BML target, or (None, problem)."""
        if spec.position is not None:
            point = np.asarray(spec.position, dtype=float)
            if point.shape != (3,) or not np.all(np.isfinite(point)):
                return None, f"target position {spec.position!r} is not 3 finite numbers"
            return (targets.POINT, point, 0, 0, 0, 0), ""
        name, joint = spec.name, spec.joint
        char = self._chars.get(name) if name is not None else None
        if char is not None:
            skel = char.group.skeleton
            if joint is None:
                left, right = skel.eyes
                return (targets.REFERENCE, None, char.group.source, char.row, left, right), ""
            try:
                index = skel.index(joint)
            except SkeletonError:
                return None, f"character {name!r} has no joint {joint!r}"
            return (targets.REFERENCE, None, char.group.source, char.row, index, index), ""
        for pawn in (name, f"{name}:{joint}" if joint else None):
            if pawn is not None and pawn in self._pawns.rows:
                row = self._pawns.rows[pawn]
                return (targets.REFERENCE, None, targets.PAWN_SOURCE, row, 0, 0), ""
        shown = f"{name}:{joint}" if joint else name
        known = sorted(self._chars) + sorted(self._pawns.rows)
        return None, f"no character or pawn named {shown!r}; known: {', '.join(known) or 'none'}"

    def _aim(self, group: RigGroup, row: int, layer: int, target: tuple) -> None:
        kind, point, source, ref_row, a, b = target
        group.kind[row, layer] = kind
        if point is not None:
            group.point[row, layer] = point
        group.ref_source[row, layer] = source
        group.ref_row[row, layer] = ref_row
        group.ref_a[row, layer] = a
        group.ref_b[row, layer] = b

    def _joint_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(table (T, 3), offsets (S,), widths (S,)) of pawns then every rig's joints."""
        parts = [self._pawns.positions] + [g.world_pos.reshape(-1, 3) for g in self._groups]
        sizes = np.array([self._pawns.capacity] + [g.capacity for g in self._groups])
        widths = np.array([1] + [g.joints for g in self._groups], dtype=np.int64)
        return np.concatenate(parts), targets.table_layout(sizes, widths), widths

    def _freeze_references(self, source: int, row: int) -> None:
        """Turn every target referencing (source, row) into a fixed point where it is now."""
        table, offsets, widths = self._joint_table()
        for group in self._groups:
            hit = (
                (group.kind == targets.REFERENCE)
                & (group.ref_source == source)
                & (group.ref_row == row)
            )
            if hit.any():
                points = targets.gather_points(
                    table,
                    offsets,
                    widths,
                    group.ref_source[hit],
                    group.ref_row[hit],
                    group.ref_a[hit],
                    group.ref_b[hit],
                )
                group.point[hit] = points
                group.kind[hit] = targets.POINT

    def _step_rigs(self) -> None:
        table, offsets, widths = self._joint_table()
        dt = 1.0 / self.rate
        for group, heads in zip(self._groups, self._heads, strict=True):
            if group.members == 0:
                continue
            referenced = targets.gather_points(
                table, offsets, widths, group.ref_source, group.ref_row, group.ref_a, group.ref_b
            )
            aims, is_direction = targets.resolve(group.kind, group.point, referenced)
            additive = heads.additive(self.time, group.capacity, group.neck_chain, group.joints)
            group.step(dt, aims, is_direction, additive)

    def _report_acquired(self, out: list[Feedback]) -> None:
        for group in self._groups:
            if not group.awaiting.any():
                continue
            acquired = np.asarray(group.rig.acquired, dtype=bool)
            for row, layer in np.argwhere(group.awaiting & acquired):
                group.awaiting[row, layer] = False
                char = self._by_row[(group.source, int(row))]
                slot = char.slots.get(int(layer))
                if slot is not None and slot.owner is not None:
                    self._report(slot.owner, "ready", out)

    # ----- helpers --------------------------------------------------------------------------

    def _character(self, name: str) -> Character:
        char = self._chars.get(name)
        if char is None:
            raise self._unknown(name)
        return char

    def _unknown(self, name: object) -> WorldError:
        known = ", ".join(self._chars) or "none"
        return WorldError("unknown_character", f"no character named {name!r}; characters: {known}")

    def _skeleton_of(self, skeleton: object) -> tuple[Skeleton, str]:
        if isinstance(skeleton, Skeleton):
            return skeleton, "custom"
        if isinstance(skeleton, str):
            if skeleton not in self._presets:
                try:
                    self._presets[skeleton] = preset(skeleton)
                except SkeletonError as err:
                    raise WorldError("bad_skeleton", str(err)) from None
            return self._presets[skeleton], skeleton
        if isinstance(skeleton, dict):
            try:
                return Skeleton.from_json(skeleton), "custom"
            except (SkeletonError, ValueError, TypeError, KeyError) as err:
                raise WorldError("bad_skeleton", f"bad skeleton JSON: {err}") from None
        raise WorldError(
            "bad_skeleton",
            f"a skeleton is a preset name, skeleton JSON or a Skeleton, "
            f"got {type(skeleton).__name__}",
        )

    def _group_for(self, skeleton: Skeleton) -> RigGroup:
        key = json.dumps(skeleton.to_json(), sort_keys=True)
        group = self._group_of_key.get(key)
        if group is None:
            group = RigGroup(len(self._groups) + 1, skeleton, self.max_controllers)
            self._groups.append(group)
            self._heads.append(HeadMovements())
            self._group_of_key[key] = group
        return group


def _check_name(name: object, what: str) -> None:
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_NAME:
        raise WorldError(
            "bad_value",
            f"a {what} name is a non-empty string of at most {MAX_NAME} characters, got {name!r}",
        )
    if ":" in name or any(c.isspace() for c in name):
        raise WorldError(
            "bad_value",
            f"a {what} name cannot hold ':' or spaces (BML targets are name or name:joint), "
            f"got {name!r}",
        )


def _vector(value: object, n: int, what: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise WorldError("bad_value", f"{what} must be {n} numbers, got {value!r}") from None
    if array.shape != (n,):
        raise WorldError("bad_value", f"{what} must be {n} numbers, got {value!r}")
    if not np.all(np.isfinite(array)):
        raise WorldError("bad_value", f"{what} must be finite numbers, got {value!r}")
    return array


def _rotation(value: object, what: str) -> np.ndarray:
    q = _vector(value, 4, f"{what} (a quaternion [x, y, z, w])")
    norm = float(np.linalg.norm(q))
    if norm < 1e-6:
        raise WorldError("bad_value", f"{what} must be a unit quaternion [x,y,z,w], got {value!r}")
    return q / norm
