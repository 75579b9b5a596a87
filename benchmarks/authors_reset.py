"""Start powers of ``reset.method = "authors"`` beside the authors' own 500-reset samples.

Usage: python benchmarks/authors_reset.py [--resets 500] [--seeds 5] [--goal 0.85]
    [--data ../shared/data/resets/reset_tests_probabilities.csv] [--out benchmarks/results/authors_reset.json]
    [--figure benchmarks/results/authors_reset.png]

For each of the authors' samples (B: neutral every reset, ±21 000; A: every 10 resets, ±24 000, with an untrained
and a trained agent between the resets, which their reset ignores; C: the uniform box at ±21 000 and ±24 000), the
same reset runs here, reset after reset on the paper's testbed (N = 0), and the two samples are set side by side:
n, min, quartiles, and a two-sample Kolmogorov–Smirnov test, on seed 0 and its p-value over ``--seeds`` seeds
(median and range). Then the readings of the authors' unpublished neutral visit that were rejected, and the
radius of their training scripts (±109 227), which has no sample of theirs. The figure is their appendix's box plot
of start powers (Fig. 8a), both sources side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from fibercouple.plots.start_powers import plot_start_powers
from fibercouple.studies.reset_samples import (
    AUTHORS_SAMPLES,
    compare_start_powers,
    read_authors_reset_samples,
    simulate_resets,
    simulate_start_powers,
    summarize,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("FIBERCOUPLE_SHARED_DATA") or ROOT.parent / "shared" / "data")
#: The neutral visit's readings that were tried and rejected (the chosen one is the default, "random").
REJECTED = {"peak": "reset.authors_neutral='peak'"}
FLOOR = 0.2 * 0.92  # the authors' climb ends at P/0.92 >= P_min


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resets", type=int, default=500)
    parser.add_argument("--seeds", type=int, default=5, help="seeds for the KS p-value's spread (seed 0 is the table)")
    parser.add_argument("--goal", type=float, default=0.85)
    parser.add_argument("--data", type=Path, default=DATA / "resets" / "reset_tests_probabilities.csv")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/authors_reset.json"))
    parser.add_argument("--figure", type=Path, default=Path("benchmarks/results/authors_reset.png"))
    args = parser.parse_args()
    theirs = read_authors_reset_samples(args.data)
    cache: dict[tuple[tuple[str, ...], int], np.ndarray] = {}

    def ours(overrides: tuple[str, ...], seed: int) -> np.ndarray:
        if (overrides, seed) not in cache:
            cache[overrides, seed] = simulate_start_powers(overrides, args.resets, args.goal, seed)
        return cache[overrides, seed]

    print(f"start powers: {args.resets} resets per sample here (P_goal {args.goal}), the authors' file {args.data}")
    header = f"{'sample':<48} {'source':<8} {'n':>4} {'min':>6} {'p25':>6} {'median':>6} {'p75':>6}"
    print(f"{header} {'KS':>6} {'p':>6}  p over {args.seeds} seeds")
    rows, groups = [], {}
    for sample in AUTHORS_SAMPLES:
        comparison = compare_start_powers(ours(sample.overrides, 0), theirs[sample.name])
        pvalues = [
            compare_start_powers(ours(sample.overrides, s), theirs[sample.name]).ks_pvalue for s in range(args.seeds)
        ]
        spread = f"{np.median(pvalues):.2f} ({min(pvalues):.2f}–{max(pvalues):.2f})"
        for source, q in (("authors", comparison.theirs), ("ours", comparison.ours)):
            line = f"{sample.label:<48} {source:<8} {int(q['n']):>4} {q['min']:>6.3f} {q['p25']:>6.3f}"
            line += f" {q['median']:>6.3f} {q['p75']:>6.3f}"
            if source == "ours":
                line += f" {comparison.ks_statistic:>6.3f} {comparison.ks_pvalue:>6.3f}  {spread}"
            print(line)
        rows.append(
            {
                "sample": sample.name,
                "label": sample.label,
                "overrides": list(sample.overrides),
                "theirs": dict(comparison.theirs),
                "ours": dict(comparison.ours),
                "ks_statistic": comparison.ks_statistic,
                "ks_pvalue": comparison.ks_pvalue,
                "ks_pvalue_over_seeds": pvalues,
            }
        )
        groups[sample.short] = {"authors": theirs[sample.name], "fibercouple": ours(sample.overrides, 0)}

    print("\nrejected readings of the neutral visit (seed 0):")
    rejected = []
    for reading, override in REJECTED.items():
        for sample in AUTHORS_SAMPLES:
            if sample.method == "C":
                continue  # the box never visits neutral
            comparison = compare_start_powers(ours((*sample.overrides, override), 0), theirs[sample.name])
            print(
                f"  {reading:<6} {sample.label:<48} median {comparison.ours['median']:.3f} (theirs "
                f"{comparison.theirs['median']:.3f}), KS {comparison.ks_statistic:.3f}, p {comparison.ks_pvalue:.1e}"
            )
            rejected.append(
                {
                    "reading": reading,
                    "sample": sample.name,
                    "median": comparison.ours["median"],
                    "ks_statistic": comparison.ks_statistic,
                    "ks_pvalue": comparison.ks_pvalue,
                }
            )

    started = time.perf_counter()
    reports = simulate_resets(("reset.method='authors'", "reset.authors_radius_steps=109227"), args.resets, args.goal)
    wall = time.perf_counter() - started
    training = summarize(np.array([r.power for r in reports]))
    training["median_moves"] = float(np.median([r.moves for r in reports]))
    training["median_draws"] = float(np.median([r.neutral_visits for r in reports]))
    training["wall_s_per_reset"] = wall / args.resets
    print(
        f"\nthe authors' training radius ±109 227 (no sample of theirs): median {training['median']:.3f}, "
        f"p25 {training['p25']:.3f}, p75 {training['p75']:.3f}, min {training['min']:.3f}; a reset takes a median of "
        f"{training['median_draws']:.0f} fresh draws and {training['median_moves']:.0f} moves "
        f"({training['wall_s_per_reset']:.2f} s of wall time each here)"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = {"resets": args.resets, "goal": args.goal, "samples": rows, "rejected": rejected, "r109227": training}
    args.out.write_text(json.dumps(result, indent=2))
    plot_start_powers(
        groups,
        args.figure,
        title="start powers: the authors' samples and this reset",
        floor=FLOOR,
        floor_label=f"P_min · 0.92 = {FLOOR:.3f}",
    )
    print(f"written: {args.out}, {args.figure}")


if __name__ == "__main__":
    main()
