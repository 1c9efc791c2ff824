"""`serve --vmc`: the VMC protocol over OSC/UDP, checked by a python-osc receiver.

The receiver reads each datagram as an OSC bundle (python-osc's parser), reads every message's
type tags from its bytes as the OSC 1.0 specification lays them out, and turns the Unity
(left-handed) values back into ours with the formulas of docs/conventions.md, written here
again: position (x, y, z) <- (-x, y, z), quaternion (x, y, z, w) <- (x, -y, -z, w).
"""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from scipy.spatial.transform import Rotation

from gaze.keys import Key
from gaze.skeleton import forward_kinematics
from server.app import RealizerServer
from server.config import ServerConfig, add_arguments, config_from_args
from server.vmc import VMCError, parse_target

HUMAN_BODY_BONES = {"Hips", "Spine", "Chest", "UpperChest", "Neck", "Head", "LeftEye", "RightEye"}
CHAIN = ("Hips", "Spine", "Chest", "UpperChest", "Neck", "Head")


def _type_tags(dgram: bytes) -> str:
    """An OSC message's type tag string: after the address (NUL-terminated, padded to 4)."""
    end = dgram.index(b"\0")
    start = (end + 4) & ~3
    return dgram[start : dgram.index(b"\0", start)].decode()


def _receiver() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65536))
        except BlockingIOError:
            return out


def _run(skeleton, target, influence, profile="smartbody-2009", ticks=180):
    sock = _receiver()
    port = sock.getsockname()[1]
    server = RealizerServer(ServerConfig(port=0, demo=False, vmc=f"127.0.0.1:{port},Brad"))
    server.world.add_character("Other", "humanoid", position=(2.0, 0.0, 0.0))
    server.world.add_character("Brad", skeleton, profile=profile)
    server.world.set_pawn("box", target)
    bml = (
        f'<bml id="b1"><gaze id="g1" target="box" influence="{influence}" start="0" end="9"/></bml>'
    )
    server.world.submit_bml(bml, "Brad")
    datagrams = []
    for _ in range(ticks):
        server.tick()
        datagrams += _drain(sock)  # each tick: a socket buffer holds only so many
    sock.close()
    return server, datagrams


@pytest.mark.parametrize("skeleton", ["smartbody", "humanoid"])
def test_vmc_bundles_carry_the_protocols_addresses_types_and_bone_names(skeleton) -> None:
    target = (0.5, 1.45, 1.2)
    _server, datagrams = _run(skeleton, target, "HEAD")
    assert len(datagrams) == 180  # one bundle a tick
    assert OscBundle.dgram_is_bundle(datagrams[-1])
    bundle = OscBundle(datagrams[-1])
    messages = [bundle.content(i) for i in range(bundle.num_contents)]
    addresses = [m.address for m in messages]
    assert addresses[0] == "/VMC/Ext/Root/Pos"
    assert addresses[-3:] == ["/VMC/Ext/Blend/Apply", "/VMC/Ext/OK", "/VMC/Ext/T"]
    assert set(addresses) == {
        "/VMC/Ext/Root/Pos",
        "/VMC/Ext/Bone/Pos",
        "/VMC/Ext/Blend/Val",
        "/VMC/Ext/Blend/Apply",
        "/VMC/Ext/OK",
        "/VMC/Ext/T",
    }
    tags = {m.address: _type_tags(m.dgram) for m in messages}
    assert tags["/VMC/Ext/Root/Pos"] == ",sfffffff"
    assert tags["/VMC/Ext/Bone/Pos"] == ",sfffffff"
    assert tags["/VMC/Ext/Blend/Val"] == ",sf"
    assert tags["/VMC/Ext/Blend/Apply"] == ","
    assert tags["/VMC/Ext/OK"] == ",i" and messages[-2].params == [1]
    assert messages[-1].params[0] == pytest.approx(180 / 60, abs=1e-4)
    bones = [m.params[0] for m in messages if m.address == "/VMC/Ext/Bone/Pos"]
    assert set(bones) <= HUMAN_BODY_BONES and {"Hips", "Head", "LeftEye", "RightEye"} <= set(bones)
    blends = {m.params[0] for m in messages if m.address == "/VMC/Ext/Blend/Val"}
    assert {"Blink_L", "Blink_R", "LookUp", "LookDown", "LookLeft", "LookRight"} <= blends


def _ours_p(p):
    return np.array([-p[0], p[1], p[2]])


def _ours_q(q):
    return Rotation.from_quat([q[0], -q[1], -q[2], q[3]])


