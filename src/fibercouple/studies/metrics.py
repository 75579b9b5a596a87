"""A study's figures of merit, from the runs' step logs.

**The paper's metric** (SPEC §1.4), computed the paper's way so a curve can be set beside the paper's:

1. ``ep_rew_mean`` as SB3 logs it: the mean return of the last 100 episodes of the agent, written at the
   algorithm's ``log_interval`` (its registry entry, SB3's defaults, as the trainer calls ``learn``): when an
   off-policy algorithm ends its every 4th episode, and after every rollout of ``n_steps`` steps (PPO) or every 100
   rollouts (A2C), at the step count of that moment;
2. divided by R_max, the return of reaching the peak at t = 1 at the run's final goal (peak 0.92 on the testbed,
   ``train.normalization_peak_power`` if set);
3. smoothed per run with pandas' ``ewm(alpha=0.01)`` (mean and ``std``);
4. averaged over the runs of a group at steps rounded to 500, with the band ± 2σ of the combined variance
   ``mean(smoothed² + ewmstd²) − mean²``.

The paper smoothed TensorBoard exports that were downsampled to at most 1000 points; the step log has every point,
and a run of 1e5 steps at the paper's ~30-step episodes has about 800, so the two agree there; longer runs are not
downsampled here.

**The interquartile mean** (Agarwal et al. 2021, the ``rliable`` package) over the runs of a group, of the
unsmoothed normalised ``ep_rew_mean`` at a step (the last value logged at or before it), with 95 % stratified
bootstrap confidence intervals: what the RL literature recommends for a handful of seeds.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fibercouple.agents.registry import get_algorithm
from fibercouple.config import Config
from fibercouple.env.reward import run_max_return
from fibercouple.store.steplog import StepLog

#: SB3's window of ``ep_rew_mean`` (``stats_window_size``).
WINDOW_EPISODES = 100
EWM_ALPHA = 0.01
ROUND_STEPS = 500


def read_episodes(steplog: Path) -> pd.DataFrame:
    """The agent's own episodes of a run (no demonstrations or prior data): end step and return, in order."""
    log = StepLog(steplog)  # through the store: a log of an older layout is migrated first
    try:
        rows = log.query("SELECT episode, end_step, episode_return FROM episodes WHERE source IS NULL ORDER BY episode")
    finally:
        log.close()
    return pd.DataFrame(rows, columns=["episode", "end_step", "episode_return"])


def r_max(cfg: Config) -> float:
    """The paper's normaliser: the return of reaching the peak at t = 1 at the run's final goal."""
    return run_max_return(cfg)


def ep_rew_mean(episodes: pd.DataFrame, algo: str, n_steps: int | None = None) -> pd.DataFrame:
    """``ep_rew_mean`` at each of SB3's log points: columns ``step`` and ``value`` (see the module docstring)."""
    returns = episodes["episode_return"].to_numpy(dtype=float)
    ends = episodes["end_step"].to_numpy(dtype=np.int64)
    if len(returns) == 0:
        return pd.DataFrame({"step": np.array([], dtype=np.int64), "value": np.array([], dtype=float)})
    window = pd.Series(returns).rolling(WINDOW_EPISODES, min_periods=1).mean().to_numpy()
    spec = get_algorithm(algo)
    if not spec.off_policy:
        period = (n_steps or spec.n_steps or 1) * spec.log_interval
        steps = np.arange(period, int(ends[-1]) + 1, period, dtype=np.int64)
        done = np.searchsorted(ends, steps, side="right")  # episodes ended by each log point
        keep = done > 0  # SB3 logs no ep_rew_mean before the first episode ends
        return pd.DataFrame({"step": steps[keep], "value": window[done[keep] - 1]})
    index = np.arange(spec.log_interval - 1, len(returns), spec.log_interval)
    return pd.DataFrame({"step": ends[index], "value": window[index]})


