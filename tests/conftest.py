"""Shared fixtures: the paper lab's calibration data (beside the project, never copied into it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from fibercouple.config import Config, load_config

#: ``../shared/data`` beside the project's root, or the folder named by FIBERCOUPLE_SHARED_DATA.
SHARED_DATA = Path(os.environ.get("FIBERCOUPLE_SHARED_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")
AXES_FILES = ("xm1", "ym1", "xm2", "ym2")  # the files' names for the paper's axes m1x, m1y, m2x, m2y


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"the paper's calibration data is not at {SHARED_DATA} (set FIBERCOUPLE_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture
def cfg() -> Config:
    """The paper's defaults."""
    return Config()


def make_cfg(*overrides: str) -> Config:
    return load_config(None, list(overrides))
