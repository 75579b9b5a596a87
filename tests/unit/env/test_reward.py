from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fibercouple.config import RewardConfig
from fibercouple.env import max_return, normalized_return, reward

C = RewardConfig()


def test_goal_at_the_first_step() -> None:
    # SPEC §1.4: P_goal 0.9, goal reached at t = 1 with P = 0.9 gives +178.2. The goal branch needs P > P_goal,
    # so the power is a hair above 0.9.
    expected = 100 * (0.5 * math.exp(-5 / 30) + 0.5 * math.exp(1 * 0.9 / 0.9))
    assert expected == pytest.approx(178.238, abs=1e-3)
    value = reward(0.9 + 1e-12, 1, 30, 0.05, 0.9, 0.2, C)
    assert value == pytest.approx(expected, rel=1e-9)


def test_goal_branch_needs_power_strictly_above_the_goal() -> None:
    at_goal = reward(0.9, 1, 30, 0.05, 0.9, 0.2, C)
    step_value = (10 / 30) * (0.1 * math.exp(0.0) + 0.9 * (0.9 - 0.2))
    assert at_goal == pytest.approx(step_value)


def test_fail_at_the_first_step_with_no_light() -> None:
    expected = -100 * (0.5 * math.exp(-5 / 30) + 0.5 * math.exp(0.0))
    assert expected == pytest.approx(-92.32, abs=1e-2)
    assert reward(0.0, 1, 30, 0.05, 0.9, 0.2, C) == pytest.approx(expected)


def test_fail_later_and_closer_to_the_threshold_costs_less() -> None:
    p = 0.04
    expected = -100 * (0.5 * math.exp(-5 * 20 / 30) + 0.5 * math.exp(-5 * p / 0.05))
    assert reward(p, 20, 30, 0.05, 0.9, 0.2, C) == pytest.approx(expected)
    assert reward(p, 20, 30, 0.05, 0.9, 0.2, C) > reward(p, 1, 30, 0.05, 0.9, 0.2, C)
    assert reward(0.049, 1, 30, 0.05, 0.9, 0.2, C) > reward(0.0, 1, 30, 0.05, 0.9, 0.2, C)


def test_step_reward() -> None:
    expected = (10 / 30) * (0.1 * math.exp(5 * (0.5 - 0.9)) + 0.9 * (0.5 - 0.2))
    assert expected == pytest.approx(0.0945, abs=1e-4)
    assert reward(0.5, 7, 30, 0.05, 0.9, 0.2, C) == pytest.approx(expected)


@pytest.mark.parametrize(("goal", "expected"), [(0.85, 191.65), (0.87, 187.94), (0.9, 182.85)])
def test_maximum_return_matches_the_papers_lab_normaliser(goal: float, expected: float) -> None:
    # SPEC §1.4: R_max = 50 (exp(−1/6) + exp(P_max/P_goal)) with P_max = 0.93 in the lab scripts.
    assert max_return(0.93, 30, 0.05, goal, 0.2, C) == pytest.approx(expected, abs=0.01)
    assert max_return(0.93, 30, 0.05, goal, 0.2, C) == pytest.approx(50 * (math.exp(-1 / 6) + math.exp(0.93 / goal)))
    assert normalized_return(expected, 0.93, 30, 0.05, goal, 0.2, C) == pytest.approx(1.0, abs=1e-4)


def test_unreachable_peak_is_refused() -> None:
    with pytest.raises(ValueError, match="peak_power"):
        max_return(0.8, 30, 0.05, 0.85, 0.2, C)


@given(st.floats(0.05, 0.85), st.integers(1, 30), st.floats(0.8500001, 1.0), st.integers(1, 30))
def test_reaching_the_goal_always_beats_any_step(p_step: float, t_step: int, p_goal: float, t_goal: int) -> None:
    assert reward(p_goal, t_goal, 30, 0.05, 0.85, 0.2, C) > reward(p_step, t_step, 30, 0.05, 0.85, 0.2, C)


@given(st.floats(0.0, 0.0499), st.integers(1, 30), st.floats(0.05, 0.85), st.integers(1, 30))
def test_failing_is_always_worse_than_staying(p_fail: float, t_fail: int, p_step: float, t_step: int) -> None:
    assert reward(p_fail, t_fail, 30, 0.05, 0.85, 0.2, C) < reward(p_step, t_step, 30, 0.05, 0.85, 0.2, C)


def test_one_normaliser_serves_the_episodes_the_evaluations_and_the_studies() -> None:
    from fibercouple.env import make_env
    from fibercouple.env.reward import run_max_return
    from fibercouple.studies.metrics import r_max
    from tests.conftest import make_cfg

    plain, peaked = make_cfg(), make_cfg("train.normalization_peak_power=0.93")
    assert run_max_return(peaked) > run_max_return(plain)  # a higher peak, a larger largest return
    for cfg in (plain, peaked):
        env = make_env(cfg)
        assert env.unwrapped.max_return(0.8) == run_max_return(cfg, 0.8)  # the training episodes' and the evaluations'
        assert env.unwrapped.max_return() == run_max_return(cfg) == r_max(cfg)  # and the study's
        env.close()
