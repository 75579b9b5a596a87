from __future__ import annotations

import pytest

from fibercouple.env import ConstantGoal, LinearGoal, StepGoal, make_goal_schedule
from tests.conftest import make_cfg


def test_step_schedule_is_the_papers_staircase() -> None:
    schedule = StepGoal(start=0.85, final=0.9, raises=9, duration_steps=100_000)
    assert schedule.goal_at(0) == 0.85
    assert schedule.goal_at(9_999) == 0.85
    assert schedule.goal_at(10_000) == pytest.approx(0.85 + 0.05 / 9)
    assert schedule.goal_at(45_000) == pytest.approx(0.85 + 4 * 0.05 / 9)
    assert schedule.goal_at(90_000) == pytest.approx(0.9)
    assert schedule.goal_at(10**7) == pytest.approx(0.9)


def test_linear_schedule_is_capped_at_the_final_goal() -> None:
    schedule = LinearGoal(start=0.5, final=0.9, duration_steps=100_000)
    assert schedule.goal_at(0) == 0.5
    assert schedule.goal_at(50_000) == pytest.approx(0.7)
    assert schedule.goal_at(100_000) == pytest.approx(0.9)
    # The paper's code kept rising past 0.9 (to about 1.0, above the 0.92 peak): SPEC §1.6.
    assert schedule.goal_at(133_000) == pytest.approx(0.9)


def test_schedules_from_the_config() -> None:
    assert make_goal_schedule(make_cfg()) == ConstantGoal(0.85)
    s = make_goal_schedule(make_cfg("env.p_goal=0.9", "goal.schedule=step", "goal.start=0.85"))
    assert isinstance(s, StepGoal) and s.final == 0.9 and s.goal_at(100_000) == pytest.approx(0.9)
    lin = make_goal_schedule(
        make_cfg("env.p_goal=0.9", "goal.schedule=linear", "goal.start=0.8", "goal.duration_steps=10")
    )
    assert isinstance(lin, LinearGoal) and lin.goal_at(5) == pytest.approx(0.85)


def test_negative_steps_are_refused() -> None:
    with pytest.raises(ValueError, match="training_step=-1"):
        ConstantGoal(0.9).goal_at(-1)
