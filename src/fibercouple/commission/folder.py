"""The commissioning folder: which stages finished, what each measured, and which table it belongs to.

Everything a stage measures lies in the folder (CSV files, the aligner's state, the testbed it wrote) and its
figures in ``commission.json``, written atomically after each stage and after each axis of a stage that works axis by
axis. A command that stopped — Ctrl-C, a crash, a fault — therefore continues where the file says it stopped, and a
folder of another table (other serial numbers) is refused before anything moves.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fibercouple.config import Config
from fibercouple.errors import ConfigError
from fibercouple.store import layout
from fibercouple.store.jsonfile import plain_json

#: The stages in their order; each needs every one before it (``agent`` may be skipped, see ``--agent none``).
STAGES = ("check", "first-light", "scans", "play", "couple", "testbed", "agent", "deploy", "report")
#: What each stage does, in a few words (``--help`` and the report).
STAGE_TITLES = {
    "check": "identities, counters in the window, laser on, each axis wiggled",
    "first-light": "neutral first; if dark, the first-light search",
    "scans": "a 1-D scan of every axis through the best point",
    "play": "the dead zone / backlash of every axis",
    "couple": "the quadratic aligner to the goal; the curvature and the peak around the optimum",
    "testbed": "the calibrated testbed and my-table.toml",
    "agent": "the agent: shipped or pre-trained, fine-tuned on the table",
    "deploy": "the deployment test on the table",
    "report": "report.md and report.html",
}
STATE_FILE = layout.COMMISSION
_FORMAT = "fibercouple-commission/1"


def check_stage(name: str, option: str) -> str:
    """``name`` if it is a stage, else a :class:`ConfigError` naming ``option`` and the stages."""
    if name not in STAGES:
        raise ConfigError(f"{option} {name!r} is not a stage; the stages are {', '.join(STAGES)}")
    return name


def table_identity(cfg: Config) -> dict[str, Any]:
    """The serial numbers that say which table a folder belongs to (axis names with their controller's serial)."""
    lab = cfg.lab
    return {
        "axes": {
            a.name: f"{a.kind} {a.serial}" + (f" channel {a.channel}" if a.channel else "") for a in lab.actuators
        },
        "fiber_meter": lab.fiber_meter.serial if lab.fiber_meter else None,
        "reference_meter": lab.reference_meter.serial if lab.reference_meter else None,
    }


@dataclass
class StageRecord:
    """One stage in the folder: done or not, its figures, and its times (wall and with the table held)."""

    status: str = "pending"  # pending | running | done | stopped | failed
    results: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    table_s: float = 0.0
    moves: int = 0
    started: str = ""
    finished: str = ""
    note: str = ""
    #: How often the stage was stopped (or failed) and continued, and the note of the last time.
    interruptions: int = 0
    last_interruption: str = ""


@dataclass
class CommissionFolder:
    """The folder of one commissioning (see the module docstring); :meth:`open` makes or reads it."""

    path: Path
    table: dict[str, Any]
    stages: dict[str, StageRecord]
    config_file: str = ""
    #: settings the stages found (``reset.neutral_steps`` after first light, the widths after the scans, …).
    found: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def open(cls, path: Path, cfg: Config, config_file: str = "") -> CommissionFolder:
        """The folder at ``path``: read if it has a state file, else made; refused if it is another table's.

        :raises ConfigError: the folder cannot be written, holds something else, or belongs to another table.
        """
        identity = table_identity(cfg)
        if path.exists() and not path.is_dir():
            raise ConfigError(f"--out {path} is a file: give a folder for the commissioning")
        state_path = path / STATE_FILE
        if not _existing_parent(path).is_dir():
            raise ConfigError(f"--out {path}: {_existing_parent(path)} is a file, not a folder")
        if path.is_dir() and not state_path.exists() and any(path.iterdir()):
            raise ConfigError(
                f"--out {path} is a folder with other files and no {STATE_FILE}: give a new folder or one that a "
                "commissioning wrote"
            )
        parent = path if path.is_dir() else _existing_parent(path)
        if not os.access(parent, os.W_OK):
            raise ConfigError(f"--out {path} cannot be written (no permission in {parent}): choose another folder")
        if not state_path.exists():
            folder = cls(path, identity, {name: StageRecord() for name in STAGES}, config_file)
            path.mkdir(parents=True, exist_ok=True)
            folder.save()
            return folder
        try:
            data = json.loads(state_path.read_text())
        except (OSError, ValueError) as err:
            raise ConfigError(f"{state_path} cannot be read ({err}): move the folder away and start again") from None
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise ConfigError(f"{state_path} is not the state of a commissioning")
        if data["table"] != identity:
            raise ConfigError(
                f"--out {path} is the commissioning of another table ({_describe(data['table'])}); this configuration "
                f"is {_describe(identity)}: give another folder"
            )
        stages = {name: StageRecord(**data["stages"].get(name, {})) for name in STAGES}
        for record in stages.values():
            if record.status == "running":  # the process that ran it is gone (a crash or a kill)
                record.status = "stopped"
                record.interruptions += 1
                record.last_interruption = "its process ended while it ran (a crash, a kill or a power cut)"
        return cls(path, identity, stages, data.get("config_file", config_file), data.get("found", {}))

    def done(self, name: str) -> bool:
        """Whether stage ``name`` finished."""
        return self.stages[name].status == "done"

    def results(self, name: str) -> dict[str, Any]:
        """What stage ``name`` measured (empty if it has not run)."""
        return self.stages[name].results

    def begin(self, name: str) -> StageRecord:
        """Mark stage ``name`` running.

        A stage that stopped keeps what it had (it continues); a finished one is measured afresh (``--from``,
        ``--redo``).
        """
        record = self.stages[name]
        if record.status == "done":
            record.results = {}
        record.status = "running"
        record.started = _now()
        record.note = ""
        self.save()
        return record

    def finish(self, name: str, results: dict[str, Any], wall_s: float, table_s: float, moves: int) -> None:
        """Stage ``name`` finished with ``results``; written at once."""
        before = self.stages[name]
        self.stages[name] = StageRecord(
            "done", results, wall_s, table_s, moves, before.started, _now(), "", before.interruptions,
            before.last_interruption,
        )  # fmt: skip
        self.save()

    def interrupt(self, name: str, status: str, note: str, wall_s: float) -> None:
        """Stage ``name`` stopped (``stopped``) or failed (``failed``) with ``note``; its partial files stay."""
        record = self.stages[name]
        record.status, record.note, record.wall_s, record.finished = status, note, wall_s, _now()
        record.interruptions += 1
        record.last_interruption = f"{status} at {record.finished}" + (f": {note}" if note else "")
        self.save()

    def save(self) -> None:
        """Write the state file atomically (a crash mid-write leaves the previous one)."""
        data = {
            "format": _FORMAT,
            "table": self.table,
            "config_file": self.config_file,
            "found": self.found,
            "stages": {name: vars(record) for name, record in self.stages.items()},
        }
        tmp = self.path / f".{STATE_FILE}.tmp-{os.getpid()}"
        tmp.write_text(json.dumps(plain_json(data), indent=2, allow_nan=False) + "\n")
        os.replace(tmp, self.path / STATE_FILE)


def _existing_parent(path: Path) -> Path:
    for parent in path.absolute().parents:
        if parent.exists():
            return parent
    return Path("/")


def _describe(identity: dict[str, Any]) -> str:
    axes = ", ".join(f"{name} {serial}" for name, serial in identity["axes"].items())
    return f"{axes}; meters {identity['fiber_meter']}, {identity['reference_meter']}"


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")
