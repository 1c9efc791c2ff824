"""Face channels through the World: spontaneous blinks (B1), their kinematics in the stream
(B2), gaze-evoked blinks against the rig's shift onsets (B3), the lid's follow of eye pitch
(B4), profiles, faceLexeme and explicit blinks with their sync point feedback, determinism."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from gaze import lids, quat
from realizer import face
from realizer.face import INDEX, Faces
from realizer.saccades import seed_of
from realizer.world import World

RATE = 60
BLINK_L = INDEX["eyeBlinkLeft"]


def _onsets(values: np.ndarray, level: float = 0.5) -> list[int]:
    """Ticks at which blinks begin in a channel's samples: for each upward crossing of
    `level`, the last tick before the rise that led to it."""
    out = []
    above = values > level
    for crossing in np.flatnonzero(above[1:] & ~above[:-1]) + 1:
        j = int(crossing)
        while j > 0 and values[j - 1] < values[j] - 1e-4:
            j -= 1
        out.append(j)
    return out


def test_b1_spontaneous_blinks_are_10_to_32_a_minute_with_log_normal_spread() -> None:
    rows = 40
    faces = Faces(rows)
    for row in range(rows):
        faces.add(row, seed_of("face", f"c{row}"), True, 0.0)
    eyes, no_shift = np.zeros((rows, 2, 2)), np.zeros(rows)
    samples = []
    for k in range(1, 5 * 60 * RATE + 1):
        faces.step(k / RATE, eyes, no_shift)
        samples.append(faces.channels[:, BLINK_L].copy())
    blink = np.array(samples)
    assert np.all((blink >= 0.0) & (blink <= 1.0))
    intervals = []
    for row in range(rows):
        onsets = np.array(_onsets(blink[:, row])) / RATE
        assert 10 <= len(onsets) / 5.0 <= 32
        intervals.extend(np.diff(onsets))
    intervals = np.array(intervals)
    cv = intervals.std() / intervals.mean()
    assert cv > 0.4
    # Log-normal: the logs of the intervals are symmetric about their mean.
    logs = np.log(intervals)
    skew = np.mean((logs - logs.mean()) ** 3) / logs.std() ** 3
    assert abs(skew) < 0.3


def _stream(world: World, ticks: int, name: str, channel: int = BLINK_L) -> np.ndarray:
    row = world.characters.index(name)
    out = []
    for _ in range(ticks):
        world.tick()
        out.append(world.snapshot().channels[row, channel])
    return np.array(out)


def test_human_characters_blink_on_their_own_and_smartbody_2009_ones_do_not() -> None:
    world = World(rate=RATE)
    world.add_character("Brad", "smartbody")
    world.add_character("Old", "smartbody", position=(1.0, 0.0, 0.0), profile="smartbody-2009")
    human, old = [], []
    for _ in range(60 * RATE):
        world.tick()
        channels = world.snapshot().channels
        assert np.all(np.isfinite(channels)) and channels.min() >= 0 and channels.max() <= 1
        human.append(channels[0, BLINK_L])
        old.append(channels[1, BLINK_L])
    assert 10 <= len(_onsets(np.array(human))) <= 32
    assert max(old) == 0.0


def test_b2_a_blink_in_the_stream_lasts_100_to_400_ms_and_closes_faster() -> None:
    world = World(rate=RATE)
    world.add_character("Brad", "smartbody")
    blink = _stream(world, 20 * RATE, "Brad")
    [first, *_] = _onsets(blink)
    shown = blink[first : first + RATE]
    closed = int(np.argmax(shown))
    reopened = closed + int(np.argmax(shown[closed:] < 0.05))
    assert shown.max() > 0.95
    assert 0.1 <= reopened / RATE <= 0.4
    assert closed < reopened - closed  # closing takes fewer ticks than opening


def _eye_point(world: World, name: str) -> np.ndarray:
    group = world._chars[name].group
    row = world._chars[name].row
    return group.world_pos[row, list(group.skeleton.eyes)].mean(axis=0)


NAMES = ("Brad", "Rachel", "Utah", "Mia")


def _shift_run(heading_deg: float, shifts: int, kept: Callable[[float], bool]) -> list[float]:
    """Four characters standing together shift their gaze between two pawns at ±heading_deg
    from their eyes, over and over: the latency (s) from each shift's onset (the rig's
    shift_onset, with its amplitude) to the nearest blink onset in its eyeBlinkLeft stream,
    for the shifts whose amplitude is `kept` (inf when no blink came)."""
    world = World(rate=RATE)
    for name in NAMES:
        world.add_character(name, "smartbody")
    world.tick()
    eye = _eye_point(world, "Brad")
    for sign, pawn in ((1, "L"), (-1, "R")):
        h = np.radians(sign * heading_deg)
        world.set_pawn(pawn, eye + 3.0 * np.array([np.sin(h), 0.0, np.cos(h)]))
    group = world._chars["Brad"].group
    rows = [world._chars[n].row for n in NAMES]
    onsets: list[tuple[int, int, float]] = []
    blink = [group.face.channels[rows, BLINK_L].copy()] * 2  # ticks 0 and 1
    for k in range(shifts):
        for name in NAMES:
            bml = f'<bml id="s{k}"><gazeShift id="g" target="{"LR"[k % 2]}"/></bml>'
            world.submit_bml(bml, name)
        for _ in range(int(1.2 * RATE)):
            world.tick()
            for i, row in enumerate(rows):
                onset = group.rig.shift_onset[row]
                if onset.any():
                    amplitude = float(group.rig.shift_amplitude[row][onset].max())
                    onsets.append((i, world.tick_index, amplitude))
            blink.append(group.face.channels[rows, BLINK_L].copy())
    streams = np.array(blink)  # row = tick
    latencies = []
    for i, tick, amplitude in onsets:
        if kept(amplitude):
            found = _onsets(streams[:, i])
            nearest = min(found, key=lambda b: abs(b - tick), default=None)
            latencies.append(np.inf if nearest is None else (nearest - tick) / RATE)
    return latencies


def test_b3_big_gaze_shifts_evoke_blinks_at_their_onset() -> None:
    latencies = np.array(_shift_run(25.0, 16, lambda a: a > 33.0))  # 50 deg shifts
    assert len(latencies) >= 4 * 14
    within = np.abs(latencies) <= 0.05
    assert within.mean() >= 0.8


def test_b3_small_gaze_shifts_blink_near_baseline() -> None:
    latencies = np.array(_shift_run(5.0, 16, lambda a: a < 15.0))  # 10 deg shifts
    assert len(latencies) >= 4 * 14
    # Baseline: 17 blinks/min give a blink onset within ±50 ms about 3 % of the time.
    assert (np.abs(latencies) <= 0.05).mean() <= 0.15


def _eye_pitch(world: World) -> float:
    skel = world.skeleton("Brad")
    left = skel.eyes[0]
    local = world.snapshot().joints[0][left]
    pitch, _, _ = quat.to_euler(quat.mul(quat.conj(skel.rest[left]), local))
    return float(pitch)


def test_b4_the_lids_follow_eye_pitch_within_the_gains_and_without_lag() -> None:
    world = World(rate=RATE)
    world.add_character("Brad", "smartbody")
    world.tick()
    eye = _eye_point(world, "Brad")
    for name, pitch in (("level", 0.0), ("down", 20.0), ("up", -15.0)):
        p = np.radians(pitch)
        world.set_pawn(name, eye + 3.0 * np.array([0.0, -np.sin(p), np.cos(p)]))
    pitches, lid, narrowing = [], [], []
    for k, target in enumerate(("level", "down", "level", "up")):
        world.submit_bml(
            f'<bml id="p{k}"><gazeShift id="g" target="{target}" influence="EYES"/></bml>',
            "Brad",
        )
        for _ in range(RATE):
            world.tick()
            c = world.snapshot().channels[0]
            pitches.append(_eye_pitch(world))
            # The documented reading of the look channels as the upper lid's pitch.
            down = lids.LOOK_DOWN_DEG * c[INDEX["eyeLookDownLeft"]]
            lid.append(down - lids.LOOK_UP_DEG * c[INDEX["eyeLookUpLeft"]])
            narrowing.append(c[BLINK_L])
    pitches, lid, narrowing = np.array(pitches), np.array(lid), np.array(narrowing)
    settled = {name: slice(RATE * k + RATE - 10, RATE * (k + 1)) for k, name in enumerate("LDBU")}
    level, down, up = (settled[n] for n in "LDU")
    assert pitches[down].mean() > 15.0 and pitches[up].mean() < -10.0
    gain_down = (lid[down].mean() - lid[level].mean()) / (
        pitches[down].mean() - pitches[level].mean()
    )
    gain_up = (lid[up].mean() - lid[settled["B"]].mean()) / (
        pitches[up].mean() - pitches[settled["B"]].mean()
    )
    assert 0.8 <= gain_down <= 1.2 and 0.6 <= gain_up <= 1.1
    # Looking down also narrows the lids a little (eyeBlink), without closing them.
    assert 0.05 < narrowing[down].mean() - narrowing[level].mean() < 0.5
    # No lag: the lid moves on the tick the eye does (within 20 ms).
    eye_moves = int(np.argmax(np.abs(pitches[RATE:] - pitches[RATE - 1]) > 1.0))
    lid_moves = int(np.argmax(np.abs(lid[RATE:] - lid[RATE - 1]) > 0.5))
    assert abs(lid_moves - eye_moves) / RATE <= 0.02


def test_facelexeme_reaches_its_amount_and_reports_its_sync_points_when_they_happen() -> None:
    world = World(rate=RATE)
    world.add_character("Old", "smartbody", profile="smartbody-2009")
    bml = (
        '<bml id="b"><faceLexeme id="f" lexeme="raise_brows" amount="0.6" start="0.5"'
        ' attackPeak="0.8" relax="1.5" end="2"/></bml>'
    )
    assert world.submit_bml(bml, "Old") == []
    reported, brow = {}, []
    for _ in range(3 * RATE):
        for fb in world.tick():
            if fb.kind == "sync":
                reported[fb.xml.split('id="b:f:')[1].split('"')[0]] = world.time
        brow.append(world.snapshot().channels[0, INDEX["browInnerUp"]])
    start_tick = 1  # the block starts on the first tick
    want = {"start": 0.5, "attackPeak": 0.8, "relax": 1.5, "end": 2.0}
    assert list(reported) == list(want)
    for sync, local in want.items():
        assert reported[sync] == pytest.approx((start_tick + round(local * RATE)) / RATE)
    brow = np.array(brow)
    assert brow.max() == pytest.approx(0.6)
    at = {s: round(start_tick + local * RATE) - 1 for s, local in want.items()}
    assert brow[at["start"]] == 0.0 and brow[at["end"]] == 0.0
    assert brow[at["attackPeak"]] == pytest.approx(0.6) == brow[at["relax"]]
    assert world.snapshot().channels[0, INDEX["browOuterUpLeft"]] == 0.0


@pytest.mark.parametrize(
    "element",
    [
        '<blink id="k" start="0.2"/>',
        '<faceLexeme id="k" lexeme="BLINK" start="0.2"/>',
        '<face id="k" type="facs" au="45" start="0.2"/>',
        '<ext:faceFacs xmlns:ext="http://www.bml-initiative.org/bml/coreextensions-1.0" '
        'id="k" au="45" start="0.2"/>',
    ],
)
@pytest.mark.parametrize("profile", ["human", "smartbody-2009"])
def test_an_explicit_blink_blinks_in_both_profiles(element: str, profile: str) -> None:
    world = World(rate=RATE)
    world.add_character("A", "smartbody", profile=profile)
    bml = f'<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="b">{element}</bml>'
    assert world.submit_bml(bml, "A") == []
    syncs = []
    blink = []
    for _ in range(RATE):
        syncs += [fb.xml for fb in world.tick() if fb.kind == "sync"]
        blink.append(world.snapshot().channels[0, BLINK_L])
    blink = np.array(blink)
    # Closed 0.08 s after its start (at 0.2 s, block start one tick in), open again by 0.5 s.
    closed = int(np.argmax(blink))
    assert blink[closed] == pytest.approx(1.0)
    assert closed == pytest.approx((1 + (0.2 + 0.08) * RATE) - 1, abs=2)
    assert blink[int(0.55 * RATE) :].max() < 0.05
    assert [x.split('id="b:k:')[1].split('"')[0] for x in syncs] == [
        "start",
        "attackPeak",
        "relax",
        "end",
    ]


def test_smartbody_blink_timings_and_sides_are_kept() -> None:
    world = World(rate=RATE)
    world.add_character("A", "smartbody", profile="smartbody-2009")
    bml = (
        '<bml id="b"><face id="k" type="facs" au="45" amount="0.8" side="LEFT" start="0"'
        ' relax="0.2" end="0.45"/></bml>'
    )
    world.submit_bml(bml, "A")
    left, right = [], []
    for _ in range(RATE):
        world.tick()
        c = world.snapshot().channels[0]
        left.append(c[BLINK_L])
        right.append(c[INDEX["eyeBlinkRight"]])
    assert max(left) == pytest.approx(0.8) and max(right) == 0.0
    assert left[int(0.3 * RATE)] < 0.8 and left[int(0.15 * RATE)] == pytest.approx(0.8)


def test_unsupported_face_actions_are_dropped_with_a_warning() -> None:
    world = World(rate=RATE)
    world.add_character("A", "smartbody")
    warnings = world.submit_bml(
        '<bml id="b"><faceLexeme id="m" lexeme="OPEN_MOUTH"/><face id="f" type="facs" au="12"/>'
        '<faceLexeme id="w" lexeme="WIDEN_EYES" amount="2"/></bml>',
        "A",
    )
    assert [(w.xml.split('id="')[1].split('"')[0]) for w in warnings] == ["b:m", "b:f", "b:w"]
    assert (
        "CANNOT_CREATE_BEHAVIOR" in warnings[0].xml and "CANNOT_CREATE_BEHAVIOR" in warnings[1].xml
    )
    assert "PARSING_FAILURE" in warnings[2].xml  # amount outside 0..1: the default 0.5
    wide = _stream(world, RATE, "A", INDEX["eyeWideLeft"])
    assert wide.max() == pytest.approx(0.5)


def test_blinks_repeat_from_the_name_and_differ_between_names() -> None:
    def blinks(names: tuple[str, ...]) -> np.ndarray:
        world = World(rate=RATE)
        for k, name in enumerate(names):
            world.add_character(name, "smartbody", position=(k, 0.0, 0.0))
        out = []
        for _ in range(20 * RATE):
            world.tick()
            out.append(world.snapshot().channels[:, BLINK_L].copy())
        return np.array(out)

    first, again = blinks(("Brad", "Rachel")), blinks(("Brad", "Rachel"))
    assert np.array_equal(first, again)
    assert not np.array_equal(first[:, 0], first[:, 1])
    alone = blinks(("Rachel",))  # the same name alone blinks the same
    assert np.array_equal(alone[:, 0], first[:, 1])


def test_eye_angles_are_relative_to_the_rest_rotation() -> None:
    rest = np.tile(quat.from_euler(np.array(10.0), np.array(0.0), np.array(0.0)), (3, 1))
    pose = np.tile(quat.identity((3,)), (1, 1, 1))
    pose[0, 1] = quat.mul(rest[1], quat.from_euler(np.array(12.0), np.array(-8.0), np.array(0.0)))
    pose[0, 2] = rest[2]
    angles = face.eye_angles(pose, rest, np.array([1, 2]))
    assert angles.shape == (1, 2, 2)
    assert angles[0, 0] == pytest.approx([12.0, -8.0]) and angles[0, 1] == pytest.approx([0, 0])


def test_look_channels_follow_each_eye_by_side() -> None:
    faces = Faces(1)
    faces.add(0, 1, False, 0.0)
    # Both eyes 20 deg down and 22.5 deg toward the character's left.
    faces.step(0.0, np.array([[[20.0, 22.5], [20.0, 22.5]]]), np.zeros(1))
    c = dict(zip(face.CHANNELS, faces.channels[0], strict=True))
    assert c["eyeLookDownLeft"] == pytest.approx(20.0 / lids.LOOK_DOWN_DEG)
    assert c["eyeLookOutLeft"] == pytest.approx(0.5) == c["eyeLookInRight"]
    assert c["eyeLookInLeft"] == 0.0 == c["eyeLookOutRight"] == c["eyeLookUpLeft"]
    assert c["eyeBlinkLeft"] == pytest.approx(lids.NARROWING_PER_DEG * 20.0)
