"""`gaze-realizer bench` prints its table and the final line (no timing is asserted)."""

from __future__ import annotations

import re

import pytest

from server.cli import main


def test_bench_prints_the_table_and_the_1000_line(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "--sizes", "1", "1000", "--warmup", "1", "--seconds", "0", "--rounds", "2"]
    code = main(argv)
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    rows = [line for line in out if re.match(r"^\s+\d+\s+\d+\.\d+\s+\d+\.\d+", line)]
    # Each size in both profiles, the default first.
    assert [(int(r.split()[0]), r.split()[-1]) for r in rows] == [
        (1, "human"),
        (1, "smartbody-2009"),
        (1000, "human"),
        (1000, "smartbody-2009"),
    ]
    # The share of a 60 Hz frame, then the profile.
    assert all(re.search(r"\d\.\d%\s+\S+$", r) for r in rows)
    ratios = [line for line in out if "human / smartbody-2009" in line]
    assert [line.split()[4] for line in ratios] == ["1", "1000"]
    assert all(re.search(r"characters: \d+\.\d\d \(median of 2\)$", line) for line in ratios)
    assert re.fullmatch(r"1000 characters: \d+\.\d{3} ms/tick", out[-1])
    assert sum(line.startswith("1000 characters:") for line in out) == 1


def test_bench_measures_one_profile_when_asked(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "--sizes", "1", "--warmup", "1", "--seconds", "0"]
    assert main([*argv, "--profile", "smartbody-2009"]) == 0
    out = capsys.readouterr().out
    assert "human" not in out and "smartbody-2009" in out


def test_bench_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--skeleton", "robot"]) == 2
    assert "robot" in capsys.readouterr().out
    assert main(["bench", "--sizes", "0"]) == 2
    assert main(["bench", "--rounds", "0"]) == 2
