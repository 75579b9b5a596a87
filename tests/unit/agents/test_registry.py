from __future__ import annotations

import pytest

from fibercouple.agents import ALGORITHMS, build_kwargs, get_algorithm, resolved_hyperparameters
from fibercouple.agents.registry import check_settings
from fibercouple.config import AgentConfig, ConfigError
from tests.conftest import make_cfg


def test_the_papers_hyperparameters_are_written_out() -> None:
    tqc = build_kwargs(AgentConfig(algo="tqc"), 4)
    assert tqc["learning_rate"] == 3e-4 and tqc["buffer_size"] == 1_000_000 and tqc["learning_starts"] == 100
    assert tqc["batch_size"] == 256 and tqc["tau"] == 0.005 and tqc["gamma"] == 0.99
    assert tqc["train_freq"] == 1 and tqc["gradient_steps"] == 1
    assert tqc["top_quantiles_to_drop_per_net"] == 2
    assert tqc["policy_kwargs"] == {"n_critics": 2, "n_quantiles": 25}
    # CrossQ: the paper's 3e-4, not sb3-contrib's default 1e-3.
    assert build_kwargs(AgentConfig(algo="crossq"), 4)["learning_rate"] == 3e-4
    td3 = build_kwargs(AgentConfig(algo="td3"), 4)
    assert td3["learning_rate"] == 1e-3 and td3["action_noise"]._sigma.tolist() == [0.1] * 4
    ppo = build_kwargs(AgentConfig(algo="ppo"), 4)
    assert (ppo["n_steps"], ppo["batch_size"], ppo["n_epochs"], ppo["gae_lambda"]) == (2048, 64, 10, 0.95)
    a2c = build_kwargs(AgentConfig(algo="a2c"), 4)
    assert (a2c["learning_rate"], a2c["n_steps"], a2c["rms_prop_eps"]) == (7e-4, 5, 1e-5)


def test_overrides_and_network_size() -> None:
    kwargs = build_kwargs(AgentConfig(algo="sac", hyperparameters={"gradient_steps": 4}, net_arch=[64, 64]), 4)
    assert kwargs["gradient_steps"] == 4 and kwargs["policy_kwargs"] == {"net_arch": [64, 64]}
    assert build_kwargs(AgentConfig(algo="tqc", net_arch=[8]), 4)["policy_kwargs"]["n_quantiles"] == 25


def test_resolved_values_include_library_defaults() -> None:
    resolved = resolved_hyperparameters(AgentConfig(algo="sac"), 4)
    assert resolved["algorithm"].endswith("SAC")
    assert resolved["ent_coef"] == "auto" and resolved["learning_rate"] == 3e-4
    for name in ALGORITHMS:
        assert resolved_hyperparameters(AgentConfig(algo=name), 4)["gamma"] == 0.99


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ValueError, match=r"lr not accepted by sac; valid keys: .*learning_rate"):
        build_kwargs(AgentConfig(algo="sac", hyperparameters={"lr": 1e-3}), 4)
    with pytest.raises(ValueError, match=r"agent\.algo='dqn': unknown algorithm, expected one of tqc, sac"):
        get_algorithm("dqn")
    with pytest.raises(ConfigError, match=r"agent\.algo='dqn'"):
        check_settings(make_cfg("agent.algo=dqn"))
    with pytest.raises(ValueError, match="action_noise_sigma"):
        build_kwargs(AgentConfig(algo="ppo", hyperparameters={"action_noise_sigma": 0.1}), 4)
