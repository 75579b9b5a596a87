"""What the page answers of why: a hold's state, counters, travel and last alert; a failed entry's reason; the PID
and the command that stops a running one; the results of ``evaluate`` and ``compare``."""

from __future__ import annotations

import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from fibercouple.aligners import make_aligner
from fibercouple.config import load_config
from fibercouple.env import make_env
from fibercouple.errors import TravelExhaustedError
from fibercouple.holding import HoldSettings, hold_coupling
from fibercouple.locks import ProcessLock
from fibercouple.serve.catalog import Catalog
from fibercouple.serve.details import detail
from tests.unit.serve.conftest import write_run

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"


@pytest.fixture(scope="module")
def travel_ended(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A hold of the drifting example whose m1x runs into a window 60 000 steps above its start (about 7 h)."""
    folder = tmp_path_factory.mktemp("holds") / "hold-travel"
    cfg = load_config(EXAMPLES / "testbed-drifting.toml", ["safety.window_max_steps=[5538494, 7e6, 7e6, 7e6]"])
    aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    with pytest.raises(TravelExhaustedError):
        hold_coupling(make_env(cfg), aligner, HoldSettings(0.8, 0.85, duration_s=86_400.0), folder, seed=0,
                      stream=io.StringIO())  # fmt: skip
    return folder


def _entries(root: Path) -> dict[str, tuple[Catalog, object]]:
    catalog = Catalog([root])
    return {e.name: (catalog, e) for e in catalog.entries()}


def test_a_hold_that_ran_out_of_travel_says_why_at_the_top_with_its_counters_and_travel(travel_ended: Path) -> None:
    catalog, entry = _entries(travel_ended.parent)["hold-travel"]
    page = detail(catalog, entry)  # type: ignore[arg-type]
    assert page["state"] == "failed" and page["reason"].startswith("m1x reached the high edge of its safety window")
    assert page["pid"] is None and page["stop_command"] is None and page["now"] is None
    counters = page["counters"]
    assert list(counters["axes"]) == ["m1x", "m1y", "m2x", "m2y"]
    assert counters["window"]["m1x"] == [3_000_000, 5_538_494]
    assert len(counters["hours"]) == len(counters["axes"]["m1x"]) > 10 and counters["hours"][0] == 0
    assert counters["axes"]["m1x"][-1] > counters["axes"]["m1x"][0] + 40_000  # it walked up to its edge
    travel = {t["axis"]: t for t in page["travel"]}
    assert travel["m1x"]["room_up_steps"] < 6000 and travel["m1x"]["drift_steps_per_h"] > 5000


def test_a_running_hold_shows_what_it_does_its_pid_and_how_to_stop_it(travel_ended: Path, tmp_path: Path) -> None:
    live = tmp_path / "runs" / "hold-live"
    shutil.copytree(travel_ended, live)
    (live / "summary.json").unlink()
    status = json.loads((live / "status.json").read_text())
    status.update(state="re-coupling", episode=2, step=7, stopped_by=None)
    (live / "status.json").write_text(json.dumps(status))
    lock = ProcessLock(live / ".lock", "the hold session")
    try:
        catalog, entry = _entries(tmp_path / "runs")["hold-live"]
        page = detail(catalog, entry)  # type: ignore[arg-type]
    finally:
        lock.release()
    assert page["state"] == "running" and page["pid"] == os.getpid()
    assert page["stop_command"] == f"kill -TERM {os.getpid()}"
    assert page["now"]["state"] == "re-coupling" and (page["now"]["episode"], page["now"]["step"]) == (2, 7)
    status["state"] = "<script>"  # a state the page does not know is not shown
    (live / "status.json").write_text(json.dumps(status))
    lock = ProcessLock(live / ".lock", "the hold session")
    try:
        catalog, entry = _entries(tmp_path / "runs")["hold-live"]
        assert detail(catalog, entry)["now"] is None  # type: ignore[arg-type]
    finally:
        lock.release()


def test_a_failed_run_names_its_error_and_its_evaluate_results_are_on_its_page(tmp_path: Path) -> None:
    run = write_run(tmp_path / "runs" / "broken", steps=20, total_steps=40, outcomes=["fail"], error=True)
    evaluations = run / "evaluations"
    evaluations.mkdir()
    result = {"protocol": "until-goal", "step": 20, "goal": 0.85, "tries": 10, "reached": 0.9,
              "first_episode_success": 0.5, "seconds_to_goal": {"median": 12.5},
              "steps_to_goal": {"median": 6.0}}  # fmt: skip
    (evaluations / "until-goal-step20.json").write_text(json.dumps(result))
    (evaluations / "until-goal-step20.png").write_bytes(b"\x89PNG")
    (evaluations / "notes-step20.json").write_text("{}")  # not a result of evaluate
    catalog, entry = _entries(tmp_path / "runs")["broken"]
    page = detail(catalog, entry)  # type: ignore[arg-type]
    assert page["state"] == "failed" and page["reason"]
    [shown] = page["evaluation_files"]
    assert (shown["protocol"], shown["step"], shown["reached"], shown["median_seconds"]) == (
        "until-goal",
        20,
        0.9,
        12.5,
    )
    assert shown["file"] == "evaluations/until-goal-step20.json"
    assert shown["figure"] == "evaluations/until-goal-step20.png"


def test_compare_and_evaluate_folders_are_entries_of_their_own(tmp_path: Path) -> None:
    compare = tmp_path / "runs" / "compare-1"
    compare.mkdir(parents=True)
    contenders = [
        {"name": "hill", "kind": "aligner", "reached": 1.0, "seconds_to_goal": {"median": 42.0}},
        {"name": "quadratic", "kind": "aligner", "reached": 1.0, "seconds_to_goal": {"median": 2.6}},
        {"name": "broken", "kind": "aligner", "reached": "a lot"},
    ]
    (compare / "compare.json").write_text(json.dumps({"protocol": "until-goal", "goal": 0.85, "tries": 3,
                                                      "contenders": contenders}))  # fmt: skip
    (compare / "hill.csv").write_text("try\n")
    shipped = tmp_path / "runs" / "evaluations-paper"
    shipped.mkdir()
    (shipped / "episodes-step40000.json").write_text(json.dumps({"protocol": "episodes", "p_goal": 0.97}))
    entries = _entries(tmp_path / "runs")
    catalog, found = entries["compare-1"]
    assert (found.kind, found.state, found.figures["best"]) == ("compare", "finished", "quadratic")  # type: ignore[attr-defined]
    page = detail(catalog, found)  # type: ignore[arg-type]
    assert [c["reached"] for c in page["contenders"]] == [1.0, 1.0, None]  # what is not a number is missing
    assert page["files"] == ["compare.json", "hill.csv"]
    catalog, found = entries["evaluations-paper"]
    assert found.kind == "evaluations" and found.figures["p_goal"] == 0.97  # type: ignore[attr-defined]
    assert detail(catalog, found)["results"][0]["step"] == 40000  # type: ignore[arg-type]


def test_a_cavity_hold_shows_its_last_trace_and_a_crafted_trace_is_left_out(travel_ended: Path, tmp_path: Path) -> None:
    catalog, entry = _entries(travel_ended.parent)["hold-travel"]
    assert detail(catalog, entry)["trace"] is None  # type: ignore[arg-type]  # a fiber's meter has no trace
    held = tmp_path / "holds" / "hold-cavity"
    shutil.copytree(travel_ended, held)
    status = json.loads((held / "status.json").read_text())
    trace = {"detuning_fsr": [-0.05, 0.0, 0.256], "volts": [0.0, 0.8, 0.2], "peaks": [[0.0, 0.8], [0.256, 0.2]],
             "matching": 0.8}  # fmt: skip
    for given, shown in (
        (trace, trace),
        ({**trace, "volts": [0.0, 0.8]}, None),  # lists of different lengths
        ({**trace, "detuning_fsr": "<script>"}, None),
        ({**trace, "peaks": [[0.0, "x"], [1.0], "y"]}, {**trace, "peaks": []}),
        ({**trace, "volts": [0.0, float("nan"), 0.2]}, {**trace, "volts": [0.0, None, 0.2]}),
    ):
        (held / "status.json").write_text(json.dumps({**status, "trace": given}))
        catalog, entry = _entries(tmp_path / "holds")["hold-cavity"]
        assert detail(catalog, entry)["trace"] == shown  # type: ignore[arg-type]
