"""A warm tick of a big crowd takes its temporaries from the heap, with the C library's default
allocator: no fresh pages from the kernel (page faults) tick after tick."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

# 1,000 characters gazing with every key at a moving pawn (as `gaze-realizer bench --frames`
# builds its crowd): many of a tick's temporaries are over glibc's initial 128 KiB mmap
# threshold. Prints the minor page faults of 30 ticks after 20 of warm-up.
TICKS = """
import math, resource
from realizer.world import World
from server.bench import FRAME_GAZE

world = World(max_characters=1000)
world.set_pawn("target", (0.0, 1.5, 3.0))
for k in range(1000):
    world.add_character(f"c{k}", "smartbody", position=(2.0 * (k % 40), 0.0, -2.0 * (k // 40)))
    world.submit_bml(FRAME_GAZE, f"c{k}")

def tick(k):
    a = 2.0 * math.pi * k / 240.0
    world.set_pawn("target", (20.0 + 30.0 * math.sin(a), 1.6, 3.0 + 0.5 * math.cos(a)))
    world.tick()

for k in range(20):
    tick(k)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for k in range(20, 50):
    tick(k)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(**malloc_env: str) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run(
        [sys.executable, "-c", TICKS],
        capture_output=True,
        text=True,
        check=True,
        env={**env, **malloc_env},
    )
    return int(out.stdout)


@pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only"
)
def test_warm_ticks_reuse_the_heap_under_the_default_allocator() -> None:
    # glibc raises its mmap threshold to the largest block freed, so after the first ticks
    # every temporary fits in the heap the last tick freed.
    default = _faults()
    # With the threshold held at 128 KiB every big temporary comes as fresh pages: what the
    # default avoids, and the proof that these ticks allocate such blocks at all.
    held = _faults(MALLOC_MMAP_THRESHOLD_=str(128 * 1024))
    assert held > 30 * 20, held
    assert default < 30, (default, held)
