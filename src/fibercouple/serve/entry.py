"""One entry of the page: a folder a command wrote, with what the list shows of it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class Entry:
    """One folder the page shows."""

    id: str
    kind: str
    folder: Path
    name: str
    state: str = "stopped"
    updated: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    problem: str | None = None
    #: Why a failed entry failed (its error sentence), for the page's top line.
    reason: str | None = None
    #: The PID of the process writing a running entry.
    pid: int | None = None

    def public(self) -> dict[str, Any]:
        """What the page gets (no absolute paths of this machine)."""
        return {
            "id": self.id,
            "kind": self.kind,
            "name": self.name,
            "state": self.state,
            "updated": self.updated,
            "summary": self.summary,
            "figures": self.figures,
            "problem": self.problem,
            "reason": self.reason,
            "pid": self.pid,
            "stop_command": None if self.pid is None else f"kill -TERM {self.pid}",
        }
