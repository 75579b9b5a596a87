"""Couple once, now: an aligner drives the env until the goal is reached, and what it learned is kept in a file.

This is ``fibercouple align``: what a lab runs each morning before any agent is trained. Each call starts where the
mirrors are (a table already at the goal gets no move at all), or, asked to, from the paper's reset; an episode that
ends below the goal is followed by the paper's reset and another episode. The aligner's state file carries what it
learned about the table (its optimum, its curvature) to the next call. The file is JSON (arrays tagged with their
dtype): reading it cannot run code, so a state file from a colleague or another machine is safe to load.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from fibercouple.aligners.base import Aligner
from fibercouple.env.fiber_env import fiber_env
from fibercouple.errors import ConfigError

#: The format a state file names, so that a wrong file is refused with a sentence.
_MAGIC = "fibercouple-aligner-state/2"
#: The first bytes of the pickles that state files were before (format 1): refused, as a pickle can run code.
_PICKLE_START = (b"\x80",)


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
    from_reset: bool = False,
) -> AlignResult:
    """Run episodes of ``aligner`` on ``env`` until one reaches ``goal`` (at most ``max_episodes``).

    The first episode starts where the bench is (nothing moves before the aligner's first move; at or above ``goal``
    the call ends there, after 0 moves), or with the paper's reset if ``from_reset`` or if the power there is below
    ``reset.neutral_below_power`` (too little light for a model). Every later episode follows the
    paper's reset, the way back to light from wherever a failed episode ended. One line per move (the command per
    axis and the power), one per reset and the aligner's notes (a dithering it broke) go to ``echo``.
    """
    inner = fiber_env(env)
    inner.set_goal(goal)
    names = inner.guard.axis_names
    obs, info = env.reset(seed=seed, options=None if from_reset else {"start_here": True})
    dark = inner.config.reset.neutral_below_power
    if not from_reset and info["power"] < dark:
        # Next to no light where the mirrors are: no model can be fitted there, the paper's reset finds light first.
        echo(f"start: P {info['power']:.3f} is below reset.neutral_below_power={dark:g}: the paper's reset first")
        obs, info = env.reset()
    t0 = float(info["time_s"])
    moves = 0
    for episode in range(1, max_episodes + 1):
        counters = ", ".join(f"{n} {int(p)}" for n, p in zip(names, info["positions_steps"], strict=True))
        echo(f"{'start' if episode == 1 else 'reset'}: P {info['power']:.3f} at {counters}")
        if info["power"] >= goal:  # already coupled: the best move is none
            return AlignResult(True, float(info["power"]), moves, episode, float(info["time_s"]) - t0)
        aligner.begin_episode(info)
        done, outcome = False, None
        while not done:
            obs, _, terminated, truncated, info = env.step(aligner.act(obs, env))
            aligner.observe(info)
            moves += 1
            sent = " ".join(f"{n} {int(s):+d}" for n, s in zip(names, info["sent_steps"], strict=True))
            echo(f"  move {moves:>3}: {sent} → P {info['power']:.3f}")
            for note in aligner.take_notes():
                echo(f"    {note}")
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
    try:  # the permissions say yes; the file system must too (read-only, full, a quota): write a probe
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}.probe-"):
            pass
    except OSError as err:
        raise ConfigError(
            f"--state {path} cannot be written ({err.strerror or err}): the learned state would be lost; nothing "
            "was moved"
        ) from None


def save_state(aligner: Aligner | dict[str, Any], path: Path) -> Path:
    """Write the aligner's learned state (or a :meth:`~Aligner.state_dict` of one) to ``path``, atomically."""
    state = aligner if isinstance(aligner, dict) else aligner.state_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("w", encoding="utf-8") as fh:
        json.dump({"format": _MAGIC, "state": _plain(state)}, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def load_state(aligner: Aligner, path: Path, setting: str = "--state") -> None:
    """Continue ``aligner`` from the state a previous call saved to ``path`` (JSON: reading it runs no code).

    :raises ConfigError: the file is not a state of this format (an older pickle, another file), or not of this
        aligner's method.
    """
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ConfigError(f"{setting} {path} cannot be read as an aligner state ({err.strerror or err})") from None
    if raw.startswith(_PICKLE_START):
        raise ConfigError(
            f"{setting} {path} is an aligner state of an older fibercouple (a pickle, which can run code when "
            "read): it is not read. Delete it; the next `fibercouple align --state` learns the table again and "
            "writes JSON"
        )
    try:
        data: Any = json.loads(raw, object_hook=_tagged)
    except (UnicodeDecodeError, ValueError, TypeError, RecursionError) as err:
        raise ConfigError(
            f"{setting} {path} cannot be read as an aligner state ({type(err).__name__}: {err})"
        ) from None
    if not isinstance(data, dict) or data.get("format") != _MAGIC or not isinstance(data.get("state"), dict):
        raise ConfigError(f"{setting} {path} is not an aligner state written by fibercouple align")
    try:
        aligner.load_state_dict(data["state"])
        aligner.check_state()
    except ConfigError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, OverflowError, RecursionError,
            np.linalg.LinAlgError) as err:  # fmt: skip
        raise ConfigError(
            f"{setting} {path} holds an aligner state that cannot be used ({type(err).__name__}: {str(err)[:200]}): "
            f"delete it (or give another file) and the next `fibercouple align --state` learns the table again"
        ) from None


def _plain(value: Any) -> Any:
    """A state as JSON data: arrays tagged with their dtype and shape, numpy scalars as numbers, tuples as lists."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype), "shape": list(value.shape)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


#: The dtypes a state file's arrays may have: numbers only (an object array would be no array of figures).
_DTYPES = {"float64", "float32", "int64", "int32", "bool"}


def _tagged(obj: dict[str, Any]) -> Any:
    if "__ndarray__" in obj:
        if str(obj.get("dtype")) not in _DTYPES:
            raise ValueError(f"an array of dtype {obj.get('dtype')!r} (expected one of {', '.join(sorted(_DTYPES))})")
        array = np.asarray(obj["__ndarray__"], dtype=np.dtype(obj["dtype"]))
        return array.reshape(obj["shape"])
    return obj
