"""The authors' reset, start power for start power, against their own 500-reset samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fibercouple.errors import DataFileError
from fibercouple.plots.start_powers import plot_start_powers
from fibercouple.studies.reset_samples import (
    AUTHORS_SAMPLES,
    compare_start_powers,
    read_authors_reset_samples,
    simulate_start_powers,
    summarize,
)


@pytest.fixture(scope="module")
def theirs(shared_data: Path) -> dict[str, np.ndarray]:
    return read_authors_reset_samples(shared_data / "resets" / "reset_tests_probabilities.csv")


def test_their_file_holds_five_samples_of_500(theirs: dict[str, np.ndarray]) -> None:
    assert {s.name for s in AUTHORS_SAMPLES} == set(theirs)
    assert all(sample.size == 500 for sample in theirs.values())
    assert np.median(theirs["move_power_up1"]) == pytest.approx(0.220, abs=5e-4)  # as their file's README says


def test_every_method_reproduces_their_distribution(theirs: dict[str, np.ndarray]) -> None:
    simulated: dict[tuple[str, ...], np.ndarray] = {}
    for sample in AUTHORS_SAMPLES:
        if sample.overrides not in simulated:
            simulated[sample.overrides] = simulate_start_powers(sample.overrides, 500, goal=0.85, seed=0)
        comparison = compare_start_powers(simulated[sample.overrides], theirs[sample.name])
        assert comparison.ks_pvalue >= 0.05, (sample.name, comparison)
        assert comparison.ours["median"] == pytest.approx(comparison.theirs["median"], abs=0.02)


def test_the_peak_reading_of_the_neutral_visit_is_rejected(theirs: dict[str, np.ndarray]) -> None:
    b = AUTHORS_SAMPLES[0]
    assert b.method == "B"
    peak = simulate_start_powers((*b.overrides, "reset.authors_neutral='peak'"), 300, goal=0.85, seed=0)
    comparison = compare_start_powers(peak, theirs[b.name])
    assert comparison.ks_pvalue < 1e-6 and comparison.ours["median"] > 0.35


def test_the_comparison_is_the_two_sample_ks_test() -> None:
    ours, theirs = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.35, 0.45, 0.55, 0.65])
    comparison = compare_start_powers(ours, theirs)
    assert comparison.ks_statistic == pytest.approx(0.75)  # at 0.4: ECDFs 1.0 and 0.25
    assert comparison.ours == summarize(ours)
    assert summarize(ours) == pytest.approx(
        {"n": 4, "min": 0.1, "p25": 0.175, "median": 0.25, "p75": 0.325, "max": 0.4}
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("reset_method,Energy\nB,0.2\n", r"no column \['Power'\]"),
        ("reset_method,Power\nB,0.2\nB,nan\n", r"line 3: Power='nan' is not a finite number"),
        ("reset_method,Power\nB,high\n", r"line 2: Power='high'"),
    ],
)
def test_a_bad_sample_file_is_refused(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "resets.csv"
    path.write_text(text)
    with pytest.raises(DataFileError, match=message):
        read_authors_reset_samples(path)
    with pytest.raises(DataFileError, match="no reset sample file"):
        read_authors_reset_samples(tmp_path / "missing.csv")


def test_the_box_plot_is_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    groups = {
        "B": {"authors": rng.uniform(0.2, 0.4, 50), "ours": rng.uniform(0.2, 0.4, 50)},
        "C": {"ours": rng.uniform(size=9)},
    }
    path = plot_start_powers(groups, tmp_path / "boxes" / "start.png", floor=0.184)
    assert path.stat().st_size > 0
