"""Every step and episode of an env in a step log: what ``align --out`` and ``rollout --out`` keep of the table.

Training logs its steps itself (its callbacks); a command that only runs episodes wraps its env in
:class:`StepLogEnv`, which writes the same ``steps.sqlite`` rows as training does (each row committed as it happens),
so that later analysis — and a page over the folder — reads one format for every command that moves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from fibercouple.config import Config, save_config
from fibercouple.locks import ProcessLock
from fibercouple.store import layout
from fibercouple.store.steplog import StepLog

#: The files of a folder of a command that ran episodes.
STEP_LOG = layout.STEPLOG
CONFIG = layout.CONFIG


class StepLogEnv(gym.Wrapper):
    """``env`` with its steps, episodes and bench events logged to ``folder/steps.sqlite``.

    :param source: what acts, in each row's ``source`` (e.g. ``align:quadratic``, ``rollout:random``).
    :param max_return: the return of an episode at its goal (for the normalised return), from its goal power.
    """

    def __init__(self, env: gym.Env, folder: Path, cfg: Config, source: str, max_return: Any) -> None:
        super().__init__(env)
        folder.mkdir(parents=True, exist_ok=True)
        # While the lock is held the folder's command runs (``fibercouple serve`` reads it); a second one is refused.
        self._lock = ProcessLock(folder / layout.LOCK, f"the folder {folder}")
        try:
            save_config(cfg, folder / CONFIG)
            self.steplog = StepLog(folder / STEP_LOG)
        except BaseException:
            self._lock.release()
            raise
        self.source = source
        self.max_return = max_return
        self.step_count = 0
        self.episode = 0
        self._t = 0
        self._return = 0.0
        self._start: dict[str, Any] | None = None

    def reset(self, **kwargs: Any) -> Any:
        """Reset, and remember where the episode started."""
        obs, info = self.env.reset(**kwargs)
        self.episode += 1
        self._t, self._return = 0, 0.0
        reset = info.get("reset", {})
        self._start = {
            "power": float(info["power"]),
            "time_s": float(info["time_s"]),
            "step": self.step_count + 1,
            "reset_moves": int(reset.get("moves", 0)),
            "reset_s": float(reset.get("duration_s", 0.0)),
            "reset_phases": tuple(reset.get("phases", ())),
        }
        return obs, info

    def step(self, action: Any) -> Any:
        """Step, and log the step (and the episode when it ends)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.step_count += 1
        self._t += 1
        self._return += float(reward)
        self.steplog.log_env_step(self.step_count, self.episode, self._t, float(reward), info, self.source)
        if (terminated or truncated) and self._start is not None:
            goal = float(info["goal"])
            self.steplog.log_episode(
                episode=self.episode,
                start_step=self._start["step"],
                end_step=self.step_count,
                steps=self._t,
                start_power=self._start["power"],
                end_power=float(info["power"]),
                outcome=info["outcome"] or "truncated",
                goal=goal,
                episode_return=self._return,
                normalized_return=self._return / self.max_return(goal),
                reset_moves=self._start["reset_moves"],
                reset_s=self._start["reset_s"],
                reset_phases=self._start["reset_phases"],
                time_s=float(info["time_s"]) - self._start["time_s"],
                source=self.source,
            )
        return obs, reward, terminated, truncated, info

    def event(self, kind: str, message: str) -> None:
        """A bench event (a laser pause, a retry), with the step it came at."""
        self.steplog.log_event(self.step_count, kind, message)

    def close(self) -> None:
        """Close the env and the log."""
        try:
            super().close()
        finally:
            self.steplog.close()
            self._lock.release()
