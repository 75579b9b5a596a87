"""``fibercouple compare``: every contender meets the same starts; one table, compare.json, a CSV each, a plot."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fibercouple.agents.train import train
from fibercouple.cli import app
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

runner = CliRunner()


def _starts(path: Path) -> list[list[str]]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return [[r["start_power"]] + [r[k] for k in r if k.startswith("start_counter_")] for r in rows]


def test_agents_and_aligners_meet_identical_starts(tmp_path: Path) -> None:
    train(make_cfg(*TINY, "agent.algo=sac", "train.total_steps=120"), tmp_path / "run", reporter=quiet())
    out = tmp_path / "cmp"
    result = runner.invoke(
        app,
        ["compare", str(tmp_path / "run"), "--aligners", "separable,random", "--tries", "6", "--out", str(out)],
    )
    assert result.exit_code == 0, result.output
    assert "compare (until-goal): 6 identical starts at goal 0.85, seed 0" in result.output
    for name in ("run@120", "separable", "random"):
        assert f"  {name}" in result.output
    summary = json.loads((out / "compare.json").read_text())
    assert [c["name"] for c in summary["contenders"]] == ["run@120", "separable", "random"]
    for contender in summary["contenders"]:
        assert {"reached", "first_episode_success", "steps_to_goal", "seconds_to_goal", "resets"} <= set(contender)
        assert set(contender["steps_to_goal"]) == {"median", "p75", "p90", "max"}
    starts = [_starts(out / f"{name}.csv") for name in ("run_120", "separable", "random")]
    assert len(starts[0]) == 6 and starts[0] == starts[1] == starts[2]
    assert len({tuple(s) for s in starts[0]}) == 6  # six different starts, the same for everyone
    assert (out / "compare.png").stat().st_size > 0
    assert summary["contenders"][1]["reached"] == 1.0  # the model aligner couples the noise-free testbed


def test_compare_refuses_nothing_to_compare_and_a_bad_protocol(tmp_path: Path) -> None:
    nothing = runner.invoke(app, ["compare", "--out", str(tmp_path / "x")])
    assert nothing.exit_code == 2 and "nothing to compare" in nothing.output
    bad = runner.invoke(app, ["compare", "--aligners", "magic", "--out", str(tmp_path / "y")])
    assert bad.exit_code == 2 and "aligner 'magic' is not one of" in bad.output


def test_the_comparison_plot_keeps_coincident_curves_apart_and_shows_seconds(monkeypatch: pytest.MonkeyPatch) -> None:
    import fibercouple.plots.steps_ecdf as module

    figures = []
    monkeypatch.setattr(module, "save_figure", lambda fig, path: figures.append(fig) or Path(path))
    same = [2.0, 3.0, 3.0, 5.0]
    module.plot_steps_ecdf(
        {"quadratic": same, "separable": same, "agent": [4.0]},
        5,
        "compare.png",
        seconds={"quadratic": [3.0, 4.0, 4.0, 6.0], "separable": [3.0, 4.0, 4.0, 6.0], "agent": [600.0]},
    )
    steps_ax, seconds_ax = figures[0].axes
    curves = [line for line in steps_ax.get_lines() if len(line.get_xdata()) > 1]
    assert len(curves) == 3
    styles = {(c.get_linestyle(), c.get_linewidth()) for c in curves}
    assert len(styles) == 3  # two identical curves are drawn so that both show
    assert "seconds to the goal" in seconds_ax.get_xlabel() and seconds_ax.get_xscale() == "log"  # 3 s to 600 s
