"""Checkpoints that let a run continue exactly where it stopped.

A checkpoint is a folder ``checkpoints/step_<N>/`` with

* ``model.zip`` — the model (SB3 ``save``: weights, optimisers, step count, the last observation);
* ``prior_buffer.npz`` — with ``train.prior``: the prior buffer, kept apart from the online one;
* ``replay_buffer.npz`` — the filled part of the replay buffer only (the paper's code dumped GBs every 1000 steps);
* ``residual_aligner.json`` — a residual agent's aligner (``agent.residual``), as JSON: what ``evaluate`` and
  ``--init-from`` read of it without unpickling;
* ``state.pkl`` — the training and evaluation envs (env, reset procedure, bench, wrappers), the callbacks (goal
  schedule, episode counters) and every random state (torch, numpy, python, the action space);
* ``meta.json`` — step, algorithm, spaces, versions, and the size and SHA-256 of each file above, written last.

It is written into a temporary folder that is renamed into place only when complete, so a process killed while
writing leaves the previous checkpoint intact; incomplete folders are ignored and cleaned up. The last K are kept.
Before a checkpoint is used its files are checked against the sizes and checksums of its manifest: a damaged one (a
disk error, a truncated copy) is skipped with a warning that names the file, and the newest intact one is used.
:func:`checkpoint_contents` lists what goes in, in one place. :class:`RunCheckpointer` writes a run's checkpoints;
:func:`load_model` reads a run's model back (for evaluation, fine-tuning or holding).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import random
import shutil
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv

from fibercouple.agents.residual import ALIGNER_STATE_FILE, ResidualEnv
from fibercouple.aligners.align import save_state
from fibercouple.env.fiber_env import FiberCouplingEnv
from fibercouple.errors import CheckpointError
from fibercouple.store.run_dir import package_versions

PREFIX = "step_"
_TMP_PREFIX = ".tmp-"
_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


@dataclass(frozen=True)
class CheckpointInfo:
    """A complete checkpoint: its training step and its folder."""

    step: int
    path: Path


# -- env states ------------------------------------------------------------------------------------------------
def env_state(env: gym.Env) -> dict[str, Any]:
    """The state of an env and of the wrappers around it that carry state (TimeLimit, Monitor)."""
    state: dict[str, Any] = {}
    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, gym.wrappers.TimeLimit):
            state["time_limit_elapsed"] = layer._elapsed_steps
        if isinstance(layer, Monitor):
            state["monitor"] = {
                "rewards": list(layer.rewards),
                "needs_reset": layer.needs_reset,
                "episode_returns": list(layer.episode_returns),
                "episode_lengths": list(layer.episode_lengths),
                "episode_times": list(layer.episode_times),
                "total_steps": layer.total_steps,
            }
        if isinstance(layer, gym.wrappers.OrderEnforcing):
            state["has_reset"] = layer._has_reset
        if isinstance(layer, ResidualEnv):
            state["residual"] = layer.residual.state_dict()
        layer = layer.env
    if not isinstance(layer, FiberCouplingEnv):
        raise CheckpointError(f"cannot checkpoint an env of type {type(layer).__name__}")
    state["env"] = layer.get_state()
    return state


def set_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    """Restore what :func:`env_state` saved, into the same stack of wrappers."""
    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, gym.wrappers.TimeLimit) and "time_limit_elapsed" in state:
            layer._elapsed_steps = state["time_limit_elapsed"]
        if isinstance(layer, Monitor) and "monitor" in state:
            m = state["monitor"]
            layer.rewards = list(m["rewards"])
            layer.needs_reset = m["needs_reset"]
            layer.episode_returns = list(m["episode_returns"])
            layer.episode_lengths = list(m["episode_lengths"])
            layer.episode_times = list(m["episode_times"])
            layer.total_steps = m["total_steps"]
        if isinstance(layer, gym.wrappers.OrderEnforcing) and "has_reset" in state:
            layer._has_reset = state["has_reset"]
        if isinstance(layer, ResidualEnv):
            if "residual" not in state:
                raise CheckpointError("the checkpoint holds no residual aligner state, but this run is residual")
            layer.residual.load_state_dict(state["residual"])
        if isinstance(layer, gym.wrappers.PassiveEnvChecker):
            # Its one-off checks ran in the original process; they compare with data it no longer holds.
            layer.checked_reset = layer.checked_step = layer.checked_data_reuse = True
        layer = layer.env
    layer.set_state(state["env"])


# -- random states ---------------------------------------------------------------------------------------------
def random_states(model: BaseAlgorithm) -> dict[str, Any]:
    """The global random states that SB3 draws from, and the action space's."""
    # SB3 draws from the global torch/numpy/python states (policy sampling, buffer sampling, warm-up actions).
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }


