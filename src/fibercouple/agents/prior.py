"""Prior data mixed into every batch: the aligners' demonstrations and other runs' replay buffers.

RLPD (Ball et al., ICML 2023) samples each batch half from prior data and half from the agent's own, with the prior
kept apart so that online data never overwrites it. :class:`PriorMixReplayBuffer` is SB3's ``ReplayBuffer`` with
such a second buffer, ``prior``: ``sample`` draws ``round(prior_fraction · batch_size)`` transitions from it (while
it holds any) and the rest from the online buffer. It is passed to the algorithm as its ``replay_buffer_class``,
so nothing of the algorithm changes; the checkpoints save the prior buffer beside the online one.

``train.prior`` names the sources, filled once at the start of a new run:

* ``NAME:EPISODES`` — episodes of the aligner ``NAME`` on the training bench (table steps: they count towards
  ``train.total_steps`` and are logged with the source ``prior:NAME``);
* ``RUN`` or ``RUN:STEP`` — the replay buffer of another run's checkpoint (a pre-training on the testbed); not new
  table steps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer

from fibercouple.agents.checkpoint import find_checkpoint
from fibercouple.agents.prior_buffer import PriorMixReplayBuffer
from fibercouple.agents.runlog import RunLog
from fibercouple.agents.sources import RunRef
from fibercouple.errors import ConfigError


def add_buffer_file(target: ReplayBuffer, path: Path) -> int:
    """Append every transition of a checkpoint's buffer file (``replay_buffer.npz``) to ``target``, oldest first.

    :returns: how many transitions were added.
    :raises ConfigError: the file's transitions have another shape than ``target``'s (another observation layout).
    """
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files}
    size = len(arrays["observations"])
    if arrays["observations"].shape[1:] != target.observations.shape[1:]:
        raise ConfigError(
            f"train.prior {path.parent.parent.parent}: its observations have shape {arrays['observations'].shape[2:]}, "
            f"this run's {target.observations.shape[2:]}; pre-train with the same [env] section"
        )
    if arrays["actions"].shape[1:] != target.actions.shape[1:]:
        raise ConfigError(f"train.prior {path.parent.parent.parent}: its actions have another shape than this run's")
    pos, full = int(arrays["pos"]), bool(arrays["full"])
    order = (np.arange(size) + pos) % size if full else np.arange(size)
    timeouts = arrays.get("timeouts")
    for i in order:
        truncated = bool(timeouts[i, 0]) if timeouts is not None else False
        target.add(
            arrays["observations"][i],
            arrays["next_observations"][i],
            arrays["actions"][i],
            arrays["rewards"][i],
            arrays["dones"][i],
            [{"TimeLimit.truncated": truncated}],
        )
    return size


def prior_buffer_of(model: BaseAlgorithm) -> PriorMixReplayBuffer:
    """The replay buffer of a model built with :func:`prior_buffer_kwargs`."""
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, PriorMixReplayBuffer):
        raise ConfigError("train.prior needs the model's PriorMixReplayBuffer (an off-policy algorithm)")
    return buffer


def add_prior_run(buffer: PriorMixReplayBuffer, source: RunRef, text: str, log: RunLog) -> int:
    """Put the replay buffer of ``source``'s checkpoint into ``buffer``'s prior part; returns the transitions added.

    :param text: the ``train.prior`` entry, for messages.
    """
    run = source.open()  # its observation settings were compared before anything started (StartFrom.of)
    skipped: list[str] = []
    info = find_checkpoint(run.checkpoints_dir, source.step, skipped.append)
    for message in skipped:  # a damaged newest checkpoint: said, with the step that is used instead
        log.event("warning", f"train.prior {text!r}: {message}; using step {info.step}")
    path = info.path / "replay_buffer.npz"
    if not path.is_file():
        raise ConfigError(f"train.prior {text!r}: its checkpoint {info.path.name} holds no replay buffer")
    added = add_buffer_file(buffer.prior, path)
    log.event("prior", f"prior: {added} transitions of {source.path} at step {info.step} (not new table steps)")
    return added
