"""The joint stream itself: eye rays rebuilt from streamed rotations and the skeleton message
point at the pawn, in every engine's coords; binary frames; a client that never reads."""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_integration_harness import FAST, PATIENCE, Peer, running_server, url_of
from websockets.asyncio.client import connect

from server import coords
from server.app import RealizerServer
from server.encoding import DecodedFrame

# Forward of a character (and of its eyes at rest) in each engine's own axes.
FORWARD = {"gltf": (0, 0, 1), "godot": (0, 0, 1), "unity": (0, 0, 1), "unreal": (1, 0, 0)}
PAWN = (1.6, 1.3, 2.0)  # ours: 40 degrees left of, below eye level of and ahead of "Gazer"


@pytest.fixture(scope="module")
async def server() -> AsyncIterator[RealizerServer]:
    async with running_server(time_scale=FAST) as srv:
        yield srv


def eye_rays(
    skeleton: dict[str, Any],
    position: Any,
    rotation: Any,
    local: dict[str, Any],
    forward: tuple[int, int, int],
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(origin, direction) of both eyes by forward kinematics over the skeleton message."""
    world: dict[str, tuple[np.ndarray, Rotation]] = {}
    for joint in skeleton["joints"]:
        parent = joint["parent"]
        p_pos, p_rot = (
            (np.asarray(position, float), Rotation.from_quat(rotation))
            if parent is None
            else world[parent]
        )
        pos = p_pos + p_rot.apply(np.asarray(joint["offset"], float))
        world[joint["name"]] = (pos, p_rot * Rotation.from_quat(local[joint["name"]]))
    rays = []
    for eye in skeleton["keys"]["EYES"]:
        pos, rot = world[eye]
        rays.append((pos, rot.apply(np.asarray(forward, float))))
    return rays


def angle_to_deg(origin: np.ndarray, direction: np.ndarray, point: np.ndarray) -> float:
    to = point - origin
    cos = np.dot(direction, to) / (np.linalg.norm(direction) * np.linalg.norm(to))
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


@pytest.fixture(scope="module")
async def gazer(server: RealizerServer) -> AsyncIterator[Peer]:
    """A character that has shifted its gaze to a pawn for good, and a peer that drove it."""
    peer = await Peer.connect(url_of(server))
    await peer.ok(type="character.create", name="Gazer", position=[0, 0, 0])
    await peer.ok(type="pawn.set", name="target", position=list(PAWN))
    await peer.ok(
        type="bml",
        character="Gazer",
        bml='<bml id="look"><gazeShift id="g" target="target" influence="NECK"/></bml>',
    )
    await peer.block_ended("Gazer", "look")
    yield peer
    await peer.close()


@pytest.mark.parametrize("engine", ["gltf", "unity", "unreal", "godot"])
async def test_streamed_eye_rays_point_at_the_pawn(
    server: RealizerServer, gazer: Peer, engine: str
) -> None:
    peer = await Peer.connect(url_of(server))
    skeleton = await peer.ok(type="skeleton", character="Gazer", coords=engine)
    names = [j["name"] for j in skeleton["joints"]]
    parents = [j["parent"] for j in skeleton["joints"]]
    assert all(p is None or names.index(p) < i for i, p in enumerate(parents))
    await peer.ok(type="subscribe", characters=["Gazer"], frames="json", coords=engine)
    frame = (await peer.wait_frame(lambda f: "Gazer" in f["characters"]))["characters"]["Gazer"]
    rays = eye_rays(
        skeleton, frame["position"], frame["rotation"], frame["joints"], FORWARD[engine]
    )
    pawn = coords.position_to(engine, np.asarray(PAWN))
    for origin, direction in rays:
        assert angle_to_deg(origin, direction, pawn) < 1.0
    # the head really turned left (toward the pawn), not only the eyes
    head = skeleton["keys"]["HEAD"][-1]
    assert Rotation.from_quat(frame["joints"][head]).magnitude() > math.radians(2)
    await peer.close()


@pytest.mark.parametrize("engine", ["gltf", "unity", "unreal", "godot"])
async def test_compact_frames_eye_rays_point_at_the_pawn(
    server: RealizerServer, gazer: Peer, engine: str
) -> None:
    peer = await Peer.connect(url_of(server))
    skeleton = await peer.ok(type="skeleton", character="Gazer", coords=engine)
    await peer.ok(type="subscribe", characters=["Gazer"], frames="compact", coords=engine)
    schema = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "schema")
    assert schema["compact"]["magic"] == "GZRC"
    index = [c["name"] for c in schema["characters"]].index("Gazer")
    frame: DecodedFrame = await peer.wait_frame(lambda f: index in f.joints)
    assert frame.coords == coords.CODES[engine] and list(frame.joints) == [index]
    names = schema["joint_sets"][schema["characters"][index]["joints"]]
    local = dict(zip(names, frame.joints[index], strict=True))
    rays = eye_rays(
        skeleton, frame.positions[index], frame.rotations[index], local, FORWARD[engine]
    )
    pawn = coords.position_to(engine, np.asarray(PAWN))
    for origin, direction in rays:
        assert angle_to_deg(origin, direction, pawn) < 1.0
    await peer.close()


async def test_binary_frames_match_json_frames(server: RealizerServer, gazer: Peer) -> None:
    binary = await Peer.connect(url_of(server))
    await binary.ok(type="subscribe", characters=["Gazer"], frames="binary", coords="unity")
    schema = await binary.wait(lambda m: isinstance(m, dict) and m.get("type") == "schema")
    index = [c["name"] for c in schema["characters"]].index("Gazer")
    joints = schema["joint_sets"][schema["characters"][index]["joints"]]
    frame: DecodedFrame = await binary.wait_frame(lambda f: index in f.joints)
    assert frame.schema == schema["schema"] and frame.coords == coords.CODES["unity"]
    assert list(frame.joints) == [index]  # only the subscribed character
    js = await Peer.connect(url_of(server))
    await js.ok(type="subscribe", characters=["Gazer"], frames="json", coords="unity")
    state = (await js.wait_frame(lambda f: True))["characters"]["Gazer"]
    # the gaze has settled: frames a few ticks apart carry the same pose
    for k, name in enumerate(joints):
        assert np.allclose(frame.joints[index][k], state["joints"][name], atol=1e-3)
    assert np.allclose(frame.positions[index], state["position"], atol=1e-6)
    await binary.close()
    await js.close()


async def test_schema_follows_characters_coming_and_going(server: RealizerServer) -> None:
    peer = await Peer.connect(url_of(server))
    await peer.ok(type="subscribe", frames="binary")
    first = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "schema")
    start = len(peer.messages)
    await peer.ok(type="character.create", name="Passerby", position=[5, 0, 5])
    second = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "schema", start)
    assert second["schema"] != first["schema"]
    assert "Passerby" in [c["name"] for c in second["characters"]]
    frame = await peer.wait_frame(lambda f: f.schema == second["schema"])
    assert len(frame.joints) == len(second["characters"])
    await peer.ok(type="character.remove", name="Passerby")
    await peer.close()


def fat_skeleton(leaves: int) -> dict[str, Any]:
    """A gaze chain plus `leaves` extra joints: big frames for little engine work."""
    chain = [
        ("root", None, [0, 1, 0]),
        ("back", "root", [0, 0.2, 0]),
        ("chest", "back", [0, 0.2, 0]),
        ("neck", "chest", [0, 0.2, 0]),
        ("head", "neck", [0, 0.1, 0]),
        ("eye_l", "head", [0.03, 0.05, 0.08]),
        ("eye_r", "head", [-0.03, 0.05, 0.08]),
    ]
    joints = [{"name": n, "parent": p, "offset": o} for n, p, o in chain]
    joints += [{"name": f"leaf{k}", "parent": "root", "offset": [0, 0, 0]} for k in range(leaves)]
    keys = {"BACK": ["back"], "CHEST": ["chest"], "NECK": ["neck"], "HEAD": ["head"]}
    return {"joints": joints, "keys": {**keys, "EYES": ["eye_l", "eye_r"]}}


async def test_a_client_that_never_reads_slows_nobody_and_is_dropped() -> None:
    async with running_server(stuck_seconds=0.5, max_joints=2048) as srv:
        driver = await Peer.connect(url_of(srv))
        # ~32 kB binary frames fill a stalled socket's buffers within a second
        await driver.ok(type="character.create", name="fat", skeleton=fat_skeleton(2000))
        # A tiny receive window: the stalled socket fills within a few frames.
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
        sock.setblocking(False)
        await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", srv.port))
        stalled = await connect(url_of(srv), sock=sock, compression=None, max_queue=1)
        await stalled.send('{"type":"subscribe","frames":"binary"}')
        fast = await Peer.connect(url_of(srv))
        await fast.ok(type="subscribe", frames="binary")
        ticks = []
        async with asyncio.timeout(PATIENCE):
            while srv.dropped_clients == 0 or len(ticks) < 20:
                seen = fast.frames_seen
                frame = await fast.wait_frame(lambda f, s=seen: fast.frames_seen > s)
                ticks.append(frame.tick)
        # the fast client kept getting fresh frames all along
        assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
        assert srv.dropped_clients >= 1
        async with asyncio.timeout(PATIENCE):
            while len(srv.clients) > 2:  # noqa: ASYNC110 - polls the server, not an event
                await asyncio.sleep(0.01)
        health = srv.health()
        assert health["dropped_clients"] == 1 and health["clients"] == 2
        stalled.transport.abort()  # it never reads, so it would not notice the drop for long
        await fast.close()
        await driver.close()


async def test_poses_and_moves_are_read_in_the_senders_coords(server: RealizerServer) -> None:
    peer = await Peer.connect(url_of(server))
    await peer.ok(type="character.create", name="Posed", position=[-4, 0, 0])
    await peer.ok(type="character.move", name="Posed", position=[400, 0, 0], coords="unreal")
    ours = Rotation.from_euler("y", 20, degrees=True).as_quat()
    await peer.ok(
        type="pose.set",
        character="Posed",
        joints={"spine1": coords.quat_to("unity", ours).tolist()},
        coords="unity",
    )
    scene = await peer.ok(type="scene")
    posed = next(c for c in scene["characters"] if c["name"] == "Posed")
    assert np.allclose(posed["position"], [0, 0, 4])  # unreal +X forward = our +Z, cm -> m
    await peer.ok(type="subscribe", characters=["Posed"], frames="json")
    start = (await peer.wait_frame(lambda f: "Posed" in f["characters"]))["tick"]
    frame = await peer.wait_frame(lambda f: f["tick"] > start)
    spine = frame["characters"]["Posed"]["joints"]["spine1"]
    assert abs(abs(np.dot(spine, ours)) - 1.0) < 1e-5
    bad = await peer.request(type="pose.set", character="Posed", joints={"nope": [0, 0, 0, 1]})
    assert bad["code"] == "bad_value" and "nope" in bad["message"]
    await peer.ok(type="character.remove", name="Posed")
    await peer.close()


async def test_subscribed_feedback_and_unsubscribe(server: RealizerServer) -> None:
    watcher = await Peer.connect(url_of(server))
    driver = await Peer.connect(url_of(server))
    await watcher.ok(type="subscribe", characters=["Rachel"], frames="none", feedback=True)
    bml = '<bml id="{}"><gaze id="g" target="bluebox" start="0" end="0.2"/></bml>'
    await driver.ok(type="bml", character="Rachel", bml=bml.format("seen"))
    await driver.ok(type="bml", character="Brad", bml=bml.format("other"))
    await driver.block_ended("Brad", "other")
    await watcher.block_ended("Rachel", "seen")  # another client's block, followed
    assert watcher.frame is None  # frames "none"
    assert {m["character"] for m in watcher.messages if m.get("type") == "feedback"} == {"Rachel"}
    await watcher.ok(type="unsubscribe")
    count = len(watcher.messages)
    await driver.ok(type="bml", character="Rachel", bml=bml.format("unseen"))
    await driver.block_ended("Rachel", "unseen")
    await watcher.ok(type="scene")  # anything sent before this reply has arrived
    assert [m for m in watcher.messages[count:] if m.get("type") == "feedback"] == []
    await watcher.close()
    await driver.close()


async def test_a_subscriber_is_told_when_a_character_it_names_is_removed_and_comes_back(
    server: RealizerServer,
) -> None:
    driver = await Peer.connect(url_of(server))
    named = await Peer.connect(url_of(server))
    quiet = await Peer.connect(url_of(server))  # names it but takes neither frames nor feedback
    everyone = await Peer.connect(url_of(server))
    await driver.ok(type="character.create", name="Leaving", position=[3, 0, 0])
    await named.ok(type="subscribe", characters=["Leaving", "Brad"], frames="json")
    await quiet.ok(type="subscribe", characters=["Leaving"], frames="none", feedback=False)
    await everyone.ok(type="subscribe", frames="none")
    bml = '<bml id="{}"><gaze id="g" target="bluebox" start="0" end="600"/></bml>'
    await driver.ok(type="bml", character="Leaving", bml=bml.format("long"))
    await named.wait(lambda m: m.get("kind") == "block_start" and m["block"] == "long")
    await named.wait_frame(lambda f: "Leaving" in f["characters"])
    await driver.ok(type="character.remove", name="Leaving")

    def removal(m: dict[str, Any]) -> bool:
        return m.get("type") == "character.removed"

    told = await named.wait(removal)
    assert told == {**told, "type": "character.removed", "character": "Leaving", "subscribed": True}
    assert sorted(told) == ["character", "subscribed", "time", "type"]
    end = await named.block_ended("Leaving", "long")
    assert end.message["status"] == "interrupted" and end.message["time"] == told["time"]
    assert named.messages.index(end.message) < named.messages.index(told)  # the ends first
    assert await quiet.wait(removal) == told
    assert [m for m in quiet.messages if m.get("type") == "feedback"] == []
    frame = await named.wait_frame(lambda f: "Leaving" not in f["characters"])
    assert "Brad" in frame["characters"]
    for peer in (driver, everyone):
        await peer.ok(type="scene")  # anything sent before this reply has arrived
        assert not any(removal(m) for m in peer.messages)
    # The subscription kept the name, as the message says: a new Leaving is followed.
    await driver.ok(type="character.create", name="Leaving", position=[3, 0, 0])
    came = await named.wait(lambda m: m.get("type") == "character.created")
    assert came == {"type": "character.created", "character": "Leaving", "time": came["time"]}
    assert came["time"] >= told["time"] and await quiet.wait(lambda m: m == came) == came
    await driver.ok(type="bml", character="Leaving", bml=bml.format("again"))
    await named.wait(lambda m: m.get("kind") == "block_start" and m["block"] == "again")
    await named.wait_frame(lambda f: "Leaving" in f["characters"])
    start = len(named.messages)
    await driver.ok(type="character.remove", name="Leaving")
    again = await named.wait(removal, start)
    assert again["character"] == "Leaving" and again["time"] > told["time"]
    for peer in (driver, everyone):  # neither names the character: told of neither change
        await peer.ok(type="scene")
        changes = ("character.created", "character.removed")
        assert not any(m.get("type") in changes for m in peer.messages)
    for peer in (driver, named, quiet, everyone):
        await peer.close()