def smooth(curve: pd.DataFrame, normaliser: float) -> pd.DataFrame:
    """One run's normalised curve with its ewm mean and std: ``step``, ``value``, ``smoothed``, ``ewmstd``."""
    value = curve["value"] / normaliser
    ewm = value.ewm(alpha=EWM_ALPHA)
    return pd.DataFrame(
        {"step": curve["step"], "value": value, "smoothed": ewm.mean(), "ewmstd": ewm.std().fillna(0.0)}
    )


def round_steps_for(run_steps: int) -> int:
    """The grid a group's curves are averaged on: the paper's 500 steps, or an eighth of a run too short for it.

    A run of fewer than 2000 steps (a smoke or reduced scale) would collapse onto one or two points of the paper's
    grid; its curve keeps about eight instead. Figures set beside the paper's come from runs long enough for 500.
    """
    return ROUND_STEPS if run_steps >= 4 * ROUND_STEPS else max(1, run_steps // 8)


def aggregate(curves: list[pd.DataFrame], round_steps: int = ROUND_STEPS) -> pd.DataFrame:
    """The paper's mean and ± 2σ band over the runs of one group.

    Columns: ``step`` (rounded to ``round_steps``, the paper's 500 by default), ``mean``, ``std``, ``lower``,
    ``upper``, ``runs`` (runs with a point there).
    """
    rows = []
    for k, curve in enumerate(curves):
        if len(curve):
            part = curve[["step", "smoothed", "ewmstd"]].copy()
            part["run"] = k
            rows.append(part)
    if not rows:
        return pd.DataFrame(columns=["step", "mean", "std", "lower", "upper", "runs"])
    points = pd.concat(rows, ignore_index=True)
    points["step"] = (np.round(points["step"] / round_steps) * round_steps).astype(np.int64)
    points["second_moment"] = points["smoothed"] ** 2 + points["ewmstd"] ** 2
    grouped = points.groupby("step")
    mean = grouped["smoothed"].mean()
    variance = (grouped["second_moment"].mean() - mean**2).clip(lower=0.0)
    std = np.sqrt(variance)
    return pd.DataFrame(
        {
            "step": mean.index.to_numpy(),
            "mean": mean.to_numpy(),
            "std": std.to_numpy(),
            "lower": (mean - 2 * std).to_numpy(),
            "upper": (mean + 2 * std).to_numpy(),
            "runs": grouped["run"].nunique().to_numpy(),
        }
    )


def value_at(curve: pd.DataFrame, step: int, column: str = "value") -> float:
    """The last value of ``column`` logged at or before ``step`` (NaN before the first)."""
    before = curve[curve["step"] <= step]
    return float(before[column].iloc[-1]) if len(before) else float("nan")


@dataclass(frozen=True)
class Interval:
    """A point estimate with its 95 % confidence interval."""

    value: float
    low: float
    high: float

    def text(self, spec: str = ".2f") -> str:
        """``value [low, high]``, or a dash when there is none."""
        if not np.isfinite(self.value):
            return "–"
        return f"{self.value:{spec}} [{self.low:{spec}}, {self.high:{spec}}]"


def iqm(scores: dict[str, np.ndarray], reps: int = 5000, seed: int = 0) -> dict[str, Interval]:
    """The interquartile mean of each group's scores (one per run) with 95 % stratified-bootstrap CIs (rliable).

    Groups whose scores are all NaN (no run got that far) give NaN.
    """
    from rliable import library as rly
    from rliable import metrics

    finite = {k: v[np.isfinite(v)].reshape(-1, 1) for k, v in scores.items()}
    usable = {k: v for k, v in finite.items() if len(v)}
    out = {k: Interval(float("nan"), float("nan"), float("nan")) for k in scores}
    if not usable:
        return out
    with warnings.catch_warnings():  # arch's notice that random_state will become a Generator
        warnings.simplefilter("ignore", FutureWarning)
        points, intervals = rly.get_interval_estimates(
            usable,
            lambda x: np.array([metrics.aggregate_iqm(x)]),
            reps=reps,
            random_state=np.random.RandomState(seed),
        )
    for k in usable:
        out[k] = Interval(float(points[k][0]), float(intervals[k][0, 0]), float(intervals[k][1, 0]))
    return out
