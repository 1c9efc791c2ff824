"""The NVBG-style rule stylesheets (bml/nvbg.py over nvbg_xslt/): styles, errors, security."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from lxml import etree

from bml.nvbg import NVBG, NVBGError
from bml.parser import parse_block
from gaze import gwt
from gaze.defaults import LIMITS
from gaze.keys import Key
from server import gwt_cli

SBM = "{http://ict.usc.edu}"
CLASSES = ("EyeOnly", "EyeHead", "EyeHeadTorso", "HeadOnly", "HeadTorso")


@pytest.fixture(scope="module")
def nvbg() -> NVBG:
    return NVBG()


def styles() -> list[tuple[str, str, str, str]]:
    return [
        (c, h, t, v)
        for c in CLASSES
        for h in gwt_cli.TABLE3["head"]
        for t in gwt_cli.TABLE3["torso"]
        for v in gwt_cli.TABLE3["velocity"]
    ]


def gazes(text: str) -> list[etree._Element]:
    return [e for e in etree.fromstring(text).iter() if etree.QName(e).localname == "gaze"]


def key_pitch(gaze: etree._Element, key: str) -> float:
    el = gaze.find(f"{SBM}{key}")
    return float(el.get("pitch")) if el is not None and el.get("pitch") else 0.0


def test_the_papers_example(nvbg: NVBG) -> None:
    text = nvbg.expand(
        "<gaze target='FORWARD' style='GWT_EyeHeadTorso_velocity_fast_head_bowed'/>", "Brad"
    )
    (g,) = gazes(text)
    assert g.get("target") == "FORWARD"
    assert g.get(f"{SBM}joint-range") == "BACK EYES"
    head = g.find(f"{SBM}head")
    assert head.get("pitch") == "45" and head.get("pitch-min") == "45"
    block = etree.fromstring(text)
    assert block.get("characterId") == "Brad" and block.get("id")


@pytest.mark.parametrize(("cls", "head", "torso", "velocity"), styles())
def test_every_style_gives_bml_the_parser_accepts(
    nvbg: NVBG, cls: str, head: str, torso: str, velocity: str
) -> None:
    style = f"GWT_{cls}_head_{head}_torso_{torso}_velocity_{velocity}"
    text = nvbg.expand(f'<gaze id="g1" target="T" prev_target="S" style="{style}"/>', "Brad")
    block = parse_block(text)
    assert block.character == "Brad"
    gaze_behaviours = [b for b in block.behaviours if b.gaze is not None]
    assert gaze_behaviours, block.warnings
    assert not [w for w in block.warnings if "gaze" in w.text.lower()], block.warnings
    main = next(b for b in gaze_behaviours if b.id == "g1").gaze
    assert main.target.name == "T"
    assert main.high == "EYES"
    # the keys of all gazes never overlap (one gazes, the other expresses)
    order = ["BACK", "CHEST", "NECK", "HEAD", "EYES"]
    covered = [
        k
        for b in gaze_behaviours
        for k in order[order.index(b.gaze.low) :][
            : order.index(b.gaze.high) - order.index(b.gaze.low) + 1
        ]
    ]
    assert len(covered) == len(set(covered))


def test_style_parts_in_any_order_give_the_same_bml(nvbg: NVBG) -> None:
    parts = ["head_bowed", "torso_bowed", "velocity_slow"]
    requests = [
        f'<bml id="b"><gaze id="g" target="T" style="GWT_EyeHead_{"_".join(p)}"/></bml>'
        for p in itertools.permutations(parts)
    ]
    outputs = {nvbg.expand(r, "Brad") for r in requests}
    assert len(outputs) == 1


def test_missing_parts_default_to_neutral(nvbg: NVBG) -> None:
    short = nvbg.expand('<bml id="b"><gaze id="g" target="T" style="GWT_HeadOnly"/></bml>', "B")
    full = nvbg.expand(
        '<bml id="b"><gaze id="g" target="T" '
        'style="GWT_HeadOnly_head_neutral_torso_neutral_velocity_neutral"/></bml>',
        "B",
    )
    assert short == full
    (g,) = gazes(short)
    assert g.get(f"{SBM}priority-joint") == "HEAD"
    assert g.find(f"{SBM}head") is None


@pytest.mark.parametrize(
    ("cls", "gazing", "holding"),
    [
        ("EyeOnly", "EYES EYES", "BACK HEAD"),
        ("EyeHead", "NECK EYES", "BACK CHEST"),
        ("EyeHeadTorso", "BACK EYES", None),
        ("HeadOnly", "NECK EYES", "BACK CHEST"),
        ("HeadTorso", "BACK EYES", None),
    ],
)
def test_class_joint_selection_and_the_expressive_second_gaze(
    nvbg: NVBG, cls: str, gazing: str, holding: str | None
) -> None:
    text = nvbg.expand(
        f'<gaze id="g" target="T" prev_target="S" style="GWT_{cls}_head_bowed_torso_bowed"/>', "B"
    )
    found = gazes(text)
    assert found[0].get(f"{SBM}joint-range") == gazing
    if holding is None:
        assert len(found) == 1
        assert key_pitch(found[0], "head") == pytest.approx(45.0)
        assert key_pitch(found[0], "chest") == pytest.approx(14.0)
        return
    assert len(found) == 2
    express = found[1]
    assert express.get(f"{SBM}joint-range") == holding
    assert express.get("target") == "S"
    all_pitch = {k: key_pitch(found[0], k) + key_pitch(express, k) for k in ("head", "chest")}
    assert all_pitch == {"head": pytest.approx(45.0), "chest": pytest.approx(14.0)}


def test_no_second_gaze_when_the_left_out_keys_are_not_biased(nvbg: NVBG) -> None:
    assert len(gazes(nvbg.expand('<gaze target="T" style="GWT_EyeHead_head_bowed"/>', "B"))) == 1
    assert len(gazes(nvbg.expand('<gaze target="T" style="GWT_EyeOnly_velocity_fast"/>', "B"))) == 1


def test_emitted_parameters_equal_the_distilled_composed_gwt(nvbg: NVBG) -> None:
    table = gwt_cli.table3_gwts()
    for h, t, v in itertools.product(*gwt_cli.TABLE3.values()):
        composed = gwt.compose([table[("head", h)], table[("torso", t)], table[("velocity", v)]])
        d = gwt.distill(composed)
        style = f"GWT_EyeHeadTorso_head_{h}_torso_{t}_velocity_{v}"
        (g,) = gazes(nvbg.expand(f'<gaze target="T" style="{style}"/>', "B"))
        assert key_pitch(g, "head") == pytest.approx(d.bias["HEAD"]["pitch"], abs=0.01)
        assert key_pitch(g, "chest") == pytest.approx(d.bias["CHEST"]["pitch"], abs=0.01)
        assert key_pitch(g, "back") == pytest.approx(d.bias["BACK"]["pitch"], abs=0.01)
        head_speed = float(g.get(f"{SBM}joint-speed").split()[0])
        neutral = gazes(nvbg.expand('<gaze target="T" style="GWT_EyeHeadTorso"/>', "B"))[0]
        base = float(neutral.get(f"{SBM}joint-speed").split()[0])
        assert head_speed / base == pytest.approx(d.speed_factor, rel=1e-3)


def test_bowed_head_opens_the_eye_limit_and_raised_opens_the_head_up_limit(nvbg: NVBG) -> None:
    (bowed,) = gazes(nvbg.expand('<gaze target="T" style="GWT_EyeHead_head_bowed"/>', "B"))
    assert float(bowed.find(f"{SBM}eyes").get("pitch-max")) > 45
    (raised,) = gazes(nvbg.expand('<gaze target="T" style="GWT_EyeHead_head_raised"/>', "B"))
    head = raised.find(f"{SBM}head")
    assert float(head.get("pitch")) < 0 and float(head.get("pitch-max")) == -float(
        head.get("pitch")
    )


def test_undeclared_sbm_prefix_is_accepted(nvbg: NVBG) -> None:
    text = nvbg.expand(
        '<bml id="x"><gaze target="T" style="GWT_EyeHead" sbm:handle="h"/></bml>', "B"
    )
    root = etree.fromstring(text)
    assert root.tag == "bml" and root.get("id") == "x"
    (g,) = list(root)
    assert g.tag == "gaze" and g.get(f"{SBM}handle") == "h"


def test_an_act_envelope_becomes_a_block_for_the_character(nvbg: NVBG) -> None:
    text = nvbg.expand('<act><bml><gaze target="T" style="GWT_EyeHead"/></bml></act>', "Brad")
    root = etree.fromstring(text)
    assert root.tag == "bml" and root.get("characterId") == "Brad"
    assert parse_block(text).behaviours[0].gaze.low == "NECK"


def test_a_bml_1_0_namespaced_block_keeps_its_namespace(nvbg: NVBG) -> None:
    ns = "http://www.bml-initiative.org/bml/bml-1.0"
    request = f'<bml xmlns="{ns}" id="b"><gaze id="g" target="T" style="GWT_EyeOnly"/></bml>'
    text = nvbg.expand(request, "Brad")
    (g,) = gazes(text)
    assert etree.QName(g).namespace == ns
    block = parse_block(text)
    assert (block.behaviours[0].gaze.low, block.behaviours[0].gaze.high) == ("EYES", "EYES")


def test_other_behaviours_and_attributes_pass_through(nvbg: NVBG) -> None:
    text = nvbg.expand(
        '<bml id="b7" characterId="Rachel"><speech id="s1"><text>Hi</text></speech>'
        '<gaze id="g" target="T" start="s1:end" style="GWT_EyeHead"/></bml>',
        "Brad",
    )
    root = etree.fromstring(text)
    assert root.get("id") == "b7" and root.get("characterId") == "Rachel"
    assert root.find("speech").findtext("text") == "Hi"
    assert gazes(text)[0].get("start") == "s1:end"
    assert gazes(text)[0].get("style") is None


@pytest.mark.parametrize(
    ("style", "message"),
    [
        ("GWT_EyeNose", 'unknown gaze class "EyeNose".*EyeOnly, EyeHead, EyeHeadTorso'),
        ("GWT_EyeHead_head_up", r'unknown style part "_head_up".*_head_<raised\|neutral\|bowed>'),
        ("GWT_EyeHead_head", "without a behaviour"),
        ("GWT_EyeHead_head_bowed_head_raised", "names head twice"),
        ("angry", 'unknown gaze style "angry".*GWT_<Class>'),
    ],
)
def test_unknown_styles_list_what_exists(nvbg: NVBG, style: str, message: str) -> None:
    with pytest.raises(NVBGError, match=message):
        nvbg.expand(f'<gaze target="T" style="{style}"/>', "B")


def test_bad_requests_are_clear_errors(nvbg: NVBG) -> None:
    with pytest.raises(NVBGError, match="needs a target"):
        nvbg.expand('<gaze style="GWT_EyeHead"/>', "B")
    with pytest.raises(NVBGError, match="not usable XML"):
        nvbg.expand("<gaze style=", "B")
    with pytest.raises(NVBGError, match=r"not usable XML.*DOCTYPE"):
        nvbg.expand('<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]><gaze>&e;</gaze>', "B")


def test_a_lone_surrogate_in_a_request_is_located(nvbg: NVBG) -> None:
    request = '<gaze target="blue\ud800box" style="GWT_EyeHead"/>'
    with pytest.raises(NVBGError) as expanded:
        nvbg.expand(request, "B")
    where = f"character {request.index(chr(0xD800)) + 1} is a lone surrogate U+D800"
    assert "not usable XML" in str(expanded.value) and where in str(expanded.value)
    act = f"<act>{request}</act>"
    with pytest.raises(NVBGError) as expressed:
        nvbg.vrexpress(f"vrExpress Rachel Brad m1 {act}")
    assert f"character {act.index(chr(0xD800)) + 1} is a lone surrogate" in str(expressed.value)


# --- vrExpress ------------------------------------------------------------------------------

VREXPRESS = (
    "vrExpress Rachel Brad 1378420464767-28-1 "
    '<?xml version="1.0" encoding="UTF-8"?>'
    '<act><participant id="Rachel" role="actor"/>'
    '<fml><turn start="take" end="give"/><affect type="neutral" target="addressee"/>'
    "<gaze target='addressee'>{reason}</gaze></fml>"
    '<bml><speech id="sp1" ref="rachel_great" type="application/ssml+xml">'
    'Great! <mark name="T1"/>Let us go.</speech></bml></act>'
)


@pytest.mark.parametrize(
    ("reason", "direction", "angle", "joint_range"),
    [
        ("planning_speech_look_at_hearer", "POLAR 0", "0", None),
        ("speaking", "POLAR 0", "0", None),
        ("", "POLAR 0", "0", None),
        ("planning_speech_hold_turn", "POLAR 260", "20", "NECK HEAD EYES"),
        ("planning", "POLAR 260", "20", "NECK HEAD EYES"),
        ("planning_speech_rejection", "POLAR 135", "20", "NECK HEAD EYES"),
        ("planning_speech_acceptance_reluctant", "POLAR 135", "20", "NECK HEAD EYES"),
        ("planning_speech_remembering", "POLAR 45", "20", "NECK HEAD EYES"),
    ],
)
def test_vrexpress_gaze_reasons_map_onto_focus_and_aversion(
    nvbg: NVBG, reason: str, direction: str, angle: str, joint_range: str | None
) -> None:
    speaker, msg_id, text = nvbg.vrexpress(VREXPRESS.format(reason=reason))
    assert (speaker, msg_id) == ("Rachel", "1378420464767-28-1")
    (g,) = gazes(text)
    assert g.get("target") == "Brad"
    assert (g.get("direction"), g.get("angle")) == (direction, angle)
    assert g.get(f"{SBM}joint-range") == joint_range
    block = parse_block(text)
    assert block.id == msg_id and block.character == "Rachel"
    speech = next(b for b in block.behaviours if b.speech is not None)
    assert "T1" in speech.speech.marks
    assert speech.speech.text.startswith("Great")


def test_vrexpress_errors(nvbg: NVBG) -> None:
    with pytest.raises(NVBGError, match=r'unknown FML gaze reason "daydreaming".*planning'):
        nvbg.vrexpress(VREXPRESS.format(reason="daydreaming"))
    with pytest.raises(NVBGError, match="expected 'vrExpress <speaker>"):
        nvbg.vrexpress("vrSpeak Rachel Brad m1 <act/>")


# --- rules directories and security ----------------------------------------------------------

XSL_HEAD = '<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform">'


def test_extra_rules_add_a_style(tmp_path: Path) -> None:
    (tmp_path / "mine.xsl").write_text(
        XSL_HEAD + "<xsl:template match=\"gaze[@style='Glance']\">"
        '<gaze id="{@id}" target="{@target}" sbm:joint-range="EYES" xmlns:sbm="http://ict.usc.edu"/>'
        "</xsl:template></xsl:stylesheet>"
    )
    nvbg = NVBG(tmp_path)
    (g,) = gazes(nvbg.expand('<gaze id="x" target="T" style="Glance"/>', "B"))
    assert g.get(f"{SBM}joint-range") == "EYES"
    # the shipped rules are still there
    assert gazes(nvbg.expand('<gaze target="T" style="GWT_EyeHead_head_bowed"/>', "B"))


def test_a_stylesheet_calling_document_is_refused(tmp_path: Path) -> None:
    secret = tmp_path / "secret.xml"
    secret.write_text("<s>TOPSECRET</s>")
    rules = tmp_path / "rules"
    rules.mkdir()
    (rules / "leak.xsl").write_text(
        XSL_HEAD + "<xsl:template match=\"gaze[@style='Leak']\">"
        f"<out><xsl:value-of select=\"document('{secret.as_uri()}')/s\"/></out>"
        "</xsl:template></xsl:stylesheet>"
    )
    nvbg = NVBG(rules)
    with pytest.raises(NVBGError, match=r"denied|refused") as info:
        nvbg.expand('<gaze target="T" style="Leak"/>', "B")
    assert "TOPSECRET" not in str(info.value)


# A stylesheet that reads a file of its own rules folder (the include resolver allows it),
# writes a file with exsl:document, or fetches a URL. Only XSLTAccessControl.DENY_ALL stops
# the first two; the third would otherwise meet the resolver, whose message differs.
SANDBOX_XSL = (
    '<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform" '
    'xmlns:exsl="http://exslt.org/common" extension-element-prefixes="exsl">'
    "<xsl:template match=\"gaze[@style='Read']\">"
    "<out><xsl:value-of select=\"document('secret.xml')/s\"/></out></xsl:template>"
    "<xsl:template match=\"gaze[@style='Write']\">"
    "<out><exsl:document href='{written}'><w>WRITTEN</w></exsl:document></out></xsl:template>"
    "<xsl:template match=\"gaze[@style='Fetch']\">"
    "<out><xsl:value-of select=\"document('http://127.0.0.1:9/x.xml')/s\"/></out>"
    "</xsl:template></xsl:stylesheet>"
)


@pytest.mark.parametrize(
    ("style", "denied"),
    [
        ("Read", r"read rights for .*secret\.xml denied"),
        ("Write", r"write rights for .*written\.xml denied"),
        ("Fetch", r"read rights for http://127\.0\.0\.1:9/x\.xml denied"),
    ],
    ids=["file-read", "file-write", "network"],
)
def test_the_sandbox_itself_denies_file_read_file_write_and_network(
    tmp_path: Path, style: str, denied: str
) -> None:
    rules = tmp_path / "rules"
    rules.mkdir()
    (rules / "secret.xml").write_text("<s>TOPSECRET</s>")
    written = tmp_path / "written.xml"
    (rules / "sandbox.xsl").write_text(SANDBOX_XSL.format(written=written.as_posix()))
    nvbg = NVBG(rules)
    # The access control's own words: neither the include resolver's "refused" nor silence.
    with pytest.raises(NVBGError, match=denied) as info:
        nvbg.expand(f'<gaze target="T" style="{style}"/>', "B")
    assert "TOPSECRET" not in str(info.value)
    assert not written.exists()


def test_an_include_outside_the_rules_directories_is_refused(tmp_path: Path) -> None:
    outside = tmp_path / "outside.xsl"
    outside.write_text(XSL_HEAD + "</xsl:stylesheet>")
    rules = tmp_path / "rules"
    rules.mkdir()
    (rules / "sneaky.xsl").write_text(
        XSL_HEAD + '<xsl:include href="../outside.xsl"/></xsl:stylesheet>'
    )
    with pytest.raises(NVBGError, match=r"include .*outside\.xsl.* refused"):
        NVBG(rules)
    (rules / "sneaky.xsl").write_text(
        XSL_HEAD + '<xsl:import href="http://example.com/x.xsl"/></xsl:stylesheet>'
    )
    with pytest.raises(NVBGError, match="refused"):
        NVBG(rules)


def test_a_missing_extra_directory_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(NVBGError, match="does not exist"):
        NVBG(tmp_path / "nope")


def test_vrexpress_reason_given_as_type_and_as_text(nvbg: NVBG) -> None:
    # NVBG's FML writes the reason as text, its gazereason as type: both may come, and must agree.
    both = VREXPRESS.replace("<gaze target='addressee'>", "<gaze target='addressee' type='{t}'>")
    (g,) = gazes(nvbg.vrexpress(both.format(t="planning", reason=" planning "))[2])
    assert (g.get("direction"), g.get("angle")) == ("POLAR 260", "20")
    (g,) = gazes(nvbg.vrexpress(both.format(t="planning_speech_remembering", reason=""))[2])
    assert g.get("direction") == "POLAR 45"
    with pytest.raises(
        NVBGError, match='reason given twice, as type="planning" and as text "speaking"; give one'
    ):
        nvbg.vrexpress(both.format(t="planning", reason="speaking"))


# --- requests the rules used to pass on as BML the parser drops or warns about ----------------


@pytest.mark.parametrize("style", ["GWT_EyeHead__head__bowed", "GWT_EyeHead_", "GWT__EyeHead"])
def test_a_style_with_an_empty_part_is_refused(nvbg: NVBG, style: str) -> None:
    with pytest.raises(NVBGError, match=f'style "{style}" has an empty part.*GWT_<Class>'):
        nvbg.expand(f'<gaze target="T" style="{style}"/>', "B")


@pytest.mark.parametrize("target", ["", "   "])
def test_a_blank_target_is_refused_like_a_missing_one(nvbg: NVBG, target: str) -> None:
    with pytest.raises(NVBGError, match='needs a target, target="name"'):
        nvbg.expand(f'<gaze target="{target}" style="GWT_EyeOnly_head_bowed"/>', "B")


def test_a_time_hint_cannot_override_the_styles_velocity(nvbg: NVBG) -> None:
    request = '<gaze target="T" sbm:time-hint="1" style="GWT_EyeHead_velocity_fast"/>'
    with pytest.raises(NVBGError, match=r"cannot take sbm:time-hint.*sbm:joint-speed"):
        nvbg.expand(request, "B")


def test_a_styled_fml_gaze_keeps_its_prev_target(nvbg: NVBG) -> None:
    fml = "<gaze target='addressee' prev_target='speaker' style='GWT_EyeOnly_head_bowed'/>"
    line = VREXPRESS.replace("<gaze target='addressee'>{reason}</gaze>", fml)
    text = nvbg.vrexpress(line)[2]
    main, express = gazes(text)
    assert main.get("target") == "Brad"
    # the left-out keys bow while still facing where they looked before: the speaker's own
    # prev_target name, mapped like the target
    assert express.get("id") == "fml_g1_express" and express.get("target") == "Rachel"
    assert not parse_block(text).warnings


def test_a_blank_fml_target_is_the_addressee(nvbg: NVBG) -> None:
    line = VREXPRESS.replace("<gaze target='addressee'>", "<gaze target=''>").format(reason="")
    (g,) = gazes(nvbg.vrexpress(line)[2])
    assert g.get("target") == "Brad"


def _key_settings(low: str, high: str, head: float, chest: float, back: float) -> dict:
    """The per-key settings the rules write for these biases: {element: {attribute: value}}."""
    main = (Path(__file__).parent.parent / "nvbg_xslt" / "nvbg.xsl").resolve().as_uri()
    wrapper = f"""<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform"
        xmlns:sbm="http://ict.usc.edu">
      <xsl:import href="{main}"/>
      <xsl:template match="/"><out><xsl:call-template name="gwt-key-settings">
        <xsl:with-param name="low" select="'{low}'"/>
        <xsl:with-param name="high" select="'{high}'"/>
        <xsl:with-param name="head" select="{head}"/>
        <xsl:with-param name="chest" select="{chest}"/>
        <xsl:with-param name="back" select="{back}"/>
      </xsl:call-template></out></xsl:template>
    </xsl:stylesheet>"""
    out = etree.XSLT(etree.XML(wrapper.encode()))(etree.XML(b"<in/>")).getroot()
    return {etree.QName(e).localname: {k: float(v) for k, v in e.attrib.items()} for e in out}


def test_the_rules_know_the_engines_default_pitch_limits() -> None:
    classes = etree.parse(str(Path(__file__).parent.parent / "nvbg_xslt" / "gwt_classes.xsl"))
    ns = {"gwt": "urn:gaze-realizer:gwt"}
    for key in classes.iterfind(".//gwt:key", ns):
        up, down = LIMITS[Key[key.get("name")]][:2]
        assert float(key.get("pitch-limit")) == up == down


@pytest.mark.parametrize(
    ("biases", "expected"),
    [
        # the paper's example: a bowed head opens its down limit to the bow
        ((45, 0, 0), {"head": {"pitch": 45, "pitch-min": 45}}),
        # a raised head over a bowed torso counters the torso's bow too
        (
            (-21, 14, 10),
            {
                "head": {"pitch": -21, "pitch-max": 45},
                "chest": {"pitch": 14, "pitch-min": 14},
                "back": {"pitch": 10},
            },
        ),
        # bowed over bowed: the head turns only 45 - 24 = 21 down of its chest (its own bow
        # suffices); the back's 10 is within its default 15 and is left alone
        (
            (45, 14, 10),
            {
                "head": {"pitch": 45, "pitch-min": 45},
                "chest": {"pitch": 14, "pitch-min": 14},
                "back": {"pitch": 10},
            },
        ),
        # a head bowed less than the torso under it turns up of its chest: that side opens
        (
            (5, 30, 10),
            {
                "head": {"pitch": 5, "pitch-max": 35},
                "chest": {"pitch": 30, "pitch-min": 30},
                "back": {"pitch": 10},
            },
        ),
        # small biases never narrow a default limit
        ((3, -2, 1), {"head": {"pitch": 3}, "chest": {"pitch": -2}, "back": {"pitch": 1}}),
    ],
)
def test_biased_keys_open_the_limit_on_the_side_they_turn(
    biases: tuple[float, float, float], expected: dict
) -> None:
    head, chest, back = biases
    settings = _key_settings("BACK", "HEAD", head, chest, back)
    assert settings == expected


def test_no_style_narrows_a_default_pitch_limit(nvbg: NVBG) -> None:
    for c, h, t, v in styles():
        style = f"GWT_{c}_head_{h}_torso_{t}_velocity_{v}"
        for g in gazes(nvbg.expand(f'<gaze target="T" style="{style}"/>', "B")):
            for el in g:
                if etree.QName(el).namespace != SBM[1:-1]:
                    continue
                default = LIMITS[Key[etree.QName(el).localname.upper()]][0]
                for side in ("pitch-min", "pitch-max"):
                    if el.get(side) is not None:
                        assert float(el.get(side)) > default, (style, side)
