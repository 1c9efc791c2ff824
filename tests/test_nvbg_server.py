"""NVBG through the running server: the reply carries the rules' BML, which is then realized."""

from __future__ import annotations

import argparse
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from lxml import etree
from test_integration_harness import FAST, Peer, running_server, url_of

from server.app import RealizerServer, add_arguments, run

SBM = "{http://ict.usc.edu}"


@pytest.fixture(scope="module")
async def server() -> AsyncIterator[RealizerServer]:
    async with running_server(time_scale=FAST, shutdown_grace=0.1) as srv:
        yield srv


async def test_nvbg_message_replies_with_bml_and_runs_it(peer: Peer) -> None:
    reply = await peer.ok(
        type="nvbg",
        character="Brad",
        xml='<bml id="styled"><gaze id="g" target="Rachel" style="GWT_EyeHead_head_bowed"/></bml>',
    )
    assert reply["type"] == "nvbg" and reply["character"] == "Brad"
    root = etree.fromstring(reply["bml"])
    head = root.find(f"gaze/{SBM}head")
    assert head is not None and head.get("pitch") == "45"
    start = await peer.wait(
        lambda m: (
            isinstance(m, dict)
            and m.get("type") == "feedback"
            and m["kind"] == "block_start"
            and m["block"] == "styled"
        )
    )
    assert start["character"] == "Brad"


async def test_unknown_style_is_an_error_listing_the_styles(peer: Peer) -> None:
    reply = await peer.request(
        type="nvbg", character="Brad", xml='<gaze target="Rachel" style="GWT_Sideways"/>'
    )
    assert reply["type"] == "error"
    assert "unknown gaze class" in reply["message"] and "EyeHeadTorso" in reply["message"]


async def test_vrexpress_line_is_realized(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send(
        "vrExpress Rachel Brad m9 <act><participant id='Rachel' role='actor'/>"
        "<fml><gaze target='addressee'>planning_speech_remembering</gaze></fml>"
        "<bml><speech id='sp1'>Let me think.</speech></bml></act>"
    )
    # a VH Toolkit line gets VH Toolkit replies
    assert await peer.wait(lambda m: m == "vrAgentBML Rachel m9 start", start)
    assert await peer.wait(lambda m: m == "vrAgentBML Rachel m9 end complete", start)


async def test_serve_option_nvbg_rules_adds_the_directorys_styles(tmp_path: Path) -> None:
    (tmp_path / "mine.xsl").write_text(
        '<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform">'
        "<xsl:template match=\"gaze[@style='Glance']\">"
        '<gaze id="{@id}" target="{@target}" sbm:joint-range="EYES" xmlns:sbm="http://ict.usc.edu"/>'
        "</xsl:template></xsl:stylesheet>"
    )
    async with running_server(time_scale=FAST, nvbg_rules=str(tmp_path)) as srv:
        p = await Peer.connect(url_of(srv))
        reply = await p.ok(
            type="nvbg", character="Brad", xml='<gaze target="Rachel" style="Glance"/>'
        )
        gaze = etree.fromstring(reply["bml"]).find("gaze")
        assert gaze is not None and gaze.get(f"{SBM}joint-range") == "EYES"
        await p.close()


def test_serve_refuses_a_missing_nvbg_rules_directory(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--port", "0", "--nvbg-rules", str(tmp_path / "nope")])
    assert run(args) == 2
