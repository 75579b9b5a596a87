from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fibercouple.agents.reports import evaluate_policy
from fibercouple.env import make_env
from fibercouple.episodes import HoldPolicy, OraclePolicy
from fibercouple.episodes.evaluation import evaluate_episodes, evaluate_shift, evaluate_until_goal
from tests.conftest import make_cfg

#: Large enough moves that the oracle reaches the peak from any start with P ≥ P_min in one step.
REACH = ["env.max_action_steps=60000", "safety.max_agent_step_steps=60000", "safety.max_reset_step_steps=60000"]


def _env(*overrides: str):  # type: ignore[no-untyped-def]
    env = make_env(make_cfg(*overrides))
    env.reset(seed=11)
    return env


def test_the_oracle_reaches_the_goal_in_one_step_every_time() -> None:
    result = evaluate_episodes(_env(*REACH), OraclePolicy(), 50)
    assert result.p_goal == 1.0 and result.p_fail == 0.0
    assert result.steps_to_goal == {"median": 1.0, "p75": 1.0, "p90": 1.0, "max": 1.0}
    assert result.mean_final_power == pytest.approx(0.92)
    assert all(r.end_time_s - r.start_time_s <= 0.3 + 60000 / 6000 for r in result.records)


def test_until_goal_with_the_oracle() -> None:
    env = _env(*REACH)
    result = evaluate_until_goal(env, OraclePolicy(), 20)
    summary = result.summary()
    assert summary["reached"] == 1.0 and summary["first_episode_success"] == 1.0
    assert summary["steps_to_goal"] == {"median": 1.0, "p75": 1.0, "p90": 1.0, "max": 1.0}
    assert summary["resets"]["max"] == 0
    # One move per try, timed on the bench's clock: the overhead plus the longest axis' travel.
    for t in result.tries:
        assert 0.3 < t.seconds_to_goal <= 0.3 + 60000 / 6000
    rows = np.array(result.rows)
    assert set(rows[:, 0]) == set(range(20)) and np.all(rows[:, 1] == 0)
    assert np.all(rows[rows[:, 2] == 0][:, 3] >= 0.2)  # every try starts at P_0 ≥ P_min


def test_until_goal_counts_resets_and_gives_up() -> None:
    # Holding still never reaches the goal: every episode is truncated and the try gives up.
    result = evaluate_until_goal(_env("env.max_episode_steps=3"), HoldPolicy(), 2, max_episodes_per_try=4)
    assert [t.reached for t in result.tries] == [False, False]
    assert [t.resets for t in result.tries] == [3, 3]
    assert math.isnan(result.summary()["seconds_to_goal"]["median"])


def test_holding_still_keeps_the_start_power() -> None:
    result = evaluate_episodes(_env("env.max_episode_steps=5"), HoldPolicy(), 10)
    assert result.p_goal == 0.0 and result.p_fail == 0.0
    assert all(r.outcome == "truncated" and r.steps == 5 for r in result.records)
    assert result.mean_final_power == pytest.approx(np.mean([r.start_power for r in result.records]))


def test_shift_protocol_moves_the_optimum() -> None:
    env = _env(*REACH)
    results = evaluate_shift(env, OraclePolicy(), 10, np.random.default_rng(0))
    assert [r.k for r in results] == [0, 1, 2, 3, 4]
    assert all(r.p_goal == 1.0 for r in results)  # the oracle knows where the optimum went
    assert np.array_equal(env.unwrapped.bench.optimum_steps(), env.unwrapped.bench.coupling.centre_steps)


def test_reports_are_written(tmp_path: Path) -> None:
    cfg = make_cfg(*REACH)
    report = evaluate_policy(cfg, OraclePolicy(), "until-goal", tmp_path, step=5, tries=5)
    names = sorted(p.name for p in report.files)
    assert names == [
        "until-goal-step5-tries.csv",
        "until-goal-step5.csv",
        "until-goal-step5.json",
        "until-goal-step5.png",
    ]
    assert json.loads((tmp_path / "until-goal-step5.json").read_text())["first_episode_success"] == 1.0
    assert "reached 100%" in report.table
    assert (tmp_path / "until-goal-step5.csv").read_text().startswith("try,reset_number,time_in_s,Power")

    class SevenWide(OraclePolicy):
        @property
        def observation_shape(self) -> tuple[int, ...]:
            return (7,)

    with pytest.raises(ValueError, match="observes shape"):
        evaluate_policy(cfg, SevenWide(), "episodes", tmp_path)


def test_an_evaluation_that_never_reaches_the_goal_writes_strict_json(tmp_path: Path) -> None:
    cfg = make_cfg("env.max_episode_steps=3")
    evaluate_policy(cfg, HoldPolicy(), "episodes", tmp_path, episodes=2)
    saved = json.loads((tmp_path / "episodes-step0.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert saved["p_goal"] == 0.0 and saved["steps_to_goal"]["median"] is None


def test_the_until_goal_plot_shows_every_plotted_try_to_its_end() -> None:
    from fibercouple.plots.power_curves import time_axis_end

    rows = [(0, 0, 0.0, 0.2), (0, 0, 12.0, 0.9), (1, 0, 0.0, 0.1), (1, 1, 95.0, 0.3), (1, 1, 126.8, 0.9)]
    data = np.asarray(rows, dtype=float)
    end = time_axis_end(data, tries=10)
    assert end is not None and end >= 126.8  # a slow try's success is on the plot, not cut at 30 s
    end_first = time_axis_end(data, tries=1)
    assert end_first is not None and 12.0 <= end_first < 30.0