def set_random_states(model: BaseAlgorithm, states: dict[str, Any]) -> None:
    """Restore :func:`random_states`."""
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])
    model.action_space.np_random.bit_generator.state = states["action_space"]


# -- replay buffer ---------------------------------------------------------------------------------------------
#: The prior buffer of ``train.prior`` in a checkpoint, beside ``replay_buffer.npz``.
PRIOR_BUFFER_FILE = "prior_buffer.npz"


def load_replay_buffers(buffer: ReplayBuffer, checkpoint_path: Path) -> None:
    """Fill ``buffer`` (and its prior buffer, if it has one) from a checkpoint's files."""
    load_replay_buffer(buffer, checkpoint_path / "replay_buffer.npz")
    prior = getattr(buffer, "prior", None)
    if isinstance(prior, ReplayBuffer):
        path = checkpoint_path / PRIOR_BUFFER_FILE
        if not path.is_file():
            raise CheckpointError(
                f"{checkpoint_path} holds no prior buffer ({PRIOR_BUFFER_FILE}), yet train.prior is set"
            )
        load_replay_buffer(prior, path)


def save_replay_buffer(buffer: ReplayBuffer, path: Path) -> None:
    """The filled part of ``buffer`` as a compressed-free npz (fast to write, a few MB per 1e4 steps)."""
    size = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:size] for name in _BUFFER_FIELDS if getattr(buffer, name, None) is not None}
    with path.open("wb") as fh:
        np.savez(fh, pos=np.array(buffer.pos), full=np.array(buffer.full), **arrays)
        fh.flush()
        os.fsync(fh.fileno())


def load_replay_buffer(buffer: ReplayBuffer, path: Path) -> None:
    """Fill ``buffer`` from :func:`save_replay_buffer`'s file, refusing one of another shape or a damaged one."""
    try:
        _load_replay_buffer(buffer, path)
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"the replay buffer {path} cannot be read ({err}); the file is damaged") from None


def _load_replay_buffer(buffer: ReplayBuffer, path: Path) -> None:
    with np.load(path) as data:
        for name in _BUFFER_FIELDS:
            if name in data.files and getattr(buffer, name, None) is not None:
                values = data[name]
                target = getattr(buffer, name)
                if values.shape[1:] != target.shape[1:] or len(values) > len(target):
                    raise CheckpointError(
                        f"replay buffer field {name} has shape {values.shape}, the model's buffer {target.shape}"
                    )
                target[: len(values)] = values
        buffer.pos = int(data["pos"])
        buffer.full = bool(data["full"])


# -- the checkpoint itself ------------------------------------------------------------------------------------
def checkpoint_contents(
    model: BaseAlgorithm,
    train_env: VecEnv,
    eval_env: gym.Env | None,
    callbacks_state: dict[str, Any],
    env_states: tuple[dict[str, Any], dict[str, Any] | None] | None = None,
) -> dict[str, Any]:
    """Everything a checkpoint holds besides the model and the buffer.

    :param env_states: (training env, evaluation env) states taken earlier, for a step that failed half way.
    """
    if env_states is None:
        env_states = (env_state(_single_env(train_env)), None if eval_env is None else env_state(eval_env))
    return {
        "step": int(model.num_timesteps),
        "train_env": env_states[0],
        "eval_env": env_states[1],
        "callbacks": callbacks_state,
        "random": random_states(model),
    }


def _single_env(vec_env: VecEnv) -> gym.Env:
    envs = getattr(vec_env, "envs", None)
    if not envs or len(envs) != 1:
        raise CheckpointError("checkpoints support one training env in a DummyVecEnv")
    return envs[0]


def list_checkpoints(checkpoints_dir: Path) -> list[CheckpointInfo]:
    """Complete checkpoints, oldest first."""
    if not checkpoints_dir.is_dir():
        return []
    found = []
    for child in checkpoints_dir.iterdir():
        if child.name.startswith(PREFIX) and (child / "meta.json").is_file():
            try:
                found.append(CheckpointInfo(int(child.name[len(PREFIX) :]), child))
            except ValueError:
                continue
    return sorted(found, key=lambda c: c.step)


