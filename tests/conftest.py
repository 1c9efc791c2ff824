"""Shared test fixtures."""

from __future__ import annotations

import os
import subprocess
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

# A run of the suite passes or fails the same way every time: Hypothesis draws its examples
# from a fixed seed. HYPOTHESIS_PROFILE=explore draws new ones (and keeps failures found).
settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore")
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """The workplace's shared/ folder: named by GAZE_REALIZER_SHARED, else beside the checkout,
    else beside the local repository it was cloned from (a fresh clone in a temporary folder)."""
    if "GAZE_REALIZER_SHARED" in os.environ:
        return Path(os.environ["GAZE_REALIZER_SHARED"])
    beside = REPO.parent / "shared"
    if beside.is_dir():
        return beside
    origin = subprocess.run(
        ["git", "-C", str(REPO), "config", "--get", "remote.origin.url"],
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    if origin and "://" not in origin and not origin.startswith("git@"):
        cloned_from = Path(origin).expanduser().resolve().parent / "shared"
        if cloned_from.is_dir():
            return cloned_from
    return beside


@pytest.fixture(scope="session")
def conformance_dir() -> Path:
    """shared/bml-conformance/bml-1: the BMLRealizerTester cases, read in place."""
    path = shared_dir() / "bml-conformance" / "bml-1"
    if not path.is_dir():
        pytest.fail(f"BML conformance cases not found at {path}; set GAZE_REALIZER_SHARED")
    return path


@pytest.fixture
async def peer(server: Any) -> AsyncIterator[Any]:
    """A websocket client (test_integration_harness.Peer) of the module's `server` fixture."""
    from test_integration_harness import Peer, url_of

    p = await Peer.connect(url_of(server))
    yield p
    await p.close()


@pytest.fixture
def output_dir(request: pytest.FixtureRequest) -> Path:
    """Where a test leaves what a person may look at after the run (screenshots):
    `$GAZE_REALIZER_TEST_OUT/<test module>/`, by default out/tests/ of the checkout."""
    base = Path(os.environ.get("GAZE_REALIZER_TEST_OUT", REPO / "out" / "tests"))
    path = base / request.module.__name__.rsplit(".", 1)[-1]
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="session")
def nats_url() -> Any:
    """A NATS server with JetStream on loopback for the whole session (tests/cluster_harness.py);
    its URL."""
    from cluster_harness import start_broker

    nats = start_broker()
    yield nats.url
    nats.close()
