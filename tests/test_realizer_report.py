"""`gaze-realizer report kinematics` writes the band table and its plots."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from realizer import kinematics
from server.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module", autouse=True)
def _matplotlib() -> None:
    if importlib.util.find_spec("matplotlib") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("matplotlib is missing: `make test` installs the report extra")
        pytest.skip("needs matplotlib (pip install 'gaze-realizer[report]')")


def test_the_report_writes_a_row_per_band_and_its_plots(tmp_path: Path) -> None:
    assert main(["report", "kinematics", "--profile", "human", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "kinematics.md").read_text(encoding="utf-8")
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert [row.split("|")[1].strip() for row in rows[1:]] == [b.code for b in kinematics.BANDS]
    assert all(("pass: " in row) != ("**fail**: " in row) for row in rows[1:])
    assert f"human {sum('pass: ' in r for r in rows[1:])} of {len(kinematics.BANDS)}" in table
    for name in ("saccade-velocity", "main-sequence", "head-torso-share", "blinks"):
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, name


def test_the_report_refuses_what_it_does_not_know(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["report", "dynamics", "--out", "x"])
    assert "kinematics" in capsys.readouterr().err
