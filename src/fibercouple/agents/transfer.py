"""Starting a new run from another run's learned state (``--init-from``).

SB3's ``get_parameters()`` holds the networks (target networks included, and CrossQ's batch-norm statistics) and the
optimiser states, but not the learned tensors outside a module: SAC's, TQC's and CrossQ's entropy coefficient
``log_ent_coef``. A fine-tune that lost it restarted at an entropy coefficient of 1.0 and forgot what it had
learned. :func:`initialise_from` carries every one of them, and the update counter that the delayed policy updates
of TD3 and the target updates follow. The replay buffer only comes along with ``init_replay``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer

from fibercouple.agents.checkpoint import CheckpointInfo, find_checkpoint, load_replay_buffer
from fibercouple.agents.model_loading import load_algorithm
from fibercouple.agents.residual import ALIGNER_STATE_FILE, aligner_state_carries, residual_difference, residual_env_of
from fibercouple.agents.runlog import RunLog
from fibercouple.agents.sources import RunRef
from fibercouple.aligners.align import load_state
from fibercouple.config import Config
from fibercouple.env.fiber_env import OBSERVATION_KEYS, layout_difference
from fibercouple.errors import CheckpointError, RunDirError


def fine_tune_base(init_from: str | RunRef) -> dict[str, dict[str, Any]]:
    """What a fine-tune takes from the run it starts from, unless told otherwise.

    That is its whole ``[agent]`` section (the algorithm, networks, residual aligner) and what its agent observes
    (``env.history_length``, ``env.obs_*``, ``env.max_action_steps``), so that ``train --init-from pretrained``
    needs no other setting.

    The fine-tune's ``--config`` file, ``--set`` and ``--algo`` win over these (``load_config``'s ``base``).
    """
    ref = RunRef.parse(init_from) if isinstance(init_from, str) else init_from
    try:
        source = ref.open().config()
    except RunDirError as err:
        raise RunDirError(f"--init-from {ref}: {err}") from None
    env = {key: getattr(source.env, key) for key in OBSERVATION_KEYS}
    return {"agent": source.agent.model_dump(mode="json", exclude_none=True), "env": env}


def learned_tensors(model: BaseAlgorithm) -> list[str]:
    """The names of the learned tensors that SB3 saves outside ``get_parameters()`` (e.g. ``log_ent_coef``)."""
    _, variables = model._get_torch_save_params()
    return list(variables)


def copy_learned_state(source: BaseAlgorithm, target: BaseAlgorithm) -> None:
    """Copy every learned quantity of ``source`` into ``target``.

    That is the weights, the target networks, the optimiser states, the entropy coefficient and the update
    counter; not the replay buffer.
    """
    target.set_parameters(source.get_parameters(), exact_match=True)  # type: ignore[arg-type]  # SB3 declares less
    for name in learned_tensors(source):
        value = getattr(source, name)
        if isinstance(value, torch.Tensor):
            with torch.no_grad():
                getattr(target, name).copy_(value.to(getattr(target, name).device))
    if hasattr(source, "_n_updates"):
        target._n_updates = source._n_updates


def check_init_source(
    cfg: Config, init_from: RunRef, on_damaged: Callable[[str], None] | None = None
) -> tuple[Config, CheckpointInfo]:
    """The configuration and the intact checkpoint that ``--init-from`` names; refused if it cannot serve ``cfg``.

    :param on_damaged: told of each damaged checkpoint skipped for an older one.
    """
    try:
        source = init_from.open()
    except RunDirError as err:
        raise RunDirError(f"--init-from {init_from}: {err}") from None
    source_cfg = source.config()
    if source_cfg.agent.algo != cfg.agent.algo:
        raise CheckpointError(
            f"--init-from {init_from}: that run trained {source_cfg.agent.algo}, this one {cfg.agent.algo}; "
            "the weights only fit the same algorithm"
        )
    differs = layout_difference(cfg, source_cfg) or residual_difference(cfg, source_cfg)
    if differs is not None:  # the same shape may mean other numbers: compared by the settings
        raise CheckpointError(f"--init-from {init_from}: that run had {differs}; its weights read other observations")
    try:
        return source_cfg, find_checkpoint(source.checkpoints_dir, init_from.step, on_damaged)
    except CheckpointError as err:
        raise CheckpointError(f"--init-from {init_from}: {err}") from None


def initialise_from(
    model: BaseAlgorithm,
    cfg: Config,
    init_from: RunRef,
    source: tuple[Config, CheckpointInfo],
    init_replay: bool,
    log: RunLog,
    train_env: gym.Env | None = None,
) -> None:
    """Start ``model`` from the learned state (and optionally the replay buffer) of another run's checkpoint.

    :param source: that run's configuration and checkpoint, as :func:`check_init_source` found them.
    :param train_env: the training env: a residual agent's aligner in it takes the source's aligner state, unless
        the source learned on a family of tables.
    """
    source_cfg, info = source
    other = load_algorithm(source_cfg, info.path / "model.zip", None, safe=True)
    if other.observation_space.shape != model.observation_space.shape:
        raise CheckpointError(
            f"--init-from {init_from}: its observations have shape {other.observation_space.shape}, this run's "
            f"{model.observation_space.shape} (check env.history_length and the env.obs_* flags)"
        )
    if other.action_space.shape != model.action_space.shape:
        raise CheckpointError(
            f"--init-from {init_from}: its actions have shape {other.action_space.shape}, this run's "
            f"{model.action_space.shape}"
        )
    try:
        copy_learned_state(other, model)
    except (ValueError, RuntimeError) as err:
        raise CheckpointError(f"--init-from {init_from}: the networks differ ({err}); check agent.net_arch") from None
    if init_replay:
        if not (info.path / "replay_buffer.npz").is_file():
            raise CheckpointError(
                f"--init-replay: {info.path} holds no replay buffer (a shipped agent comes without one); "
                "start from its weights alone"
            )
        buffer = getattr(model, "replay_buffer", None)
        if not isinstance(buffer, ReplayBuffer):
            raise CheckpointError(f"--init-replay: {cfg.agent.algo} has no replay buffer")
        load_replay_buffer(buffer, info.path / "replay_buffer.npz")
    carried = ", ".join(["weights", "optimisers", *learned_tensors(other)])
    residual = None if train_env is None else residual_env_of(train_env)
    carries = residual is not None and aligner_state_carries(source_cfg)
    if carries:  # the aligner is part of a residual agent: it comes along, and goes on learning here
        assert residual is not None
        load_state(residual.residual.aligner, info.path / ALIGNER_STATE_FILE, f"--init-from {init_from}:")
        carried += ", the residual aligner's state"
    said = f"{carried} from {info.path}" + (" with its replay buffer" if init_replay else "")
    if residual is not None and not carries:
        said += "; the residual aligner starts new on this table (the source learned on a family of tables)"
    log.event("init_from", said, 0, False)
