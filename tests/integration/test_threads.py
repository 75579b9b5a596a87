"""Seeded figures that do not depend on a thread count nobody set."""

from __future__ import annotations

import json
from pathlib import Path


def test_a_seeded_hold_gives_the_same_figures_at_any_thread_count(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    figures = []
    for threads in ("1", "2"):
        out = tmp_path / f"hold-{threads}"
        command = [sys.executable, "-m", "fibercouple.cli", "hold", "--aligner", "quadratic", "--duration", "6h"]
        command += ["--config", "examples/testbed-drifting.toml", "--goal", "0.9", "--out", str(out)]
        env = {**os.environ, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        subprocess.run(command, check=True, capture_output=True, timeout=300, env=env)
        summary = json.loads((out / "summary.json").read_text())
        figures.append((summary["fraction_above"], summary["recouplings"]))
    assert figures[0] == figures[1]
