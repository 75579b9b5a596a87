"""Loading a trained model from a checkpoint's ``model.zip`` without running code from the file.

SB3 pickles some entries of a model's ``data`` (spaces, schedules, buffer classes): :func:`safe_replacements`
rebuilds each from the run's configuration instead, so that :func:`load_algorithm` reads only JSON and tensors.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecEnv

from fibercouple.agents.checkpoint import find_checkpoint
from fibercouple.agents.kind import agent_kind
from fibercouple.agents.registry import get_algorithm, model_kwargs, policy_for
from fibercouple.config import Config
from fibercouple.env.fiber_env import spaces_of
from fibercouple.errors import CheckpointError
from fibercouple.store.run_dir import RunDir


def load_algorithm(cfg: Config, path: Path, env: VecEnv | None, safe: bool = False) -> BaseAlgorithm:
    """The model saved at ``path`` (a ``model.zip``), attached to ``env`` if given.

    :param safe: unpickle nothing of the file (:func:`safe_replacements`): for a model that is only evaluated or
        taken as a start (``evaluate``, ``compare``, ``hold``, ``--init-from``). A resume (``safe=False``) needs
        the entries SB3 pickled, such as the last observation, and is for one's own runs.
    """
    spec = get_algorithm(cfg.agent.algo)
    custom = safe_replacements(cfg, path) if safe else None
    try:
        # force_reset=False: continue from the saved last observation instead of resetting the env.
        return spec.cls.load(path, env=env, device=cfg.agent.device, force_reset=False, custom_objects=custom)
    except (zipfile.BadZipFile, EOFError, OSError, pickle.UnpicklingError) as err:
        raise CheckpointError(f"the model {path} cannot be read ({err}); the file is damaged") from None
    except ValueError as err:  # SB3 checks the spaces
        raise CheckpointError(f"the checkpoint {path} does not fit this configuration: {err}") from None


def load_model(
    run: RunDir, step: int | None = None, env: VecEnv | None = None, on_damaged: Callable[[str], None] | None = None
) -> tuple[BaseAlgorithm, int]:
    """The model of ``run`` at checkpoint ``step`` (the newest intact one if None), for evaluation or fine-tuning.

    Nothing of the file is unpickled (``safe``): a run folder from someone else loads without running its code.

    :param on_damaged: receives a sentence for each damaged checkpoint that was skipped.
    """
    info = find_checkpoint(run.checkpoints_dir, step, on_damaged)
    return load_algorithm(run.config(), info.path / "model.zip", env, safe=True), info.step


#: The entries of SB3's ``data`` that only a resumed training needs: a loaded model starts without them.
_RESUME_ONLY = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")


def safe_replacements(cfg: Config, path: Path) -> dict[str, Any]:
    """For each entry SB3 pickled into ``path``'s ``data`` (cloudpickle), the object fibercouple puts in its place.

    They are rebuilt from the run's configuration (TOML, validated): the spaces, the policy and buffer classes, the
    schedules, the action noise. Tensors are read by SB3 with ``torch.load(weights_only=True)``. So loading runs no
    code from the file; an entry fibercouple does not know how to rebuild is refused, not read.
    """
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
    from stable_baselines3.common.utils import ConstantSchedule

    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, OSError, ValueError) as err:
        raise CheckpointError(f"the model {path} cannot be read ({err}); the file is damaged") from None
    pickled = [k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v]
    spec = get_algorithm(cfg.agent.algo)
    kwargs = model_kwargs(cfg)
    policy = policy_for(cfg.agent)
    observation_space, action_space = spaces_of(cfg)
    observation_space = agent_kind(cfg).observation_space(observation_space)
    learning_rate = kwargs.get("learning_rate", data.get("learning_rate", 3e-4))
    policy_class = spec.cls.policy_aliases[policy] if isinstance(policy, str) else policy
    # The policy's keyword arguments as the algorithm completes them (A2C adds its RMSprop optimiser), from a model
    # built as SB3's own load builds it before it reads the file.
    unbuilt = spec.cls(policy=policy_class, env=None, device="cpu", _init_setup_model=False, **kwargs)  # type: ignore[call-arg]
    known: dict[str, Any] = {
        **dict.fromkeys(_RESUME_ONLY),
        "policy_class": policy_class,
        "policy_kwargs": unbuilt.policy_kwargs,
        "observation_space": observation_space,
        "action_space": action_space,
        "replay_buffer_class": kwargs.get("replay_buffer_class", ReplayBuffer),
        "rollout_buffer_class": RolloutBuffer,
        "train_freq": TrainFreq(1, TrainFrequencyUnit.STEP),  # the only one fibercouple trains with
        "learning_rate": learning_rate,
        "lr_schedule": ConstantSchedule(float(learning_rate))
        if isinstance(learning_rate, int | float)
        else learning_rate,
        "clip_range": kwargs.get("clip_range", 0.2),
        "clip_range_vf": kwargs.get("clip_range_vf"),
        # SB3's "auto", worked out here: sb3-contrib would take it from an env that a loaded model does not have.
        "target_entropy": _target_entropy(kwargs.get("target_entropy", "auto"), action_space),
        "action_noise": kwargs.get("action_noise"),
    }
    unknown = sorted(set(pickled) - set(known))
    if unknown:
        raise CheckpointError(
            f"the model {path} holds pickled entries that fibercouple does not rebuild ({', '.join(unknown)}): "
            "reading them could run code from the file, so it is not loaded"
        )
    return {key: known[key] for key in pickled}


def _target_entropy(value: Any, action_space: gym.spaces.Box) -> float:
    return -float(np.prod(action_space.shape)) if value == "auto" else float(value)
