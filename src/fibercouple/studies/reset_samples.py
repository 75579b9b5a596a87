"""Start powers of the reset procedures, simulated and set beside the authors' own samples.

The authors measured the start power of 500 resets per method on their virtual testbed (their
``TQC_test_resets_diff_models.py``, published as ``reset_tests_probabilities.csv``: columns ``reset_method`` and
``Power``, among others). :data:`AUTHORS_SAMPLES` names each of their samples and the settings that run the same
reset here; :func:`simulate_start_powers` runs it, :func:`compare_start_powers` sets one sample beside the other
(quantiles and a two-sample Kolmogorov–Smirnov test).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from fibercouple.bench import make_guard, make_virtual_bench
from fibercouple.config import load_config
from fibercouple.env import ResetProcedure, ResetReport
from fibercouple.errors import DataFileError

_AUTHORS = "reset.method='authors'"


@dataclass(frozen=True)
class AuthorsSample:
    """One of the authors' reset samples and the settings that reproduce its reset here.

    :param name: the ``reset_method`` value in their file.
    :param method: the paper's letter (A, B or C).
    :param label: what the sample is, in words.
    :param short: the same in a few words, for a figure's axis.
    :param overrides: the config overrides of the same reset here.
    """

    name: str
    method: str
    label: str
    short: str
    overrides: tuple[str, ...]


#: Their five samples (their file's README): B with ±21 000, A with ±24 000 (an untrained and a 1e5-step TQC acted
#: between the resets, which their reset ignores), C at both radii.
AUTHORS_SAMPLES: tuple[AuthorsSample, ...] = (
    AuthorsSample(
        "move_power_up1",
        "B",
        "B: to neutral every reset, ±21 000",
        "B ±21k",
        (_AUTHORS, "reset.authors_radius_steps=21000", "reset.neutral_every_episodes=1"),
    ),
    AuthorsSample(
        "move_power_up10_0",
        "A",
        "A: neutral every 10, ±24 000, untrained agent",
        "A ±24k\nuntrained",
        (_AUTHORS, "reset.authors_radius_steps=24000", "reset.neutral_every_episodes=10"),
    ),
    AuthorsSample(
        "move_power_up10_100000",
        "A",
        "A: neutral every 10, ±24 000, agent after 1e5",
        "A ±24k\n1e5 steps",
        (_AUTHORS, "reset.authors_radius_steps=24000", "reset.neutral_every_episodes=10"),
    ),
    AuthorsSample(
        "interval21000",
        "C",
        "C: uniform box ±21 000",
        "C ±21k",
        ("reset.method='random_box'", "reset.box_half_width_steps=21000"),
    ),
    AuthorsSample(
        "interval24000",
        "C",
        "C: uniform box ±24 000",
        "C ±24k",
        ("reset.method='random_box'", "reset.box_half_width_steps=24000"),
    ),
)


def read_authors_reset_samples(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """The start powers per ``reset_method`` of a file shaped like the authors' ``reset_tests_probabilities.csv``.

    :raises DataFileError: the file is missing, has no ``reset_method`` or ``Power`` column, or a power is not a
        finite number.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"no reset sample file at {path}: expected a CSV with columns reset_method and Power")
    samples: dict[str, list[float]] = {}
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        missing = {"reset_method", "Power"} - set(reader.fieldnames or [])
        if missing:
            raise DataFileError(f"{path}: no column {sorted(missing)}; expected columns reset_method and Power")
        for line, row in enumerate(reader, start=2):
            try:
                power = float(row["Power"])
            except (TypeError, ValueError):
                power = float("nan")
            if not np.isfinite(power):
                raise DataFileError(f"{path}, line {line}: Power={row['Power']!r} is not a finite number")
            samples.setdefault(row["reset_method"], []).append(power)
    return {name: np.array(values) for name, values in samples.items()}


def simulate_resets(overrides: Sequence[str], resets: int, goal: float = 0.85, seed: int = 0) -> list[ResetReport]:
    """``resets`` resets in a row on the paper's testbed (N = 0) with ``overrides``: what each did.

    The reset procedure runs on its own, as in the authors' reset study: no agent acts in between (their reset
    starts from a fresh random position and ignores the previous episode). The bench and the procedure draw from
    two random sources seeded from ``seed``.
    """
    cfg = load_config(None, [*overrides, f"env.p_goal={goal}"])
    guard = make_guard(cfg, make_virtual_bench(cfg, np.random.default_rng(seed)))
    procedure = ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(seed + 1))
    return [procedure.run(guard, goal=goal) for _ in range(resets)]


def simulate_start_powers(
    overrides: Sequence[str], resets: int, goal: float = 0.85, seed: int = 0
) -> NDArray[np.float64]:
    """The start power of each of :func:`simulate_resets`' resets."""
    return np.array([report.power for report in simulate_resets(overrides, resets, goal, seed)])


@dataclass(frozen=True)
class SampleComparison:
    """Two samples of start powers side by side.

    :param ours: quantiles of the simulated sample (see :func:`summarize`).
    :param theirs: the same of the authors' sample.
    :param ks_statistic: the two-sample Kolmogorov–Smirnov statistic (the largest gap between the two ECDFs).
    :param ks_pvalue: its p-value (exact for these sizes).
    """

    ours: Mapping[str, float]
    theirs: Mapping[str, float]
    ks_statistic: float
    ks_pvalue: float


def summarize(sample: NDArray[np.float64]) -> dict[str, float]:
    """n, min, the quartiles and max of ``sample``."""
    p25, median, p75 = np.percentile(sample, [25, 50, 75])
    return {
        "n": float(sample.size),
        "min": float(sample.min()),
        "p25": float(p25),
        "median": float(median),
        "p75": float(p75),
        "max": float(sample.max()),
    }


def compare_start_powers(ours: NDArray[np.float64], theirs: NDArray[np.float64]) -> SampleComparison:
    """Quantiles of both samples and the two-sample KS test of one against the other."""
    test = stats.ks_2samp(ours, theirs)
    return SampleComparison(summarize(ours), summarize(theirs), float(test.statistic), float(test.pvalue))
