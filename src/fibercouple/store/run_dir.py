"""Run folders: one per training run, holding everything needed to understand, resume and reproduce it.

```
<run>/
  config.toml            the resolved configuration (reload it to reproduce the run)
  manifest.json          package versions, seed, git revision, command line, creation time
  hyperparameters.json   every constructor argument of the model, library defaults included
  steps.sqlite           every step, episode and evaluation, written as it happens
  tb/                    TensorBoard logs
  checkpoints/step_*/    the last K checkpoints
  evaluations/           results of ``fibercouple evaluate``
```
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from fibercouple.config import Config, load_config, save_config
from fibercouple.errors import RunDirError

_PACKAGES = ("fibercouple", "numpy", "gymnasium", "stable-baselines3", "sb3-contrib", "torch", "pydantic")


def _git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def package_versions() -> dict[str, str | None]:
    """The versions of Python and of the packages a run depends on."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


class RunDir:
    """A run folder (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    # -- layout ------------------------------------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        """The resolved configuration."""
        return self.path / "config.toml"

    @property
    def manifest_path(self) -> Path:
        """Versions, seed, git revision, command line."""
        return self.path / "manifest.json"

    @property
    def hyperparameters_path(self) -> Path:
        """Every constructor argument of the model."""
        return self.path / "hyperparameters.json"

    @property
    def steplog_path(self) -> Path:
        """The SQLite log of steps, episodes, evaluations and events."""
        return self.path / "steps.sqlite"

    @property
    def tensorboard_dir(self) -> Path:
        """TensorBoard's logs."""
        return self.path / "tb"

    @property
    def checkpoints_dir(self) -> Path:
        """The checkpoints, one folder each."""
        return self.path / "checkpoints"

    @property
    def evaluations_dir(self) -> Path:
        """The results of ``fibercouple evaluate``."""
        return self.path / "evaluations"

    # -- creation and opening ------------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, cfg: Config, hyperparameters: dict[str, Any]) -> RunDir:
        """Create the folder of a new run and write its config, manifest and hyperparameters; refuse an existing run."""
        run = cls(path)
        if run.config_path.exists():
            raise RunDirError(
                f"{run.path} already holds a run; continue it with `fibercouple train --resume {run.path}` or "
                "choose another --run-dir"
            )
        run.path.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run.config_path)
        manifest = {
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "seed": cfg.seed,
            "algorithm": cfg.agent.algo,
            "git_revision": _git_revision(),
            "versions": package_versions(),
            "command": sys.argv,
            "platform": platform.platform(),
        }
        run.manifest_path.write_text(json.dumps(manifest, indent=2))
        run.hyperparameters_path.write_text(json.dumps(hyperparameters, indent=2))
        return run

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """An existing run folder; a missing or foreign folder is refused."""
        run = cls(path)
        if not run.path.is_dir():
            raise RunDirError(f"run folder {run.path} does not exist")
        if not run.config_path.is_file():
            raise RunDirError(f"{run.path} is not a fibercouple run folder (no config.toml)")
        return run

    def config(self, overrides: list[str] | None = None) -> Config:
        """The run's saved configuration, with ``overrides``."""
        return load_config(self.config_path, overrides or [])

    def manifest(self) -> dict[str, Any]:
        """The run's manifest (empty if missing)."""
        return json.loads(self.manifest_path.read_text()) if self.manifest_path.is_file() else {}
