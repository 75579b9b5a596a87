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
import shutil
import subprocess
import sys
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from fibercouple.config import Config, load_config, save_config
from fibercouple.errors import RunDirError
from fibercouple.locks import ProcessLock, in_use
from fibercouple.store import layout
from fibercouple.store.steplog import DamagedLogError, StepLog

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
        """The run folder at ``path`` (nothing is read or written yet)."""
        self.path = Path(path)
        #: A sentence for the user about what was found and done (e.g. a reused folder), or None.
        self.note: str | None = None
        self._lock: ProcessLock | None = None

    # -- one process at a time ---------------------------------------------------------------------------------
    def acquire(self) -> None:
        """Lock the folder for this process; a second process that trains or resumes it is refused."""
        if self._lock is None:
            self._lock = ProcessLock(self._lock_path, f"the run {self.path}")

    def release(self) -> None:
        """Let another process use the folder."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def in_use(self) -> bool:
        """Whether a process (this one or another) holds the folder's lock: it is training or resuming the run."""
        return self._lock is not None or in_use(self._lock_path)

    @property
    def _lock_path(self) -> Path:
        return self.path / layout.LOCK

    def has_checkpoint(self) -> bool:
        """Whether the run wrote at least one complete checkpoint."""
        return any((d / "meta.json").is_file() for d in self.checkpoints_dir.glob("step_*"))

    def logged_steps(self) -> int:
        """The steps the run's step log holds (0 without a log).

        :raises DamagedLogError: the log cannot be read.
        """
        if not self.steplog_path.is_file():
            return 0
        log = StepLog(self.steplog_path)
        try:
            log.check_intact()  # a garbage page is found here, before a resume writes into the log
            return int(log.query("SELECT COUNT(*) FROM steps")[0][0])
        finally:
            log.close()

    def set_log_aside(self) -> Path:
        """Move a damaged step log out of the way (kept beside it, with the time in its name); returns where."""
        from datetime import datetime

        aside = self.path / f"steps.sqlite.damaged-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
        self.steplog_path.rename(aside)
        for suffix in ("-wal", "-shm"):
            (self.path / f"steps.sqlite{suffix}").unlink(missing_ok=True)
        return aside

    def clear_history(self) -> None:
        """Forget the logs of a run that never wrote a checkpoint, so it starts again from step 0."""
        for name in (layout.STEPLOG, "steps.sqlite-wal", "steps.sqlite-shm"):
            (self.path / name).unlink(missing_ok=True)
        for folder in (self.tensorboard_dir, self.checkpoints_dir):
            shutil.rmtree(folder, ignore_errors=True)

    # -- layout ------------------------------------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        """The resolved configuration."""
        return self.path / layout.CONFIG

    @property
    def manifest_path(self) -> Path:
        """Versions, seed, git revision, command line."""
        return self.path / layout.MANIFEST

    @property
    def hyperparameters_path(self) -> Path:
        """Every constructor argument of the model."""
        return self.path / layout.HYPERPARAMETERS

    @property
    def steplog_path(self) -> Path:
        """The SQLite log of steps, episodes, evaluations and events."""
        return self.path / layout.STEPLOG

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
        """Create the folder of a new run, locked by this process, and write its config, manifest and hyperparameters.

        A folder that holds a run with a checkpoint is refused. One whose run never wrote a checkpoint (a start that
        failed, or a process killed before its first checkpoint) is reused from step 0; :attr:`note` says so.
        """
        run = cls(path)
        if run.path.exists() and not run.path.is_dir():
            raise RunDirError(f"--out {run.path} is a file, not a folder")
        run.path.mkdir(parents=True, exist_ok=True)
        run.acquire()
        try:
            if run.config_path.exists():
                if run.has_checkpoint():
                    raise RunDirError(
                        f"{run.path} already holds a run; continue it with `fibercouple train --resume {run.path}` "
                        "or choose another --out"
                    )
                try:
                    logged: int | str = run.logged_steps()
                except DamagedLogError:
                    logged = "a damaged log of"
                if logged:
                    raise RunDirError(
                        f"{run.path} holds {logged} logged steps but no checkpoint: reusing it would overwrite that "
                        "history; choose another --out (this folder stays as it is)"
                    )
                run.clear_history()
                run.note = (
                    f"{run.path} held a run that never wrote a checkpoint (its start failed or it was stopped "
                    "before its first one); the folder is reused from step 0 with this configuration"
                )
            run.write(cfg, hyperparameters)
        except BaseException:
            run.release()
            raise
        return run

    def write(self, cfg: Config, hyperparameters: dict[str, Any]) -> None:
        """Write the run's configuration, manifest and resolved hyperparameters."""
        save_config(cfg, self.config_path)
        manifest = {
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "seed": cfg.seed,
            "algorithm": cfg.agent.algo,
            "git_revision": _git_revision(),
            "versions": package_versions(),
            "command": sys.argv,
            "platform": platform.platform(),
        }
        self.manifest_path.write_text(json.dumps(manifest, indent=2))
        self.hyperparameters_path.write_text(json.dumps(hyperparameters, indent=2))

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """An existing run folder; a missing or foreign folder is refused."""
        run = cls(path)
        if run.path.is_file():
            raise RunDirError(f"{run.path} is a file, not a run folder: give the folder that holds config.toml")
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

    def hyperparameters(self) -> dict[str, Any]:
        """The run's resolved hyperparameters (empty if missing)."""
        path = self.hyperparameters_path
        return dict(json.loads(path.read_text())) if path.is_file() else {}
