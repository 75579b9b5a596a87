"""The gymnasium environment, its reward, reset procedures and goal schedules."""

from fibercouple.env.fiber_env import ENV_ID, FiberCouplingEnv, make_env, round_half_away
from fibercouple.env.goals import ConstantGoal, GoalSchedule, LinearGoal, StepGoal, make_goal_schedule
from fibercouple.env.resets import ResetError, ResetProcedure, ResetReport
from fibercouple.env.reward import max_return, normalized_return, reward

__all__ = [
    "ENV_ID",
    "ConstantGoal",
    "FiberCouplingEnv",
    "GoalSchedule",
    "LinearGoal",
    "ResetError",
    "ResetProcedure",
    "ResetReport",
    "StepGoal",
    "make_env",
    "make_goal_schedule",
    "max_return",
    "normalized_return",
    "reward",
    "round_half_away",
]
