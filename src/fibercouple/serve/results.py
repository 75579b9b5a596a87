"""Results the page shows beside runs and sessions: ``evaluate``'s files and ``compare``'s folders.

| what | written by | recognised by |
|---|---|---|
| a run's evaluations | ``evaluate RUN`` | ``evaluations/<protocol>-step<N>.json`` in the run (shown on its page) |
| a shipped agent's evaluations | ``evaluate`` | ``<protocol>-step<N>.json`` in ``runs/evaluations-NAME`` |
| a comparison | ``compare`` | ``compare.json`` |

Every figure comes from the JSON files the commands wrote, read as untrusted data: what is not a finite number is
shown as missing.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fibercouple.serve.files import field_of, read_json, regular_file
from fibercouple.serve.hold_series import finite

if TYPE_CHECKING:
    from fibercouple.serve.entry import Entry

#: The name of a result of ``evaluate``: its protocol and the checkpoint's step.
EVALUATION_FILE = re.compile(r"^(episodes|until-goal|shift)-step(\d{1,12})\.json$")
#: The most evaluation files a page lists (the newest steps).
MAX_EVALUATIONS = 50
#: The folder of a run where ``evaluate`` writes.
RUN_EVALUATIONS = "evaluations"


def _evaluation_names(folder: Path) -> list[tuple[int, str, str]]:
    """(step, protocol, file name) of every evaluation result in ``folder``, by step."""
    try:
        with os.scandir(folder) as it:
            names = [d.name for d in it if d.is_file(follow_symlinks=False)]
    except OSError:
        return []
    found = [(int(m.group(2)), m.group(1), name) for name in names if (m := EVALUATION_FILE.match(name))]
    return sorted(found)[-MAX_EVALUATIONS:]


def is_evaluations(folder: Path) -> bool:
    """Whether ``folder`` holds results of ``evaluate`` (and is not a run, whose own are in ``evaluations/``)."""
    return bool(_evaluation_names(folder))


def evaluations_in(folder: Path, prefix: str = "") -> list[dict[str, Any]]:
    """The results in ``folder``: protocol, step, goal, the headline figures and the figure's file, newest last.

    :param prefix: how the page names the files, relative to the entry (``evaluations/`` for a run's).
    """
    out = []
    for step, protocol, name in _evaluation_names(folder):
        data = read_json(folder, name)
        if not isinstance(data, dict):
            continue
        png = name.removesuffix(".json") + ".png"
        out.append(
            {
                "protocol": protocol,
                "step": step,
                "goal": finite(data.get("goal")),
                "tries": data.get("tries") if isinstance(data.get("tries"), int) else None,
                "episodes": data.get("episodes") if isinstance(data.get("episodes"), int) else None,
                **_figures(data),
                "p_fail": finite(data.get("p_fail")),
                "file": prefix + name,
                "figure": prefix + png if regular_file(folder, png) is not None else None,
            }
        )
    return out


def _figures(data: dict[str, Any]) -> dict[str, float | None]:
    """The headline figures of a result of ``evaluate`` or a contender of ``compare`` (None where missing)."""
    return {
        "reached": finite(data.get("reached")),
        "first_episode_success": finite(data.get("first_episode_success")),
        "p_goal": finite(data.get("p_goal")),
        "median_steps": finite(field_of(data, "steps_to_goal", dict, {}).get("median")),
        "median_seconds": finite(field_of(data, "seconds_to_goal", dict, {}).get("median")),
    }


def summarise_evaluations(entry: Entry) -> None:
    """The list's line of an evaluations folder: how many results, and the newest one's figures."""
    results = evaluations_in(entry.folder)
    newest = results[-1] if results else {}
    entry.summary = {"protocol": newest.get("protocol"), "step": newest.get("step"), "goal": newest.get("goal")}
    entry.figures = {k: newest.get(k) for k in ("reached", "p_goal", "median_steps", "median_seconds")}
    entry.figures["results"] = len(results)
    entry.state = "finished"


def evaluations_page(entry: Entry) -> dict[str, Any]:
    """Every result of the folder, with its figures."""
    return {"results": evaluations_in(entry.folder)}


def _contenders(data: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for item in field_of(data, "contenders", list, []):
        if not isinstance(item, dict):
            continue
        rows.append(
            {
                "name": str(item.get("name")),
                "kind": str(item.get("kind")),
                **_figures(item),
                "deferred": finite(item.get("deferred")),
            }
        )
    return rows


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


def summarise_compare(entry: Entry) -> None:
    """The list's line of a comparison: its protocol and goal, and the contender that reached the goal most."""
    data = read_json(entry.folder, "compare.json")
    if not isinstance(data, dict):
        raise ValueError("compare.json is not the result of a comparison")
    rows = _contenders(data)
    # The most tries reached, then the fastest: what a physicist would pick.
    best = max(rows, key=lambda r: (_or(r["reached"], -1.0), -_or(r["median_seconds"], float("inf"))), default=None)
    entry.summary = {
        "protocol": field_of(data, "protocol", str, None),
        "goal": finite(data.get("goal")),
        "tries": data.get("tries") if isinstance(data.get("tries"), int) else None,
    }
    entry.figures = {"contenders": [r["name"] for r in rows], "best": None if best is None else best["name"]}
    entry.state = "finished"


def compare_page(entry: Entry) -> dict[str, Any]:
    """The comparison's table, its figure and its files."""
    data = read_json(entry.folder, "compare.json")
    rows = _contenders(data if isinstance(data, dict) else {})
    try:
        with os.scandir(entry.folder) as it:
            tables = sorted(d.name for d in it if d.is_file(follow_symlinks=False) and d.name.endswith(".csv"))
    except OSError:
        tables = []
    files = ["compare.json", *tables[:MAX_EVALUATIONS]]
    if regular_file(entry.folder, "compare.png") is not None:
        files.append("compare.png")
    return {"contenders": rows, "files": files}