def find_checkpoint(
    checkpoints_dir: Path, step: int | None = None, on_damaged: Callable[[str], None] | None = None
) -> CheckpointInfo:
    """The intact checkpoint at ``step``, or the newest intact one.

    :param on_damaged: receives one sentence per damaged checkpoint that was skipped.
    """
    available = list_checkpoints(checkpoints_dir)
    if not available:
        raise CheckpointError(f"no complete checkpoint in {checkpoints_dir}")
    if step is not None:
        for info in available:
            if info.step == step:
                verify_checkpoint(info)
                return info
        raise CheckpointError(
            f"no checkpoint at step {step} in {checkpoints_dir}; available: {', '.join(str(c.step) for c in available)}"
        )
    damaged = []
    for info in reversed(available):
        try:
            verify_checkpoint(info)
        except CheckpointError as err:
            damaged.append(str(err))
            if on_damaged is not None:
                on_damaged(f"{err}; it is skipped")  # a sentence: whoever shows it gives it its prefix
            continue
        # A folder of a newer step without its manifest: written to the end once (a manifest is written last, and
        # a folder only renamed into place after it), then damaged — never a checkpoint still being written.
        for orphan in _without_manifest(checkpoints_dir, info.step):
            if on_damaged is not None:
                on_damaged(f"checkpoint {orphan} is damaged: its meta.json is missing; it is skipped")
        return info
    raise CheckpointError(f"every checkpoint in {checkpoints_dir} is damaged: " + "; ".join(damaged))


def _without_manifest(checkpoints_dir: Path, after_step: int) -> list[Path]:
    """Checkpoint folders of a step after ``after_step`` that lack their ``meta.json``, newest first."""
    found = []
    for child in checkpoints_dir.iterdir():
        if child.name.startswith(PREFIX) and not (child / "meta.json").is_file():
            try:
                if int(child.name[len(PREFIX) :]) > after_step:
                    found.append(child)
            except ValueError:
                continue
    return sorted(found, reverse=True)


def verify_checkpoint(info: CheckpointInfo) -> None:
    """Check each file of a checkpoint against the size and SHA-256 in its manifest; raise naming a damaged one.

    Checkpoints written before manifests held checksums are accepted as they are.
    """
    try:
        expected = json.loads((info.path / "meta.json").read_text()).get("files", {})
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint {info.path}: meta.json cannot be read ({err})") from None
    for name, want in expected.items():
        path = info.path / name
        if not path.is_file():
            raise CheckpointError(f"checkpoint {info.path} is damaged: {name} is missing")
        have = fingerprint(path)
        if have != want:
            raise CheckpointError(
                f"checkpoint {info.path} is damaged: {name} has {have['bytes']} bytes and SHA-256 "
                f"{have['sha256'][:12]}…, its manifest says {want['bytes']} bytes and {want['sha256'][:12]}…"
            )


