"""Writing a trained run's checkpoint as an agent the package ships (``src/fibercouple/agents/shipped/``).

Beside the checkpoint writer, whose files it copies and fingerprints; :mod:`fibercouple.agents.shipped` only finds
the shipped agents, so that every run reference can look names up without the writer.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from fibercouple.agents.checkpoint import PREFIX, fingerprint
from fibercouple.agents.shipped import KEPT_FILES, RUN_FILES


def export_agent(run: Path, step: int, dest: Path, training_record: dict[str, Any]) -> Path:
    """Write the checkpoint ``step`` of ``run`` as a shipped agent into ``dest`` (replaced if it exists).

    :param training_record: what ``record.json`` says: the command, the wall time, the figures reached.
    """
    source = Path(run) / "checkpoints" / f"{PREFIX}{step:09d}"
    if not (source / "model.zip").is_file():
        raise FileNotFoundError(f"{source} holds no model.zip: train the agent to step {step} first")
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    target = tmp / "checkpoints" / source.name
    target.mkdir(parents=True)
    for name in RUN_FILES:
        if (Path(run) / name).is_file():
            shutil.copy2(Path(run) / name, tmp / name)
    for name in KEPT_FILES:
        if (source / name).is_file():
            shutil.copy2(source / name, target / name)
    meta = json.loads((source / "meta.json").read_text())
    meta["replay_buffer"] = False
    meta["files"] = {f.name: fingerprint(f) for f in sorted(target.iterdir())}
    (target / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    (tmp / "record.json").write_text(json.dumps(training_record, indent=2) + "\n")
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest
