"""Agents that come with the package, by name: ``fibercouple evaluate pretrained`` works on a fresh install.

A shipped agent is a run folder inside the installed package, stripped to what acting and fine-tuning need: its
``config.toml`` (what it observes, how it was trained), ``record.json`` (the command that trained it, its wall
time and the figures it reached), ``manifest.json`` and one checkpoint holding ``model.zip`` (actor, critics,
target networks, optimisers, the entropy coefficient), for a residual agent ``residual_aligner.json``, and its
``meta.json`` with the checksum of each. No replay buffer and no pickled state: loading it runs no code.

A run reference (:class:`~fibercouple.agents.sources.RunRef`) that names a shipped agent, and no folder of that
name exists where the command runs, means the shipped one: ``evaluate pretrained``, ``compare pretrained …``,
``hold pretrained`` and ``train --init-from pretrained``. Its folder is read-only: ``evaluate`` writes its results
under ``runs/`` instead.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from fibercouple.store import layout

#: The agents the package ships, by the name a command takes.
NAMES = ("pretrained",)
#: The files of a shipped checkpoint (the rest of a training checkpoint stays behind).
KEPT_FILES = ("model.zip", "residual_aligner.json")
RUN_FILES = (layout.CONFIG, layout.MANIFEST, layout.HYPERPARAMETERS)


def root() -> Path:
    """The folder of the shipped agents inside the installed package."""
    return Path(str(resources.files(__package__)))


def shipped_agent(name: str) -> Path | None:
    """The folder of the shipped agent ``name``, or None if the package has no such agent (or it is not built)."""
    if name not in NAMES:
        return None
    folder = root() / name
    return folder if (folder / layout.CONFIG).is_file() else None


def is_shipped(path: Path) -> bool:
    """Whether ``path`` is the folder of a shipped agent (read-only: nothing is written into it)."""
    try:
        return Path(path).resolve().parent == root().resolve()
    except OSError:
        return False


def record(path: Path) -> dict[str, Any]:
    """A shipped agent's training record (``record.json``), empty if it has none."""
    file = Path(path) / "record.json"
    return json.loads(file.read_text()) if file.is_file() else {}