def _head_pose(dgram: bytes):
    """Head and eyes' world poses, ours, from a bundle's bones composed up the chain."""
    bundle = OscBundle(dgram)
    msgs = [bundle.content(i) for i in range(bundle.num_contents)]
    root = next(m.params for m in msgs if m.address == "/VMC/Ext/Root/Pos")
    bones = {m.params[0]: m.params[1:] for m in msgs if m.address == "/VMC/Ext/Bone/Pos"}
    pos, rot = _ours_p(root[1:4]), _ours_q(root[4:8])
    for name in CHAIN:
        if name in bones:
            b = bones[name]
            pos = pos + rot.apply(_ours_p(b[0:3]))
            rot = rot * _ours_q(b[3:7])
    eyes = [
        (pos + rot.apply(_ours_p(bones[e][0:3])), rot * _ours_q(bones[e][3:7]))
        for e in ("LeftEye", "RightEye")
    ]
    return pos, rot, eyes


def _angle(forward, way) -> float:
    return math.degrees(math.acos(np.clip(forward @ way / np.linalg.norm(way), -1.0, 1.0)))


@pytest.mark.parametrize("skeleton", ["smartbody", "humanoid"])
def test_the_received_head_rotation_points_the_head_at_the_target(skeleton) -> None:
    target = np.array([0.8, 1.3, 1.0])
    server, datagrams = _run(skeleton, tuple(target), "HEAD")
    _, rot, eyes = _head_pose(datagrams[-1])
    mid = np.mean([p for p, _ in eyes], axis=0)
    # The head turned to the target, the eyes (carried by it) took the rest: on target.
    _, rot0, eyes0 = _head_pose(datagrams[0])
    mid0 = np.mean([p for p, _ in eyes0], axis=0)
    before = _angle(rot0.apply([0, 0, 1]), target - mid0)
    after = _angle(rot.apply([0, 0, 1]), target - mid)
    assert before > 35.0 and after < 0.4 * before
    for pos, eye in eyes:
        assert _angle(eye.apply([0.0, 0.0, 1.0]), target - pos) < 1.0
    # The head's world rotation is the engine's, to float32 precision.
    skel = server.world.skeleton("Brad")
    p, r, pose, _ = server.world.state_of("Brad")
    _, world = forward_kinematics(skel, p[None], r[None], pose[None])
    head = Rotation.from_quat(world[0, skel.key_joints[Key.HEAD][-1]])
    assert (head * rot.inv()).magnitude() < 1e-5


def test_vmc_goes_to_loopback_hosts_unless_told_otherwise() -> None:
    assert parse_target("127.0.0.1:39539").character is None
    assert parse_target("localhost:39539,Brad").character == "Brad"
    with pytest.raises(VMCError, match=r"not a loopback address.*--vmc-allow-remote"):
        parse_target("192.0.2.7:39539")
    assert parse_target("192.0.2.7:39539", allow_remote=True).host == "192.0.2.7"
    with pytest.raises(VMCError, match="HOST:PORT"):
        parse_target("127.0.0.1")
    with pytest.raises(VMCError, match=r"port 1\.\.65535"):
        parse_target("127.0.0.1:99999")


def test_serve_refuses_a_bad_vmc_option_before_starting() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(ValueError, match="loopback"):
        config_from_args(parser.parse_args(["--vmc", "192.0.2.7:39539"]))
    config = config_from_args(parser.parse_args(["--vmc", "127.0.0.1:39539,Brad"]))
    assert config.vmc == "127.0.0.1:39539,Brad"


def test_no_receiver_and_no_character_do_not_stop_the_tick() -> None:
    sock = _receiver()
    port = sock.getsockname()[1]
    sock.close()  # nobody listens: the OS may refuse the datagrams
    server = RealizerServer(ServerConfig(port=0, demo=False, vmc=f"127.0.0.1:{port},Nobody"))
    server.world.add_character("Brad", "smartbody")
    for _ in range(5):
        server.tick()
    assert server.world.tick_index == 5 and server._vmc.sent == 0
    server._vmc.target = type(server._vmc.target)("127.0.0.1", port, None)
    for _ in range(5):
        server.tick()
    assert server.world.tick_index == 10 and server._vmc.sent >= 1


def test_serve_refuses_an_avatars_option_that_is_no_directory(tmp_path) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(ValueError, match="--avatars must name a directory"):
        config_from_args(parser.parse_args(["--avatars", str(tmp_path / "none")]))
    assert config_from_args(parser.parse_args(["--avatars", str(tmp_path)])).avatars == str(
        tmp_path
    )
