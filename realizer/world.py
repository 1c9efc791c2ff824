"""The world: characters, pawns, their BML blocks and layered gaze controllers.

No sockets, no asyncio, no clock: `tick()` advances simulation time by 1/rate s. A tick
admits the blocks submitted since the last one (MERGE and REPLACE start now, APPEND after
everything the character has planned), pops the events that fell due (sync points, block ends,
slot releases), resolves every gaze target from the joint table (one gather per rig), steps each rig
(one per distinct skeleton) once for all its characters, then reports the gazes that acquired
their targets. Feedback comes back from the call that caused it, in order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from bml.errors import BMLError
from bml.parser import MAX_BML_BYTES, parse_block
from bml.plan import Block, TargetSpec
from bml.timing import SPEECH_RATE_WPM
from gaze import profiles, quat
from gaze.skeleton import Skeleton, SkeletonError, preset

from . import feedback as fb
from . import targets
from .avatar import Avatar, is_avatar
from .behaviours import Behaviours
from .blocks import BlockRun, EventQueue
from .characters import Character
from .director import Director
from .errors import WorldError
from .feedback import Feedback
from .limits import Limits, check_skeleton, check_skeleton_json, refused
from .pawns import PawnTable
from .remote import MAX_CACHED_KEYS, RemoteTable, hashable
from .rigs import RigGroup
from .saccades import seed_of
from .snapshot import Snapshot

__all__ = ["Feedback", "Limits", "Snapshot", "World", "WorldError"]

MAX_NAME = 200
# Positions beyond this (meters) are refused: far enough for any scene, near enough that
# sums of joint offsets and targets stay finite.
MAX_COORDINATE = 1e6
# Beyond this many row ranges (characters removed and re-added out of row order) a snapshot
# gathers by index instead of concatenating slices.
MAX_SNAPSHOT_RUNS = 8


class World:
    """Characters and pawns stepped at a fixed rate; see the module docstring."""

    def __init__(
        self,
        *,
        rate: float = 60.0,
        max_characters: int = 1000,
        max_controllers: int = 8,
        speech_rate_wpm: float = SPEECH_RATE_WPM,
        profile: str = profiles.DEFAULT_PROFILE,
        limits: Limits | None = None,
    ) -> None:
        if not (is_finite_number(rate) and rate > 0):
            raise WorldError("bad_value", f"rate must be a finite tick rate > 0 Hz, got {rate!r}")
        sizes = {"max_characters": max_characters, "max_controllers": max_controllers}
        for label, value in sizes.items():
            if isinstance(value, bool) or not (isinstance(value, int) and value >= 1):
                raise WorldError("bad_value", f"{label} must be an integer >= 1, got {value!r}")
        if not (is_finite_number(speech_rate_wpm) and speech_rate_wpm > 0):
            raise WorldError(
                "bad_value", f"speech_rate_wpm must be > 0 words/minute, got {speech_rate_wpm!r}"
            )
        self.profile = _profile(profile)
        self.rate = float(rate)
        self.max_characters = max_characters
        self.max_controllers = max_controllers
        self.limits = Limits() if limits is None else limits
        self.speech_rate_wpm = float(speech_rate_wpm)
        self.tick_index = 0
        self._groups: list[RigGroup] = []
        self._group_of_key: dict[tuple | str, RigGroup] = {}
        self._presets: dict[str, Skeleton] = {}
        self._chars: dict[str, Character] = {}
        self._by_row: dict[tuple[int, int], Character] = {}
        # Characters in creation order with their rig sources and rows, for snapshots.
        self._order_cache: tuple | None = None
        self._pawns = PawnTable()
        self._remote = RemoteTable()
        # Bumped when characters come or go: rows are reused, so parsed point keys go stale.
        self._roster = 0
        self._point_keys: dict[tuple, tuple[int, tuple[np.ndarray, ...]]] = {}
        self._submitted: list[BlockRun] = []
        events = EventQueue()
        behaviours = Behaviours(
            events, self.rate, max_controllers, self._resolve_target, self._point_of
        )
        self._director = Director(self.rate, events, behaviours)

    @property
    def time(self) -> float:
        """Simulation time (s) of the last tick."""
        return self.tick_index / self.rate

    @property
    def characters(self) -> tuple[str, ...]:
        """Names of the characters, in creation order."""
        return tuple(self._chars)

    @property
    def pawns(self) -> tuple[str, ...]:
        """Names of the pawns."""
        return tuple(self._pawns.rows)

    # ----- characters and pawns -------------------------------------------------------

    def add_character(
        self,
        name: str,
        skeleton: str | dict | Skeleton = "smartbody",
        position: Sequence[float] = (0.0, 0.0, 0.0),
        rotation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        profile: str | None = None,
    ) -> None:
        """Create character `name` with a skeleton (preset name, skeleton JSON or Skeleton) at a
        root position (meters) and rotation [x, y, z, w], moving by the motion `profile`
        (gaze.profiles; None: the world's). WorldError: duplicate_character, bad_skeleton,
        bad_value, limit."""
        _check_name(name, "character")
        if name in self._chars:
            raise WorldError("duplicate_character", f"a character named {name!r} already exists")
        if name in self._pawns.rows:
            raise WorldError(
                "duplicate_character", f"{name!r} is a pawn; a character needs a name of its own"
            )
        self._refuse_remote(name, "character")
        if len(self._chars) >= self.max_characters:
            raise WorldError(
                "limit", f"the world holds max_characters={self.max_characters} characters already"
            )
        pos = _position(position, f"position of {name}")
        rot = _rotation(rotation, f"rotation of {name}")
        motion = self.profile if profile is None else _profile(profile)
        skel, label, avatar = self._skeleton_of(skeleton)
        check_skeleton(skel, self.limits)
        group = self._group_for(skel, avatar)
        row = group.add(pos, rot)
        # The human profile blinks on its own and with its gaze shifts; smartbody-2009 only
        # when a block asks. The blinks' random stream is fixed by the name.
        group.face.add(row, seed_of("face", name), motion == profiles.HUMAN, self.time)
        char = Character(name, group, row, label, motion)
        self._chars[name] = char
        self._by_row[(group.source, row)] = char
        self._order_cache = None
        self._roster += 1

    def remove_character(self, name: str) -> list[Feedback]:
        """Remove a character; its blocks end (interrupted) and gazes at it keep the last point."""
        char = self._character(name)
        submitted = [r for r in self._submitted if r.character == name]
        self._submitted = [r for r in self._submitted if r.character != name]
        out: list[Feedback] = []
        self._end_blocks(char, submitted, out, fade=False)
        del self._chars[name]
        del self._by_row[(char.group.source, char.row)]
        self._order_cache = None
        self._roster += 1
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
            char.group.root_pos[char.row] = _position(position, f"position of {name}")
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
        self._refuse_remote(name, "pawn")
        pos = _position(position, f"position of pawn {name}")
        rot = _rotation(rotation, f"rotation of pawn {name}")
        pawns = len(self._pawns.rows)
        if name not in self._pawns.rows and pawns >= self.limits.pawns:
            raise refused("pawns in the world", pawns + 1, "max_pawns", self.limits.pawns)
        self._pawns.set(name, pos, rot)

    def remove_pawn(self, name: str) -> None:
        """Remove a pawn; gazes at it keep looking at where it was."""
        if name not in self._pawns.rows:
            raise WorldError(
                "unknown_pawn",
                f"no pawn named {name!r}; pawns: {_listing(sorted(self._pawns.rows))}",
            )
        row = self._pawns.rows[name]
        self._freeze_references(targets.PAWN_SOURCE, row)
        self._pawns.remove(name)

    # ----- characters other nodes own (realizer.remote) ------------------------------

    def declare_remote(self, name: str, joints: Sequence[str], position: Sequence[float]) -> None:
        """Make `name`, a character another node owns, a gaze target here: `"name"` its mid-eye
        point, `"name:joint"` one of `joints` (its joint names). Every point is at `position`
        (3,) meters until update_remote says otherwise. It is not one of `characters` or
        `pawns`, nor in `scene()`; at most max_characters of them, counted apart from the
        local ones. WorldError: duplicate_character (a local character, a pawn or a remote
        already declared by that name), bad_value, limit."""
        _check_name(name, "character")
        if name in self._chars or name in self._pawns.rows or name in self._remote.characters:
            what = "character" if name in self._chars else "pawn"
            what = "remote character" if name in self._remote.characters else what
            raise WorldError(
                "duplicate_character",
                f"{name!r} is a {what} already; a remote character needs a name of its own",
            )
        declared = len(self._remote.characters)
        if declared >= self.max_characters:
            raise refused("remote characters", declared + 1, "max_characters", self.max_characters)
        pos = _position(position, f"position of remote {name}")
        self._remote.declare(name, joints, pos, self.limits.joints)

    def forget_remote(self, name: str) -> None:
        """Forget remote character `name`; gazes at it keep looking where it was last."""
        remote = self._remote.characters.get(name)
        if remote is None:
            known = _listing(sorted(self._remote.characters))
            raise WorldError(
                "unknown_character",
                f"no remote character named {name!r}; remote characters: {known}",
            )
        self._freeze_references(targets.REMOTE_SOURCE, remote.first)
        self._remote.forget(name)

    def remote_wanted(self) -> frozenset[str]:
        """The remote keys (`"Bob"`, `"Bob:head"`) that gaze slots aim at now: the points to
        ask their owners for before the next tick. One vectorized match per rig group; the
        set is built again only when the rows it names change. A target a relaxing slot holds
        to go back to (a handle may resume it) is not in it until it is aimed at again, so
        that gaze's first tick back uses the point last received."""
        if not self._remote.characters:
            return frozenset()
        rows = [np.zeros(0, dtype=np.int64)]
        for g in self._groups:
            if g.members:
                hit = (g.kind == targets.REFERENCE) & (g.ref_source == targets.REMOTE_SOURCE)
                rows.append(g.ref_row[hit] + g.ref_a[hit])
        return self._remote.wanted(np.concatenate(rows))

    def update_remote(self, keys: Sequence[str], positions: np.ndarray) -> None:
        """Set the latest world positions `(K, 3)` meters of remote keys (`"Bob"`,
        `"Bob:head"`). Keys naming no declared remote point are ignored, and so are rows that
        are not finite or lie beyond ±MAX_COORDINATE m: the engine never sees them. Keys are
        parsed once per key list until remotes come or go. WorldError bad_value: positions not
        a (K, 3) array of numbers for K keys."""
        if isinstance(keys, str) or not isinstance(keys, Sequence):
            raise WorldError("bad_value", f"keys are a list of strings, got {keys!r}")
        try:
            array = np.asarray(positions, dtype=float)
        except (TypeError, ValueError):
            array = None
        if array is None or array.shape != (len(keys), 3):
            shape = None if array is None else array.shape
            raise WorldError(
                "bad_value",
                f"positions for {len(keys)} keys are a ({len(keys)}, 3) array of numbers, "
                f"got shape {shape}",
            )
        self._remote.update(keys, array, MAX_COORDINATE)

    def points(self, keys: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """World positions `(K, 3)` after the last tick of local characters' points by key,
        `"Name"` for its mid-eye point and `"Name:joint"` for a joint (the points gazes at
        those targets aim at), and `found` `(K,)` bool. A key naming no local character or
        joint has found False and a row of zeros, never nan: send other nodes only the found
        rows. Keys are parsed once per key list until characters come or go; the points are
        one gather over the joint table."""
        if isinstance(keys, str) or not isinstance(keys, Sequence):
            raise WorldError("bad_value", f"keys are a list of strings, got {keys!r}")
        source, row, a, b, found = self._parse_points(keys)
        zeros = np.zeros(len(source), dtype=np.int64)
        out = self._joint_table().points(source, row, a, b, zeros, np.zeros((len(source), 3)))
        out[~found] = 0.0
        return out, found

    def _parse_points(self, keys: Sequence[str]) -> tuple[np.ndarray, ...]:
        """The references (source, row, joint a, joint b) `(K,)` of local point keys and
        which of them name one; a key that names none refers to pawn row 0 (always there)."""
        key = hashable(keys)
        cached = self._point_keys.get(key)
        if cached is not None and cached[0] == self._roster:
            return cached[1]
        refs = np.zeros((4, len(key)), dtype=np.int64)
        found = np.zeros(len(key), dtype=bool)
        for i, k in enumerate(key):
            name, sep, joint = k.partition(":") if isinstance(k, str) else ("", "", "")
            char = self._chars.get(name)
            if char is None:
                continue
            skel = char.group.skeleton
            if sep:
                try:
                    left = right = skel.index(joint)
                except SkeletonError:
                    continue
            else:
                left, right = skel.eyes
            refs[:, i] = (char.group.source, char.row, left, right)
            found[i] = True
        parsed = (*refs, found)
        if len(self._point_keys) >= MAX_CACHED_KEYS:
            self._point_keys.clear()
        self._point_keys[key] = (self._roster, parsed)
        return parsed

    def _refuse_remote(self, name: str, what: str) -> None:
        if name in self._remote.characters:
            raise WorldError(
                "duplicate_character",
                f"{name!r} is a remote character; a {what} needs a name of its own",
            )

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
        avatar = char.group.avatar
        if avatar is not None:  # given as the avatar bones' own local rotations
            named = np.flatnonzero(np.isin(avatar.retarget.joints, [skel.index(j) for j in joints]))
            at = avatar.retarget.joints[named]
            pose[at] = avatar.retarget.invert(pose[None, at], named)[0]
        char.group.base[char.row] = pose

    def skeleton(self, name: str) -> Skeleton:
        """The skeleton of a character (for an avatar: the gaze chain the engine drives)."""
        return self._character(name).group.skeleton

    def state_of(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One character's root position (3,), rotation (4,), the engine's local joint
        rotations (J, 4) of `skeleton(name)` and its face channels (K,), after the last tick."""
        char = self._character(name)
        g, row = char.group, char.row
        return g.root_pos[row], g.root_rot[row], g.pose[row], g.face.channels[row]

    def avatar(self, name: str) -> Avatar | None:
        """The avatar of a character created with an avatar skeleton, else None."""
        return self._character(name).group.avatar

    def profile_of(self, name: str) -> str:
        """The motion profile of a character (gaze.profiles)."""
        return self._character(name).profile

    def scene(self) -> dict:
        """Characters (name, skeleton, profile, position, rotation) and pawns (name, position,
        rotation)."""
        chars = [self.scene_character(name) for name in self._chars]
        pawns = [self.scene_pawn(name) for name in self._pawns.rows]
        return {"characters": chars, "pawns": pawns}

    def scene_character(self, name: str) -> dict:
        """One character's entry of `scene()` (a KeyError for an unknown name)."""
        c = self._chars[name]
        return {
            "name": c.name,
            "skeleton": c.skeleton_name,
            "profile": c.profile,
            "position": c.group.root_pos[c.row].tolist(),
            "rotation": c.group.root_rot[c.row].tolist(),
        }

    def scene_pawn(self, name: str) -> dict:
        """One pawn's entry of `scene()` (a KeyError for an unknown name)."""
        r = self._pawns.rows[name]
        return {
            "name": name,
            "position": self._pawns.positions[r].tolist(),
            "rotation": self._pawns.rotations[r].tolist(),
        }

    # ----- BML --------------------------------------------------------------------------

    def submit_bml(
        self, text: str, character: str | None = None, *, fallback: str | None = None
    ) -> list[Feedback]:
        """Parse a BML block now and queue it for the next tick by its composition.

        Returns the immediate feedback: the block's warnings, or a warningFeedback when the
        document cannot run at all (`reject`). The character is `character`, else the block's
        characterId, else `fallback`; WorldError (unknown_character) if none names a known
        character, (bad_bml) if the document cannot be parsed and names no known character.
        """
        if character is not None and character not in self._chars:
            raise self._unknown(character)
        try:
            block = self.parse_bml(text)
        except BMLError as err:
            return self.reject(err, character or fallback)
        return self.submit_block(block, character or block.character or fallback)

    def parse_bml(self, text: str | bytes, *, max_bytes: int = MAX_BML_BYTES) -> Block:
        """Parse and schedule a BML document of at most `max_bytes` at this world's speaking
        rate (nothing is queued); BMLError if it cannot run at all."""
        return parse_block(
            text,
            speech_rate_wpm=self.speech_rate_wpm,
            max_bytes=max_bytes,
            max_behaviours=self.limits.behaviours,
        )

    def reject(self, err: BMLError, character: str | None) -> list[Feedback]:
        """The feedback for a document that cannot run at all: one warningFeedback with
        status "rejected" to `character`; WorldError (bad_bml) when no character is named,
        (unknown_character) when it is not known."""
        if character is None:
            raise WorldError("bad_bml", f"{err.type}: {err.message}")
        if character not in self._chars:
            raise self._unknown(character)
        where = err.block_id or "bml"
        return [fb.warning(character, err.type, where, err.message, err.block_id, "rejected")]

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
        char = self._chars[name]
        if len(block.behaviours) > self.limits.behaviours:
            raise refused(
                f"behaviours in block {block.id!r}",
                len(block.behaviours),
                "max_behaviours",
                self.limits.behaviours,
            )
        out = [fb.warning(name, w.type, w.id, w.text, block.id) for w in block.warnings]
        if block.id in char.block_ids:
            text_ = f"block {block.id!r} is already pending or running for {name}; block ignored"
            out.append(fb.warning(name, "PARSING_FAILURE", block.id, text_, block.id, "rejected"))
            return out
        if len(char.block_ids) >= self.limits.blocks:
            raise refused(
                f"blocks pending or running for {name} with {block.id!r}",
                len(char.block_ids) + 1,
                "max_blocks",
                self.limits.blocks,
            )
        char.block_ids.add(block.id)
        self._submitted.append(BlockRun(block, name))
        return out

    def tick(self) -> list[Feedback]:
        """Advance one tick of 1/rate s; the feedback of this tick, in order."""
        self.tick_index += 1
        out: list[Feedback] = []
        submitted, self._submitted = self._submitted, []
        for run in submitted:
            self._director.admit(self._chars[run.character], run, self.tick_index, out)
        self._director.run_due(self.tick_index, self._chars, out)
        self._step_rigs()
        self._report_acquired(out)
        return out

    def shutdown(self) -> list[Feedback]:
        """End (interrupted) everything pending or running; the end feedback, character by
        character in creation order, each one's blocks in the order they were planned."""
        submitted: dict[str, list[BlockRun]] = {}
        for r in self._submitted:
            submitted.setdefault(r.character, []).append(r)
        self._submitted = []
        out: list[Feedback] = []
        for char in self._chars.values():
            self._end_blocks(char, submitted.get(char.name, []), out, fade=True)
        return out

    def _end_blocks(
        self, char: Character, submitted: list[BlockRun], out: list[Feedback], *, fade: bool
    ) -> None:
        """End (interrupted) the blocks of `char`, admitted ones then `submitted` (its blocks
        not admitted yet, taken out of the queue by the caller).

        That is the order they were planned: a character's blocks are kept in admission order
        (a running block before the APPEND blocks queued behind it) and the next tick would
        admit the submitted ones after them, in their order. Their clients hear the ends so.
        """
        for run in list(char.blocks):
            self._director.interrupt(char, run, self.tick_index, out, fade=fade)
        for r in submitted:
            char.block_ids.discard(r.id)
            out.append(fb.block_end(r.character, r.id, self.time, "interrupted"))

    def snapshot(self) -> Snapshot:
        """The state after the last tick, for streaming."""
        if self._order_cache is None:
            self._order_cache = self._snapshot_order()
        names, joint_names, rows, joint_rows, starts, runs = self._order_cache
        if not self._groups:
            return Snapshot(
                self.tick_index,
                self.time,
                names,
                np.zeros((0, 3)),
                quat.identity((0,)),
                np.zeros((0, 4)),
                starts,
                joint_names,
            )
        if runs is not None:
            # Characters in creation order fill a few row ranges (usually one group's first
            # rows): slices concatenated, instead of a concatenation then a gather.
            positions = np.concatenate([g.root_pos[a:b] for g, a, b in runs])
            rotations = np.concatenate([g.root_rot[a:b] for g, a, b in runs])
            stacked = np.concatenate([g.frame_pose[a:b].reshape(-1, 4) for g, a, b in runs])
            channels = np.concatenate([g.face.channels[a:b] for g, a, b in runs])
        else:
            # One gather per array over all rig groups: no loop over characters.
            positions = np.concatenate([g.root_pos for g in self._groups])[rows]
            rotations = np.concatenate([g.root_rot for g in self._groups])[rows]
            stacked = np.concatenate([g.frame_pose.reshape(-1, 4) for g in self._groups])[
                joint_rows
            ]
            channels = np.concatenate([g.face.channels for g in self._groups])[rows]
        return Snapshot(
            self.tick_index,
            self.time,
            names,
            positions,
            rotations,
            stacked,
            starts,
            joint_names,
            channels,
        )

    def _snapshot_order(self) -> tuple:
        """Names, joint names and the gather indices of a snapshot, rebuilt only when
        characters come or go: rows into the groups' stacked root arrays, rows into their
        stacked `(C_g * J_g, 4)` poses, each character's start in the result, and the same
        order as at most `MAX_SNAPSHOT_RUNS` (group, first row, end row) ranges, or None."""
        chars = list(self._chars.values())
        runs: list[tuple[RigGroup, int, int]] = []
        for c in chars:
            if runs and runs[-1][0] is c.group and runs[-1][2] == c.row:
                runs[-1] = (c.group, runs[-1][1], c.row + 1)
            else:
                runs.append((c.group, c.row, c.row + 1))
        row_base, joint_base, r, j = {}, {}, 0, 0
        for group in self._groups:
            row_base[group.source], joint_base[group.source] = r, j
            r += group.root_pos.shape[0]
            j += group.pose.shape[0] * group.frame_joints
        rows = np.array([row_base[c.group.source] + c.row for c in chars], dtype=np.intp)
        joint_rows = [
            joint_base[c.group.source]
            + c.row * c.group.frame_joints
            + np.arange(c.group.frame_joints)
            for c in chars
        ]
        counts = [c.group.frame_joints for c in chars]
        return (
            tuple(c.name for c in chars),
            tuple(c.group.frame_names for c in chars),
            rows,
            np.concatenate(joint_rows) if joint_rows else np.zeros(0, dtype=np.intp),
            np.concatenate(([0], np.cumsum(counts, dtype=np.intp))).astype(np.intp),
            runs if 0 < len(runs) <= MAX_SNAPSHOT_RUNS else None,
        )

    # ----- targets and stepping -----------------------------------------------------------

    def _resolve_target(self, spec: TargetSpec) -> tuple[targets.Target | None, str]:
        """(the slot target of a BML target, ""), or (None, what is wrong with it)."""
        local = None
        if spec.offset is not None:
            local = np.asarray(spec.offset, dtype=float)
            if not np.all(np.abs(local) <= MAX_COORDINATE):
                return None, (
                    f"target offset {spec.offset!r} is not 3 numbers within ±{MAX_COORDINATE:g} m"
                )
        if spec.position is not None:
            point = np.asarray(spec.position, dtype=float)
            if point.shape != (3,) or not np.all(np.abs(point) <= MAX_COORDINATE):
                return None, (
                    f"target position {spec.position!r} is not 3 numbers within "
                    f"±{MAX_COORDINATE:g} m"
                )
            if local is not None:
                return None, (
                    "a target offset is in the frame of a named target; a world position "
                    "has none (add the offset to the position instead)"
                )
            return targets.Target(targets.POINT, point, 0, 0, 0, 0), ""
        name, joint = spec.name, spec.joint
        char = self._chars.get(name) if name is not None else None
        if char is not None:
            skel = char.group.skeleton
            source, row = char.group.source, char.row
            if joint is None:
                left, right = skel.eyes
                # The mid-eye point's frame is the head the eyes sit in, not an eye: an offset
                # then stays put while the target character looks about.
                head = int(skel.parents[left])
                return targets.Target(
                    targets.REFERENCE, None, source, row, left, right, head, local
                ), ""
            try:
                index = skel.index(joint)
            except SkeletonError:
                return None, f"character {name!r} has no joint {joint!r}"
            return targets.Target(
                targets.REFERENCE, None, source, row, index, index, index, local
            ), ""
        if name in self._pawns.rows:
            if joint is not None:
                return None, (
                    f"pawn {name!r} has no joints, so it has no joint {joint!r}; "
                    f"a pawn is a target by its name alone ({name!r})"
                )
            row = self._pawns.rows[name]
            return targets.Target(
                targets.REFERENCE, None, targets.PAWN_SOURCE, row, 0, 0, 0, local
            ), ""
        if name in self._remote.characters:
            return self._remote.target(name, joint, local)
        known = _listing(
            sorted(self._chars) + sorted(self._remote.characters) + sorted(self._pawns.rows)
        )
        return None, f"no character or pawn named {spec.text!r}; known: {known}"

    def _point_of(self, target: targets.Target) -> np.ndarray:
        """The world point a slot target stands for now (one target: no joint table)."""
        if target.kind != targets.REFERENCE:
            return np.asarray(target.point, dtype=float)
        if target.source == targets.PAWN_SOURCE:
            positions = self._pawns.positions[target.row : target.row + 1]
            rotations = self._pawns.rotations[target.row : target.row + 1]
        elif target.source == targets.REMOTE_SOURCE:  # the character's rows from its first
            positions = self._remote.positions[target.row :]
            rotations = self._remote.rotations[target.row :]
        else:
            group = self._groups[target.source - targets.FIRST_RIG_SOURCE]
            positions, rotations = group.world_pos[target.row], group.rig.world_rot[target.row]
        a, b = positions[target.joint_a], positions[target.joint_b]
        point = a + 0.5 * (b - a)
        if target.local is not None and np.any(target.local):
            point = point + quat.rotate(rotations[target.frame].astype(float), target.local)
        return point

    def _joint_table(self) -> targets.JointTable:
        """The world transforms of pawns, then of remote points, then of every rig's joints."""
        groups, remote = self._groups, self._remote
        positions = np.concatenate(
            [self._pawns.positions, remote.positions] + [g.world_pos.reshape(-1, 3) for g in groups]
        )
        sizes = np.array([self._pawns.capacity, remote.capacity] + [g.capacity for g in groups])
        widths = np.array([1, 1] + [g.joints for g in groups], dtype=np.int64)

        def rotations() -> np.ndarray:
            parts = [g.rig.world_rot.reshape(-1, 4).astype(float) for g in groups]
            return np.concatenate([self._pawns.rotations, remote.rotations, *parts])

        return targets.JointTable(positions, sizes, widths, rotations)

    def _freeze_references(self, source: int, row: int) -> None:
        """Turn every target referencing (source, row) into a fixed point where it is now,
        those of the slots and those the relaxing slots will go back to."""
        table = self._joint_table()
        for group in self._groups:
            hit = (
                (group.kind == targets.REFERENCE)
                & (group.ref_source == source)
                & (group.ref_row == row)
            )
            if hit.any():
                group.point[hit] = table.points(*(r[hit] for r in group.target_refs))
                group.kind[hit] = targets.POINT
        for slot in (s for c in self._chars.values() for s in c.slots.values()):
            held = slot.resume
            if held is None or held.kind != targets.REFERENCE:
                continue
            if (held.source, held.row) == (source, row):
                refs = (np.array([i]) for i in (source, row, held.joint_a, held.joint_b))
                point = table.points(*refs, np.array([held.frame]), held.local[None, :])[0]
                slot.resume = held._replace(kind=targets.POINT, point=point)

    def _step_rigs(self) -> None:
        table = self._joint_table()
        dt = 1.0 / self.rate
        for group in self._groups:
            if group.members == 0:
                continue
            aims, is_direction = targets.resolve(table, group.kind, group.point, group.target_refs)
            group.step(dt, self.time, aims, is_direction)

    def _report_acquired(self, out: list[Feedback]) -> None:
        """`ready` for the gazes whose shift is complete: on target, or stopped short of it by
        their joint limits (GazeRig.settled)."""
        for group in self._groups:
            if not quat.some(group.awaiting):
                continue
            done = np.asarray(group.rig.acquired | group.rig.settled, dtype=bool)
            for row, layer in np.argwhere(group.awaiting & done):
                group.awaiting[row, layer] = False
                char = self._by_row[(group.source, int(row))]
                slot = char.slots.get(int(layer))
                if slot is not None and slot.owner is not None:
                    self._director.report(slot.owner, "ready", self.tick_index, out)

    # ----- helpers --------------------------------------------------------------------------

    def _character(self, name: str) -> Character:
        char = self._chars.get(name)
        if char is None:
            raise self._unknown(name)
        return char

    def _unknown(self, name: str) -> WorldError:
        known = _listing(self._chars)
        return WorldError("unknown_character", f"no character named {name!r}; characters: {known}")

    def _skeleton_of(self, skeleton: object) -> tuple[Skeleton, str, Avatar | None]:
        if isinstance(skeleton, Skeleton):
            return skeleton, "custom", None
        if is_avatar(skeleton):
            check_skeleton_json(skeleton, self.limits)
            try:
                avatar = Avatar.from_json(skeleton)
            except SkeletonError as err:
                raise WorldError("bad_skeleton", f"bad avatar skeleton: {err}") from None
            return avatar.engine, "avatar", avatar
        if isinstance(skeleton, str):
            if skeleton not in self._presets:
                try:
                    self._presets[skeleton] = preset(skeleton)
                except SkeletonError as err:
                    raise WorldError("bad_skeleton", str(err)) from None
            return self._presets[skeleton], skeleton, None
        if isinstance(skeleton, dict):
            check_skeleton_json(skeleton, self.limits)
            try:
                return Skeleton.from_json(skeleton), "custom", None
            except (SkeletonError, ValueError, TypeError, KeyError) as err:
                raise WorldError("bad_skeleton", f"bad skeleton JSON: {err}") from None
        raise WorldError(
            "bad_skeleton",
            f"a skeleton is a preset name, skeleton JSON or a Skeleton, "
            f"got {type(skeleton).__name__}",
        )

    def _group_for(self, skeleton: Skeleton, avatar: Avatar | None = None) -> RigGroup:
        key = _identity(skeleton) if avatar is None else avatar.key
        group = self._group_of_key.get(key)
        if group is None:
            live = sum(g.members > 0 for g in self._groups)
            if live >= self.limits.skeletons:
                raise refused(
                    "distinct skeletons of the characters",
                    live + 1,
                    "max_skeletons",
                    self.limits.skeletons,
                )
            source = targets.FIRST_RIG_SOURCE + len(self._groups)
            group = RigGroup(source, skeleton, self.max_controllers, avatar)
            self._groups.append(group)
            self._group_of_key[key] = group
        return group


def _identity(skeleton: Skeleton) -> tuple:
    """What makes two skeletons the same rig's: names, hierarchy, offsets, rest rotations and
    gaze keys (hashable in time linear in the joints, without writing the skeleton out)."""
    return (
        skeleton.names,
        np.ascontiguousarray(skeleton.parents, dtype=np.int64).tobytes(),
        np.ascontiguousarray(skeleton.offsets, dtype=np.float64).tobytes(),
        np.ascontiguousarray(skeleton.rest, dtype=np.float64).tobytes(),
        tuple(sorted((k.name, v) for k, v in skeleton.key_joints.items())),
    )


def _listing(names: object, limit: int = 20) -> str:
    """Names for an error message, the first `limit` of them."""
    names = list(names)
    if not names:
        return "none"
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")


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
    if not name.isprintable():
        raise WorldError(
            "bad_value",
            f"a {what} name is printable text (it is written into XML feedback, which cannot "
            f"hold control characters), got {name!r}",
        )


def is_number(value: object) -> bool:
    """An int or float, not a bool (a Python bool is an int; True is not a rate of 1 Hz)."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def is_finite_number(value: object) -> bool:
    """A number (`is_number`) that is neither nan nor infinite (nor an int beyond float)."""
    if not is_number(value):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int such as 10**400
        return False


def _vector(value: object, n: int, what: str) -> np.ndarray:
    # np.asarray(dtype=float) would take True as 1.0 and "2" as 2.0.
    if isinstance(value, np.ndarray):
        numeric = value.dtype.kind in "iuf"
    else:
        numeric = isinstance(value, Sequence) and all(is_number(v) for v in value)
    if not numeric or np.ndim(value) != 1 or len(value) != n:
        raise WorldError(
            "bad_value", f"{what} must be {n} numbers (not booleans or strings), got {value!r}"
        )
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise WorldError("bad_value", f"{what} must be finite numbers, got {value!r}")
    return array


def _position(value: object, what: str) -> np.ndarray:
    p = _vector(value, 3, what)
    if np.any(np.abs(p) > MAX_COORDINATE):
        raise WorldError(
            "bad_value", f"{what} must be within ±{MAX_COORDINATE:g} m on each axis, got {value!r}"
        )
    return p


def _rotation(value: object, what: str) -> np.ndarray:
    q = _vector(value, 4, f"{what} (a quaternion [x, y, z, w])")
    norm = math.hypot(*q)  # no overflow for components up to 1e308, unlike the squared sum
    if norm < 1e-6:
        raise WorldError("bad_value", f"{what} must be a unit quaternion [x,y,z,w], got {value!r}")
    return q / norm


def _profile(name: object) -> str:
    """A profile name checked against gaze.profiles; WorldError bad_value naming them."""
    try:
        return profiles.profile(name).name
    except ValueError as exc:
        raise WorldError("bad_value", str(exc)) from None
