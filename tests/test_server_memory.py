"""The allocator setup every subcommand runs (server.memory): big temporaries are reused."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import types

import pytest

# Allocates and frees arrays of 0.25 to 4 MiB as a crowd's tick does, then prints how many
# page faults the last 30 rounds took (after 10 rounds of warm-up).
CHURN = """
import resource, sys
import numpy as np
from server import memory
tuned = memory.tune_allocator() if sys.argv[1] == "tuned" else None
sizes = [2**k * 65536 for k in range(2, 7)] * 4

def churn():
    arrays = [np.ones(n // 8) for n in sizes]
    total = sum(float(a[-1]) for a in arrays)
    del arrays
    return total

for _ in range(10):
    churn()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(30):
    churn()
print(tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> tuple[str, int]:
    out = subprocess.run(
        [sys.executable, "-c", CHURN, mode], capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0], int(out[1])


@pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only"
)
def test_with_the_allocator_tuned_a_ticks_big_temporaries_cost_no_page_faults() -> None:
    untuned_flag, untuned = _faults("default")
    tuned_flag, tuned = _faults("tuned")
    assert (untuned_flag, tuned_flag) == ("None", "True")
    # 30 rounds of 20 arrays of 1.3 MiB on average: about 10,000 faults when every array comes
    # fresh from the kernel; a reused heap takes (almost) none.
    assert untuned > 1000, untuned
    assert tuned < untuned / 20, (tuned, untuned)


def test_thresholds_the_user_set_are_left_alone() -> None:
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "131072"}
    code = "from server import memory; print(memory.tune_allocator())"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip() == "False"


def test_the_console_command_tunes_the_allocator_before_its_subcommand_runs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from server import cli, memory

    calls: list[str] = []
    probe = types.ModuleType("probe_command")
    probe.add_arguments = lambda parser: None
    probe.run = lambda args: calls.append("ran") or 0
    monkeypatch.setitem(sys.modules, "probe_command", probe)
    monkeypatch.setattr(cli, "COMMANDS", (*cli.COMMANDS, ("probe", "probe_command", "a probe")))
    monkeypatch.setattr(memory, "tune_allocator", lambda: calls.append("tuned") or True)
    assert cli.main(["probe"]) == 0
    assert calls == ["tuned", "ran"]
