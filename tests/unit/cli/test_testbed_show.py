"""``fibercouple testbed show``: a testbed's equivalent Gaussian in figures, and its landscape drawn."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from fibercouple.cli import app

runner = CliRunner()


def test_testbed_show_prints_the_coupling_a_scan_cannot_see_and_draws_the_landscape(tmp_path: Path) -> None:
    out = tmp_path / "landscape.png"
    shown = runner.invoke(app, ["testbed", "show", "--config", "examples/testbed-beam.toml", "--out", str(out)])
    assert shown.exit_code == 0, shown.output
    assert "testbed model: beam (from the optics)" in shown.output
    assert "mode-mismatch loss 0.12%" in shown.output
    assert "m1x            5470785       11994" in shown.output  # the paper's width, from the optics
    assert "-0.9997" in shown.output  # mirror 1's x against mirror 2's
    assert out.stat().st_size > 10_000
    paper = runner.invoke(app, ["testbed", "show", "--out", str(tmp_path / "paper.png")])
    assert paper.exit_code == 0 and "gaussian (the paper's fit)" in paper.output and "-0.9997" not in paper.output
    lobes = runner.invoke(app, ["testbed", "show", "-c", "examples/testbed-beam-hg10.toml", "--out", str(out)])
    assert "the optimum lies off testbed.centre_steps" in lobes.output


def test_testbed_show_refuses_a_bad_beam_with_the_setting(tmp_path: Path) -> None:
    bad = runner.invoke(app, ["testbed", "show", "--set", "testbed.model='beam'", "--set", "testbed.beam={focal_mm=0}"])
    assert bad.exit_code == 2 and "focal_mm" in bad.output
