"""Tests run on Warp's CPU device (DESIGN.md, tests)."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # the NumPy references in tests/reference.py

from warpfibre.runtime import init_warp  # noqa: E402

init_warp()

DEVICE = os.environ.get("WARPFIBRE_TEST_DEVICE", "cpu")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def device():
    return DEVICE
