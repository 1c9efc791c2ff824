"""Motion profiles through the server: serve --profile, character.create, the skeleton and
scene replies, and the protocol's names for them."""

from __future__ import annotations

import argparse
import json
import typing

import pytest
from test_server_app import _client, _json, _say, _tick

from gaze import profiles
from server import config, protocol
from server.app import RealizerServer, ServerConfig


def test_the_protocol_names_every_profile() -> None:
    field = protocol.CharacterCreate.model_fields["profile"].annotation
    names = {a for arg in typing.get_args(field) for a in typing.get_args(arg)}
    assert names == set(profiles.PROFILES)


def test_serve_takes_a_profile_and_defaults_to_human() -> None:
    parser = argparse.ArgumentParser()
    config.add_arguments(parser)
    assert config.config_from_args(parser.parse_args([])).profile == "human"
    chosen = config.config_from_args(parser.parse_args(["--profile", "smartbody-2009"]))
    assert chosen.profile == "smartbody-2009"
    with pytest.raises(SystemExit):
        parser.parse_args(["--profile", "robot"])


async def test_characters_take_the_servers_profile_or_their_own() -> None:
    server = RealizerServer(ServerConfig(port=0, profile="smartbody-2009"))
    client, sink = _client(server, 1)
    _say(server, client, type="character.create", id=1, name="Ann", profile="human")
    _say(server, client, type="character.create", id=2, name="Bob")
    _say(server, client, type="skeleton", id=3, character="Ann")
    _say(server, client, type="skeleton", id=4, character="Bob")
    _say(server, client, type="scene", id=5)
    await _tick(server)
    skeletons = {m["character"]: m for m in _json(sink, "skeleton")}
    assert skeletons["Ann"]["profile"] == "human"
    assert skeletons["Bob"]["profile"] == "smartbody-2009"
    [reply] = _json(sink, "scene")
    scene = {c["name"]: c["profile"] for c in reply["characters"]}
    assert scene["Ann"] == "human" and scene["Bob"] == "smartbody-2009"
    assert scene["Brad"] == "smartbody-2009"  # the demo scene takes the server's
    # Each moves by its own: Ann's controllers are human, Bob's the paper's.
    ann, bob = server.world._chars["Ann"], server.world._chars["Bob"]
    for name in ("Ann", "Bob"):
        text = '<bml id="b"><gaze id="g" target="bluebox" start="0" end="3"/></bml>'
        _say(server, client, type="bml", character=name, bml=text)
    await _tick(server)
    await _tick(server)
    assert [s.params.profile for s in ann.slots.values()] == ["human"]
    assert [s.params.profile for s in bob.slots.values()] == ["smartbody-2009"]


async def test_an_unknown_profile_is_refused_saying_which_there_are() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    _say(server, client, type="character.create", id=1, name="Cy", profile="robot")
    await _tick(server)
    [error] = _json(sink, "error")
    assert (
        error["id"] == 1 and "human" in json.dumps(error) and "smartbody-2009" in json.dumps(error)
    )
    assert "Cy" not in server.world.characters
