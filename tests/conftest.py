"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """The workplace's shared/ folder: beside the checkout, or named by GAZE_REALIZER_SHARED."""
    return Path(os.environ.get("GAZE_REALIZER_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def conformance_dir() -> Path:
    """shared/bml-conformance/bml-1: the BMLRealizerTester cases, read in place."""
    path = shared_dir() / "bml-conformance" / "bml-1"
    if not path.is_dir():
        pytest.fail(f"BML conformance cases not found at {path}; set GAZE_REALIZER_SHARED")
    return path
