"""Regularised critics (DroQ: dropout and LayerNorm) for SAC and TQC, through training, checkpoints and resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from torch import nn

from fibercouple.agents.model_loading import load_model
from fibercouple.agents.registry import check_settings
from fibercouple.agents.train import train
from fibercouple.errors import ConfigError
from fibercouple.store.run_dir import RunDir
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_the_critics_carry_dropout_and_layer_norm_through_a_checkpoint(algo: str, tmp_path: Path) -> None:
    cfg = make_cfg(
        *TINY,
        f"agent.algo={algo}",
        "agent.critic_layer_norm=true",
        "agent.critic_dropout=0.01",
        "train.updates_per_step=2",
        "train.total_steps=120",
    )
    train(cfg, tmp_path / "run", reporter=quiet())
    model, _ = load_model(RunDir.open(tmp_path / "run"))
    for critic in (model.critic, model.critic_target):  # type: ignore[attr-defined]
        for net in critic.q_networks:
            kinds = [type(m) for m in net]
            assert kinds == [nn.Linear, nn.Dropout, nn.LayerNorm, nn.ReLU, nn.Linear]  # TINY: one hidden layer of 16
            assert net[1].p == 0.01
    assert not any(isinstance(m, nn.LayerNorm) for m in model.actor.modules())  # type: ignore[attr-defined]
    recorded = json.loads((tmp_path / "run" / "hyperparameters.json").read_text())
    assert recorded["policy"].endswith(f"Regularised{algo.upper()}Policy")
    resumed = train(
        RunDir.open(tmp_path / "run").config(["train.total_steps=140"]), tmp_path / "run", resume=True, reporter=quiet()
    )
    assert resumed.steps == 140


def test_regularised_critics_are_refused_where_they_do_not_apply() -> None:
    with pytest.raises(ConfigError, match=r"agent\.critic_layer_norm is for agent\.algo 'tqc' or 'sac', not 'td3'"):
        check_settings(make_cfg("agent.algo='td3'", "agent.critic_layer_norm=true"))
    with pytest.raises(ConfigError, match="crossq brings its own batch renormalisation"):
        check_settings(make_cfg("agent.algo='crossq'", "agent.critic_dropout=0.01"))
    with pytest.raises(ConfigError, match=r"agent\.critic_ensemble \(REDQ\) is for agent\.algo 'sac', not 'tqc'"):
        check_settings(make_cfg("agent.algo='tqc'", "agent.critic_ensemble=4"))
    with pytest.raises(ConfigError, match=r"agent\.critic_dropout"):
        make_cfg("agent.critic_dropout=1.5")


def test_redq_takes_a_random_subset_in_the_target_and_the_mean_for_the_actor(tmp_path: Path) -> None:
    import torch

    cfg = make_cfg(
        *TINY,
        "agent.algo=sac",
        "agent.critic_ensemble=5",
        "agent.critic_target_subset=2",
        "agent.critic_layer_norm=true",
        "train.updates_per_step=3",
        "train.total_steps=120",
    )
    train(cfg, tmp_path / "run", reporter=quiet())
    model, _ = load_model(RunDir.open(tmp_path / "run"))
    critic, target = model.critic, model.critic_target  # type: ignore[attr-defined]
    assert len(critic.q_networks) == len(target.q_networks) == 5
    obs = torch.zeros((4, *model.observation_space.shape))  # type: ignore[misc]
    actions = torch.zeros((4, 4))
    assert len(critic(obs, actions)) == 5  # the critic loss sees every head
    heads = [torch.cat(critic(obs, actions), dim=1)]
    chosen = set()
    for _ in range(20):
        subset = target(obs, actions)
        assert len(subset) == 2
        values = torch.cat(subset, dim=1)[0]
        all_target = torch.cat(tuple(net(torch.cat([obs, actions], dim=1)) for net in target.q_networks), dim=1)[0]
        chosen.add(tuple(int((all_target == v).nonzero()[0]) for v in values))
    assert len(chosen) > 3  # a fresh subset at every call
    pi_actions = torch.zeros((4, 4), requires_grad=True)
    (mean,) = critic(obs, pi_actions)  # the actor's loss: one head, the ensemble mean
    assert torch.allclose(mean, heads[0].mean(dim=1, keepdim=True))


def test_redq_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"agent.critic_ensemble \(REDQ\) is for agent.algo 'sac'"):
        check_settings(make_cfg("agent.algo='tqc'", "agent.critic_ensemble=10"))
    with pytest.raises(ConfigError, match=r"agent.critic_target_subset=12: expected 1 … agent.critic_ensemble=10"):
        make_cfg("agent.algo='sac'", "agent.critic_ensemble=10", "agent.critic_target_subset=12")
