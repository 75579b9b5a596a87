"""The paper's metric and the IQM, on hand-made step logs, against values computed by hand."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fibercouple.store.steplog import StepLog
from fibercouple.studies import metrics
from tests.conftest import make_cfg


def _episodes(ends: list[int], returns: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"episode": range(len(ends)), "end_step": ends, "episode_return": returns})


def test_off_policy_log_points_every_4th_episode_over_the_last_100() -> None:
    returns = [float(k) for k in range(1, 121)]  # episode k (1-based) returns k
    ends = [10 * k for k in range(1, 121)]
    curve = metrics.ep_rew_mean(_episodes(ends, returns), "tqc")
    assert curve["step"].tolist()[:3] == [40, 80, 120]  # after episodes 4, 8, 12, at the step count then
    assert len(curve) == 30
    assert curve["value"].iloc[0] == pytest.approx((1 + 2 + 3 + 4) / 4)
    # at episode 120 the window is episodes 21..120
    assert curve["value"].iloc[-1] == pytest.approx(sum(range(21, 121)) / 100)


def test_on_policy_log_points_after_each_rollout() -> None:
    ends = [700, 1500, 2100, 3000, 4500]
    returns = [1.0, 2.0, 3.0, 4.0, 5.0]
    curve = metrics.ep_rew_mean(_episodes(ends, returns), "ppo", n_steps=1000)
    # log points at 1000, 2000, 3000, 4000 steps: the episodes ended by then
    assert curve["step"].tolist() == [1000, 2000, 3000, 4000]
    assert curve["value"].tolist() == pytest.approx([1.0, 1.5, 2.5, 2.5])
    a2c = metrics.ep_rew_mean(_episodes(ends, returns), "a2c")  # n_steps 5 × 100 rollouts: every 500 steps
    assert a2c["step"].tolist()[:2] == [1000, 1500]  # nothing logged at 500: no episode had ended


def test_smoothing_is_pandas_ewm_with_alpha_001() -> None:
    curve = pd.DataFrame({"step": [4, 8, 12], "value": [10.0, 20.0, 40.0]})
    smoothed = metrics.smooth(curve, normaliser=10.0)
    # adjusted ewm: weights (1-α)^i, α = 0.01, on the normalised values 1, 2, 4
    w = np.array([0.99**2, 0.99, 1.0])
    x = np.array([1.0, 2.0, 4.0])
    mean = (w * x).sum() / w.sum()
    assert smoothed["value"].tolist() == [1.0, 2.0, 4.0]
    assert smoothed["smoothed"].iloc[-1] == pytest.approx(mean)
    assert smoothed["smoothed"].iloc[0] == 1.0
    assert smoothed["ewmstd"].iloc[0] == 0.0  # undefined for one point: no band there


def test_aggregate_rounds_steps_and_combines_variances() -> None:
    a = pd.DataFrame({"step": [490, 1010], "smoothed": [0.2, 0.4], "ewmstd": [0.0, 0.1]})
    b = pd.DataFrame({"step": [520, 980], "smoothed": [0.4, 0.6], "ewmstd": [0.0, 0.3]})
    stats = metrics.aggregate([a, b])
    assert stats["step"].tolist() == [500, 1000]
    assert stats["mean"].tolist() == pytest.approx([0.3, 0.5])
    # step 1000: mean(s² + σ²) − mean² = ((0.16 + 0.01) + (0.36 + 0.09))/2 − 0.25 = 0.06
    assert stats["std"].iloc[1] == pytest.approx(math.sqrt(0.06))
    assert stats["upper"].iloc[1] == pytest.approx(0.5 + 2 * math.sqrt(0.06))
    # step 500: ((0.04) + (0.16))/2 − 0.09 = 0.01
    assert stats["lower"].iloc[0] == pytest.approx(0.3 - 2 * 0.1)
    assert stats["runs"].tolist() == [2, 2]


def test_r_max_is_the_papers() -> None:
    # SPEC §1.4: R_max = 50 (exp(−1/6) + exp(P_max/P_goal)); 191.65 at 0.85 and 182.85 at 0.9 with P_max 0.93
    assert metrics.r_max(make_cfg("train.normalization_peak_power=0.93")) == pytest.approx(191.65, abs=0.01)
    assert metrics.r_max(make_cfg("train.normalization_peak_power=0.93", "env.p_goal=0.9")) == pytest.approx(
        182.85, abs=0.01
    )
    assert metrics.r_max(make_cfg()) == pytest.approx(50 * (math.exp(-1 / 6) + math.exp(0.92 / 0.85)))


def test_the_step_log_is_read_without_demonstrations(tmp_path: Path) -> None:
    log = StepLog(tmp_path / "steps.sqlite")
    for k, source in enumerate([None, "demo:quadratic", None]):
        row = dict.fromkeys(("start_power", "end_power", "goal", "normalized_return", "reset_moves", "reset_s"), 0.0)
        row.update(steps=10, outcome="goal", reset_phases="", time_s=0.0)
        log.log_episode(
            episode=k, start_step=10 * k + 1, end_step=10 * k + 10, episode_return=float(k), source=source, **row
        )
    log.close()
    episodes = metrics.read_episodes(tmp_path / "steps.sqlite")
    assert episodes["episode_return"].tolist() == [0.0, 2.0]
    assert episodes["end_step"].tolist() == [10, 30]


def test_iqm_with_bootstrap_intervals() -> None:
    scores = {"a": np.array([1.0, 2.0, 3.0, 4.0]), "b": np.array([np.nan, np.nan]), "c": np.array([5.0])}
    result = metrics.iqm(scores, reps=500)
    assert result["a"].value == pytest.approx(2.5)  # the mean of the middle half: (2 + 3) / 2
    assert result["a"].low <= 2.5 <= result["a"].high and result["a"].low < result["a"].high
    assert math.isnan(result["b"].value) and result["b"].text() == "–"
    assert result["c"].value == 5.0
    assert metrics.iqm(scores, reps=500)["a"] == result["a"]  # seeded


def test_value_at_takes_the_last_point_logged() -> None:
    curve = pd.DataFrame({"step": [100, 200, 300], "value": [1.0, 2.0, 3.0]})
    assert metrics.value_at(curve, 250) == 2.0
    assert metrics.value_at(curve, 300) == 3.0
    assert math.isnan(metrics.value_at(curve, 50))


def _log(path: Path, returns: list[float], episode_steps: int = 250) -> Path:
    log = StepLog(path)
    row = dict.fromkeys(("start_power", "end_power", "goal", "normalized_return", "reset_moves", "reset_s"), 0.0)
    row.update(steps=episode_steps, outcome="truncated", reset_phases="", time_s=0.0, source=None)
    for k, value in enumerate(returns):
        log.log_episode(
            episode=k, start_step=k * episode_steps + 1, end_step=(k + 1) * episode_steps, episode_return=value, **row
        )
    log.close()
    return path


def test_the_papers_metric_end_to_end_on_hand_made_step_logs(tmp_path: Path) -> None:
    """Two runs of 8 episodes of 250 steps: SB3 logs ep_rew_mean at steps 1000 and 2000 (episodes 4 and 8)."""
    cfg = make_cfg()
    r_max = metrics.r_max(cfg)
    runs = {"a": [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0], "b": [0.0] * 4 + [100.0] * 4}
    curves = []
    for name, returns in runs.items():
        episodes = metrics.read_episodes(_log(tmp_path / f"{name}.sqlite", returns))
        curves.append(metrics.smooth(metrics.ep_rew_mean(episodes, "sac"), r_max))
    # by hand: x1 = mean of episodes 1-4, x2 = mean of 1-8, over R_max; ewm(α = 0.01) with weights 0.99, 1
    w = np.array([0.99, 1.0])
    expected = {}
    for name, returns in runs.items():
        x = np.array([np.mean(returns[:4]), np.mean(returns)]) / r_max
        mean = (w * x).sum() / w.sum()
        biased = (w * (x - mean) ** 2).sum() / w.sum()
        std = math.sqrt(biased * w.sum() ** 2 / (w.sum() ** 2 - (w**2).sum()))  # pandas' bias correction
        expected[name] = (x[0], mean, std)
    for curve, name in zip(curves, runs, strict=True):
        assert curve["step"].tolist() == [1000, 2000]
        assert curve["smoothed"].tolist() == pytest.approx([expected[name][0], expected[name][1]])
        assert curve["ewmstd"].iloc[1] == pytest.approx(expected[name][2])
    stats = metrics.aggregate(curves)
    at_2000 = stats[stats["step"] == 2000].iloc[0]
    m = [expected[n][1] for n in runs]
    s = [expected[n][2] for n in runs]
    mean = np.mean(m)
    std = math.sqrt(np.mean([mi**2 + si**2 for mi, si in zip(m, s, strict=True)]) - mean**2)
    assert at_2000["mean"] == pytest.approx(mean)
    assert (at_2000["lower"], at_2000["upper"]) == pytest.approx((mean - 2 * std, mean + 2 * std))