def fingerprint(path: Path) -> dict[str, Any]:
    """The size (bytes) and SHA-256 of a file, as a checkpoint's manifest holds them."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


def write_checkpoint(
    checkpoints_dir: Path,
    model: BaseAlgorithm,
    train_env: VecEnv,
    eval_env: gym.Env | None,
    callbacks_state: dict[str, Any],
    keep: int,
    env_states: tuple[dict[str, Any], dict[str, Any] | None] | None = None,
) -> CheckpointInfo:
    """Write a checkpoint atomically and keep the last ``keep``."""
    step = int(model.num_timesteps)
    checkpoints_dir.mkdir(parents=True, exist_ok=True)
    final = checkpoints_dir / f"{PREFIX}{step:09d}"
    tmp = checkpoints_dir / f"{_TMP_PREFIX}{PREFIX}{step:09d}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        _write_contents(tmp, model, checkpoint_contents(model, train_env, eval_env, callbacks_state, env_states))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # a full disk, say: the folder stays as it was
        raise
    if final.exists():
        _replace_existing(final)
    os.replace(tmp, final)
    _fsync_dir(checkpoints_dir)
    for old in list_checkpoints(checkpoints_dir)[:-keep]:
        shutil.rmtree(old.path, ignore_errors=True)
    clean_incomplete(checkpoints_dir)
    return CheckpointInfo(step, final)


def _replace_existing(final: Path) -> None:
    """Make room for a new checkpoint of ``final``'s step.

    An intact one (the state a resume started from, written again) is replaced; a damaged one is kept beside,
    renamed, since its files may still be the only copy of its steps.
    """
    try:
        verify_checkpoint(CheckpointInfo(int(final.name[len(PREFIX) :]), final))
    except (CheckpointError, ValueError):
        aside = final.with_name(f"damaged-{final.name}-{time.strftime('%Y%m%d-%H%M%S')}")
        os.replace(final, aside)
        return
    shutil.rmtree(final)


def _write_contents(tmp: Path, model: BaseAlgorithm, contents: dict[str, Any]) -> None:
    """The files of a checkpoint, in ``tmp``: the model, its buffers, the state, and last the fingerprints."""
    step = int(model.num_timesteps)
    model.save(tmp / "model.zip")
    buffer = getattr(model, "replay_buffer", None)
    if isinstance(buffer, ReplayBuffer):
        save_replay_buffer(buffer, tmp / "replay_buffer.npz")
        prior = getattr(buffer, "prior", None)
        if isinstance(prior, ReplayBuffer):  # train.prior: kept apart, saved apart
            save_replay_buffer(prior, tmp / PRIOR_BUFFER_FILE)
    residual = contents["train_env"].get("residual")
    if residual is not None:  # the aligner of a residual agent, readable without unpickling (evaluate, --init-from)
        save_state(residual["aligner"], tmp / ALIGNER_STATE_FILE)
    with (tmp / "state.pkl").open("wb") as fh:
        pickle.dump(contents, fh, protocol=pickle.HIGHEST_PROTOCOL)
        fh.flush()
        os.fsync(fh.fileno())
    meta = {
        "step": step,
        "algorithm": type(model).__name__,
        "observation_shape": list(model.observation_space.shape or ()),
        "action_shape": list(model.action_space.shape or ()),
        "replay_buffer": isinstance(buffer, ReplayBuffer),
        "versions": package_versions(),
    }
    meta["files"] = {f.name: fingerprint(f) for f in sorted(tmp.iterdir())}
    _write_synced(tmp / "meta.json", json.dumps(meta, indent=2))


def clean_incomplete(checkpoints_dir: Path) -> None:
    """Remove folders left by a process killed while writing."""
    if checkpoints_dir.is_dir():
        for child in checkpoints_dir.iterdir():
            if child.name.startswith(_TMP_PREFIX) and f"-{os.getpid()}" not in child.name:
                shutil.rmtree(child, ignore_errors=True)


def read_checkpoint(info: CheckpointInfo) -> tuple[dict[str, Any], dict[str, Any]]:
    """(meta, state) of a checkpoint."""
    try:
        meta = json.loads((info.path / "meta.json").read_text())
        with (info.path / "state.pkl").open("rb") as fh:
            state = pickle.load(fh)
    except (OSError, ValueError, pickle.UnpicklingError, EOFError) as err:
        raise CheckpointError(f"checkpoint {info.path} cannot be read: {err}") from None
    return meta, state


def _write_synced(path: Path, text: str) -> None:
    with path.open("w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# -- a run's checkpointer -----------------------------------------------------------------------------------------
EnvStates = tuple[dict[str, Any], dict[str, Any] | None]


class RunCheckpointer:
    """Writes a run's checkpoints: the model, its buffer, the env states and the callbacks' states.

    Before each env step of an off-policy algorithm it keeps a snapshot of the env states, so that a step that
    fails half way (a device error) is saved as if it never happened.

    :param checkpoints_dir: the run's ``checkpoints/`` folder.
    :param train_env: the training env (a one-env vector env); ``eval_env`` the evaluation env, if any.
    :param keep: the last K checkpoints are kept.
    :param callbacks_state: returns the callbacks' states at the time of a save.
    :param on_saved: told the step and folder name of each checkpoint written (the run's log).
    """

    def __init__(
        self,
        checkpoints_dir: Path,
        model: BaseAlgorithm,
        train_env: VecEnv,
        eval_env: gym.Env | None,
        keep: int,
        callbacks_state: Callable[[], dict[str, Any]],
        on_saved: Callable[[int, str], None] = lambda step, name: None,
    ) -> None:
        """See the class docstring."""
        self.checkpoints_dir, self.model, self.keep = checkpoints_dir, model, keep
        self.train_env, self.eval_env = train_env, eval_env
        self.callbacks_state, self.on_saved = callbacks_state, on_saved
        self.last_step: int | None = None
        self._snapshot: EnvStates | None = None

    def env_states(self) -> EnvStates:
        """The states of the training env and of the evaluation env (None without one)."""
        evaluation = None if self.eval_env is None else env_state(self.eval_env)
        return env_state(_single_env(self.train_env)), evaluation

    def save(self, env_states: EnvStates | None = None) -> CheckpointInfo:
        """Write a checkpoint of the current state (with ``env_states`` taken earlier, if given)."""
        info = write_checkpoint(
            self.checkpoints_dir,
            self.model,
            self.train_env,
            self.eval_env,
            self.callbacks_state(),
            self.keep,
            env_states,
        )
        self.on_saved(info.step, info.path.name)
        self.last_step = info.step
        return info

    def save_if_new(self, step: int) -> None:
        """Write a checkpoint unless one was written at ``step``."""
        if step != self.last_step:
            self.save()

    def snapshot(self) -> None:
        """Remember the env states of this safe point."""
        self._snapshot = self.env_states()

    def save_last_safe_point(self) -> CheckpointInfo | None:
        """After a step failed half way: a checkpoint of the last safe point, or the latest one written."""
        if self._snapshot is not None:
            return self.save(self._snapshot)
        checkpoints = list_checkpoints(self.checkpoints_dir)
        return checkpoints[-1] if checkpoints else None
