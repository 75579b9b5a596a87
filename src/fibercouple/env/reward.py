"""The paper's reward (§3, Table 2) and the normalised return used in its figures."""

from __future__ import annotations

import math

from fibercouple.config import Config, RewardConfig


def reward(
    power: float, t: int, horizon: int, p_fail: float, p_goal: float, p_min: float, constants: RewardConfig
) -> float:
    """R(P_t, t, T, P_fail, P_goal, P_min) of the paper's §3.

    :param power: P_t, the efficiency after the action.
    :param t: the step within the episode, starting at 1.
    :param horizon: T, the maximum episode length.

    Goal (P > P_goal): A_g((1−α_g)exp(−β_g1 t/T) + α_g exp(β_g2 P/P_goal));
    fail (P < P_fail): −A_f((1−α_f)exp(−β_f1 t/T) + α_f exp(−β_f2 P/P_fail));
    else: A_s/T ((1−α_s)exp(β_s(P − P_goal)) + α_s(P − P_min)).
    """
    c = constants
    if power > p_goal:
        return c.amp_goal * (
            (1 - c.alpha_goal) * math.exp(-c.beta_goal_time * t / horizon)
            + c.alpha_goal * math.exp(c.beta_goal_power * power / p_goal)
        )
    if power < p_fail:
        # P_fail = 0 leaves no fail region, so this branch is never reached with p_fail = 0.
        return -c.amp_fail * (
            (1 - c.alpha_fail) * math.exp(-c.beta_fail_time * t / horizon)
            + c.alpha_fail * math.exp(-c.beta_fail_power * power / p_fail)
        )
    return (c.amp_step / horizon) * (
        (1 - c.alpha_step) * math.exp(c.beta_step * (power - p_goal)) + c.alpha_step * (power - p_min)
    )


def max_return(peak_power: float, horizon: int, p_fail: float, p_goal: float, p_min: float, c: RewardConfig) -> float:
    """The largest possible return: the goal reached at t = 1 with the peak efficiency (the paper's §3).

    The paper's scripts used a peak of 0.92 on the virtual testbed and 0.93 in the lab (SPEC §1.4).
    """
    if peak_power <= p_goal:
        raise ValueError(f"peak_power={peak_power} must exceed p_goal={p_goal} for the goal to be reachable")
    return reward(peak_power, 1, horizon, p_fail, p_goal, p_min, c)


def normalizing_peak_power(cfg: Config) -> float:
    """The peak of the normaliser: ``train.normalization_peak_power``, or the testbed's amplitude."""
    return cfg.train.normalization_peak_power or cfg.testbed.amplitude


def run_max_return(cfg: Config, goal: float | None = None) -> float:
    """The normaliser of a run's returns at ``goal`` (default ``env.p_goal``): one definition for every figure."""
    env = cfg.env
    g = env.p_goal if goal is None else goal
    return max_return(normalizing_peak_power(cfg), env.max_episode_steps, env.p_fail, g, env.p_min, cfg.reward)


def normalized_return(
    episode_return: float, peak_power: float, horizon: int, p_fail: float, p_goal: float, p_min: float, c: RewardConfig
) -> float:
    """``episode_return`` divided by :func:`max_return`."""
    return episode_return / max_return(peak_power, horizon, p_fail, p_goal, p_min, c)
