"""Couple once, now: an aligner drives the env until the goal is reached, and what it learned is kept in a file.

This is ``fibercouple align``: what a lab runs each morning before any agent is trained. Each call starts from the
bench as it is (one reset, then episodes until the goal); the aligner's state file carries what it learned about the
table (its optimum, its curvature) to the next call.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from fibercouple.aligners.base import Aligner
from fibercouple.env.fiber_env import fiber_env
from fibercouple.errors import ConfigError

#: What a state file begins with, so that a wrong file is refused with a sentence.
_MAGIC = "fibercouple-aligner-state/1"


@dataclass(frozen=True)
class AlignResult:
    """How a call of :func:`align_now` ended."""

    reached: bool
    power: float
    moves: int
    episodes: int
    seconds: float


def align_now(
    env: gym.Env,
    aligner: Aligner,
    goal: float,
    max_episodes: int = 10,
    seed: int | None = None,
    echo: Callable[[str], None] = print,
) -> AlignResult:
    """Run episodes of ``aligner`` on ``env`` until one reaches ``goal`` (at most ``max_episodes``).

    One line per move (the command per axis and the power) and one per reset go to ``echo``.
    """
    inner = fiber_env(env)
    inner.set_goal(goal)
    names = inner.guard.axis_names
    obs, info = env.reset(seed=seed)
    t0 = float(info["time_s"])
    moves = 0
    for episode in range(1, max_episodes + 1):
        counters = ", ".join(f"{n} {int(p)}" for n, p in zip(names, info["positions_steps"], strict=True))
        echo(f"{'start' if episode == 1 else 'reset'}: P {info['power']:.3f} at {counters}")
        aligner.begin_episode(info)
        done, outcome = False, None
        while not done:
            obs, _, terminated, truncated, info = env.step(aligner.act(obs, env))
            aligner.observe(info)
            moves += 1
            sent = " ".join(f"{n} {int(s):+d}" for n, s in zip(names, info["sent_steps"], strict=True))
            echo(f"  move {moves:>3}: {sent} → P {info['power']:.3f}")
            done = terminated or truncated
            outcome = info["outcome"]
        if outcome == "goal":
            return AlignResult(True, float(info["power"]), moves, episode, float(info["time_s"]) - t0)
        if episode < max_episodes:
            obs, info = env.reset()
    return AlignResult(False, float(info["power"]), moves, max_episodes, float(info["time_s"]) - t0)


def check_state_path(path: Path) -> None:
    """Refuse, before anything moves, a state path that could not be written at the end (a folder, no parent).

    :raises ConfigError: naming ``--state`` and what is wrong with the path.
    """
    if path.is_dir():
        raise ConfigError(f"--state {path} is a folder: give a file, e.g. {path / 'aligner.state'}")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"--state {path}: its folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ConfigError(f"--state {path} cannot be written (no permission): the learned state would be lost")


def save_state(aligner: Aligner, path: Path) -> Path:
    """Write the aligner's learned state to ``path`` (atomically: a crash leaves the previous file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("wb") as fh:
        pickle.dump({"format": _MAGIC, "state": aligner.state_dict()}, fh, protocol=pickle.HIGHEST_PROTOCOL)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def load_state(aligner: Aligner, path: Path) -> None:
    """Continue ``aligner`` from the state a previous call saved to ``path``.

    The file is a pickle: load only state files of your own.
    """
    try:
        with path.open("rb") as fh:
            data: Any = pickle.load(fh)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError) as err:
        raise ConfigError(f"--state {path} cannot be read as an aligner state ({err})") from None
    if not isinstance(data, dict) or data.get("format") != _MAGIC:
        raise ConfigError(f"--state {path} is not an aligner state written by fibercouple align")
    aligner.load_state_dict(data["state"])
