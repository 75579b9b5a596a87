"""Shared fixtures: the paper lab's calibration data (beside the project, never copied into it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One torch thread per test process, set before torch loads: the suite runs in two processes (pytest-xdist) on two
# cores, and oversubscribed torch threads spin instead of working.
os.environ.setdefault("OMP_NUM_THREADS", "1")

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


@pytest.fixture(scope="session", autouse=True)
def _table_locks_of_this_session(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The table's locks and journal in folders of this test session (subprocesses inherit them), not the machine's."""
    os.environ["FIBERCOUPLE_LOCK_DIR"] = str(tmp_path_factory.mktemp("locks"))
    os.environ["FIBERCOUPLE_JOURNAL"] = str(tmp_path_factory.mktemp("journal") / "table-journal.jsonl")


def default_ctrl_c() -> None:
    """A subprocess's ``preexec_fn``: Ctrl-C raises KeyboardInterrupt in it even when this process was started with
    SIGINT ignored (a background job of a non-interactive shell), which Python would otherwise pass on."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Command:
    """A ``fibercouple`` command in a subprocess, its output read line by line as it comes; Ctrl-C reaches it."""

    def __init__(self, *args: str) -> None:
        import subprocess
        import sys

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fibercouple.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=default_ctrl_c,
        )
        self.lines: list[str] = []

    def read_until(self, text: str) -> None:
        """Read lines until one contains ``text``; fails with the output if the command ends first."""
        assert self.proc.stdout is not None
        while not any(text in line for line in self.lines):
            self.lines.append(self.proc.stdout.readline())
            assert self.lines[-1] or self.proc.poll() is None, "".join(self.lines)

    def interrupt(self, timeout_s: float = 60.0, signum: int | None = None) -> str:
        """Send Ctrl-C (or ``signum``, e.g. SIGTERM), wait for the end; the whole output."""
        import signal

        self.proc.send_signal(signal.SIGINT if signum is None else signum)
        return "".join(self.lines) + self.proc.communicate(timeout=timeout_s)[0]
