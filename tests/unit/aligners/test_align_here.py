"""``align`` couples from where the mirrors are: nothing moves before the aligner's first move, none when coupled."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from fibercouple.aligners import make_aligner
from fibercouple.aligners.align import align_now
from fibercouple.cli import app
from fibercouple.env import make_env
from fibercouple.env.fiber_env import fiber_env
from tests.conftest import make_cfg

#: A table whose optimum is off the testbed's start (the paper's neutral), about P 0.4 away from it.
MISALIGNED = ("testbed.optimum_offset_steps=[9000, -8000, 7000, 9000]",)


class CountingBench:
    """Counts the moves that reach the bench, and keeps the counters before each."""

    def __init__(self, env: Any) -> None:
        self.bench = fiber_env(env).guard.bench
        self.before: list[list[int]] = []
        self._move = self.bench.move
        self.bench.move = self._counted  # type: ignore[method-assign]

    def _counted(self, steps: np.ndarray) -> Any:
        self.before.append(self.bench.positions_steps().tolist())
        return self._move(steps)


def test_align_makes_no_move_before_its_first_aligner_move_and_starts_at_the_benchs_counters() -> None:
    cfg = make_cfg(*MISALIGNED, "env.p_goal=0.85")
    env = make_env(cfg)
    counted = CountingBench(env)
    lines: list[str] = []
    start = counted.bench.positions_steps().tolist()
    result = align_now(env, make_aligner(cfg, np.random.default_rng(0)), 0.85, 3, seed=0, echo=lines.append)
    assert result.reached and result.moves >= 1
    assert counted.before[0] == start  # the aligner's first move is the first move of all
    shown = [int(v) for v in re.findall(r"m\d[xy] (-?\d+)", lines[0])]
    assert lines[0].startswith("start: P ") and shown == start  # the counters it printed are the bench's own
    assert len(counted.before) == result.moves  # and every move was the aligner's


def test_from_reset_runs_the_papers_reset_first() -> None:
    cfg = make_cfg(*MISALIGNED, "env.p_goal=0.85")
    env = make_env(cfg)
    counted = CountingBench(env)
    result = align_now(
        env, make_aligner(cfg, np.random.default_rng(0)), 0.85, 3, seed=0, echo=lambda s: None, from_reset=True
    )
    assert len(counted.before) > result.moves  # the reset moved before the aligner did


def test_a_table_at_the_goal_is_coupled_after_zero_moves_and_nothing_moves() -> None:
    cfg = make_cfg("env.p_goal=0.9")  # the testbed starts at its optimum, P 0.92
    env = make_env(cfg)
    counted = CountingBench(env)
    result = align_now(env, make_aligner(cfg, np.random.default_rng(0)), 0.9, 3, seed=0, echo=lambda s: None)
    assert result.reached and result.moves == 0 and result.episodes == 1 and counted.before == []


def test_align_command_says_where_it_starts_and_reports_zero_moves_on_a_coupled_table() -> None:
    runner = CliRunner()
    here = runner.invoke(app, ["align", "--goal", "0.9"])
    assert here.exit_code == 0, here.output
    assert "from where the mirrors are" in here.output and "after 0 moves" in here.output
    reset = runner.invoke(app, ["align", "--goal", "0.9", "--from-reset"])
    assert reset.exit_code == 0, reset.output
    assert "after the paper's reset" in reset.output and "after 0 moves" not in reset.output


def test_in_the_dark_the_papers_reset_finds_light_first() -> None:
    cfg = make_cfg("testbed.optimum_offset_steps=[40000, -40000, 40000, 40000]", "env.p_goal=0.85")
    env = make_env(cfg)
    lines: list[str] = []
    result = align_now(env, make_aligner(cfg, np.random.default_rng(0)), 0.85, 3, seed=0, echo=lines.append)
    assert "is below reset.neutral_below_power=0.09: the paper's reset first" in lines[0]
    found = float(re.match(r"start: P (\d\.\d+)", lines[1]).group(1))  # type: ignore[union-attr]
    assert found >= 0.09 and result.moves >= 1


def test_a_state_file_the_file_system_will_not_take_is_refused_before_anything_moves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno
    import tempfile

    def read_only(*args: Any, **kwargs: Any) -> Any:
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", read_only)
    result = CliRunner().invoke(app, ["align", "--goal", "0.85", "--state", str(tmp_path / "aligner.json")])
    assert result.exit_code == 2, result.output
    assert "--state" in result.output and "cannot be written (Read-only file system)" in result.output
    assert "nothing was moved" in result.output and "align:" not in result.output  # refused before the aligner ran
