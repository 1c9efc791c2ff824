"""Face channels on the wire: JSON frames carry them by name, the skeleton reply and the schema
list them, binary frames carry them in layout 2 (read here with a decoder written from
docs/protocol.md), and a binary subscription that does not ask gets layout 1 unchanged."""

from __future__ import annotations

import struct

import numpy as np
from test_server_app import _client, _close, _json, _say, _tick

from realizer.face import CHANNELS
from server.app import RealizerServer, ServerConfig


def _read_v2(data: bytes) -> tuple[dict, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """The documented version 2 layout: a 28-byte header, then records of 32 + 16 J + 4 K."""
    magic, version, coords, tick, time, schema, n, k, reserved = struct.unpack_from(
        "<4sHHIdHHHH", data, 0
    )
    header = {"magic": magic, "version": version, "coords": coords, "tick": tick, "time": time}
    header |= {"schema": schema, "n": n, "k": k, "zero": reserved}
    records, at = {}, 28
    for _ in range(n):
        index, joints = struct.unpack_from("<HH", data, at)
        rotations = np.array(struct.unpack_from(f"<{4 * joints}f", data, at + 32))
        channels = np.array(struct.unpack_from(f"<{k}f", data, at + 32 + 16 * joints))
        records[index] = (rotations.reshape(joints, 4), channels)
        at += 32 + 16 * joints + 4 * k
    assert at == len(data)
    return header, records


async def test_json_frames_carry_every_channel_by_name_and_the_skeleton_lists_them() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    _say(server, client, type="skeleton", id=1, character="Brad")
    _say(server, client, type="subscribe", characters=["Brad"])
    _say(
        server,
        client,
        type="bml",
        bml='<bml id="b"><faceLexeme id="f" lexeme="WIDEN_EYES" '
        'amount="0.7" start="0" attackPeak="0.05" end="2"/></bml>',
        character="Brad",
    )
    for _ in range(12):
        await _tick(server)
    [skeleton] = _json(sink, "skeleton")
    assert skeleton["channels"] == list(CHANNELS)
    frame = _json(sink, "frame")[-1]
    channels = frame["characters"]["Brad"]["channels"]
    assert list(channels) == list(CHANNELS)
    assert channels["eyeWideLeft"] == channels["eyeWideRight"] == 0.7
    assert all(0.0 <= w <= 1.0 for w in channels.values())
    await _close(server)


async def test_binary_v2_carries_the_channels_and_old_subscribers_keep_v1() -> None:
    server = RealizerServer(ServerConfig(port=0))
    new, new_sink = _client(server, 1)
    old, old_sink = _client(server, 2)
    _say(server, new, type="subscribe", frames="binary", binary_version=2)
    _say(server, old, type="subscribe", frames="binary")
    _say(
        server,
        new,
        type="bml",
        bml='<bml id="b"><blink id="k" start="0"/></bml>',
        character="Rachel",
    )
    for _ in range(6):  # 0.08 s after its start, at the sixth tick, the blink has closed
        await _tick(server)
    [schema] = _json(new_sink, "schema")
    assert schema["channels"] == list(CHANNELS)
    rachel = [c["name"] for c in schema["characters"]].index("Rachel")
    data = [m for m in new_sink.sent if isinstance(m, bytes)][-1]
    header, records = _read_v2(data)
    assert header["magic"] == b"GZRF" and header["version"] == 2 and header["zero"] == 0
    assert header["k"] == len(CHANNELS) and header["n"] == 2
    blink = records[rachel][1][CHANNELS.index("eyeBlinkLeft")]
    assert abs(blink - 1.0) < 1e-6
    assert np.allclose(records[rachel][1], server.world.snapshot().channels[rachel], atol=1e-6)
    # The old layout, byte for byte as version 1 documents it.
    old_data = [m for m in old_sink.sent if isinstance(m, bytes)][-1]
    magic, version = struct.unpack_from("<4sH", old_data, 0)
    assert (magic, version) == (b"GZRF", 1)
    n = struct.unpack_from("<H", old_data, 22)[0]
    at = 24
    for _ in range(n):
        _, joints = struct.unpack_from("<HH", old_data, at)
        at += 32 + 16 * joints
    assert at == len(old_data)
    await _close(server)


async def test_a_binary_version_the_server_does_not_know_is_refused() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    _say(server, client, type="subscribe", id=7, frames="binary", binary_version=3)
    await _tick(server)
    [error] = _json(sink, "error")
    assert error["id"] == 7 and error["code"] == "invalid_message"
    assert "binary_version" in error["message"]
    assert not [m for m in sink.sent if isinstance(m, bytes)]
    await _close(server)
