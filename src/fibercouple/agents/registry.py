"""The algorithms of the paper, with its hyperparameters written out.

The paper (appendix D) used the Stable-Baselines3 / sb3-contrib defaults of version 2.3.0, or the values of their
tutorials. Library defaults change between versions, so every value the paper lists is written here explicitly;
what the paper does not list is left to the library and recorded with the run (:func:`resolved_hyperparameters`).

CrossQ: the paper lists a learning rate of 3e-4, while sb3-contrib's default is 1e-3 (SPEC §3). The paper's value is
used; set ``agent.hyperparameters = {learning_rate = 1e-3}`` for the library's.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from fibercouple.config import AgentConfig
from fibercouple.errors import ConfigError

_OFF_POLICY_COMMON: dict[str, Any] = {
    "buffer_size": 1_000_000,
    "learning_starts": 100,
    "batch_size": 256,
    "gamma": 0.99,
    "train_freq": 1,
    "gradient_steps": 1,
}


@dataclass(frozen=True)
class AlgorithmSpec:
    """An algorithm of the registry: how to import it and the paper's hyperparameters for it."""

    name: str
    loader: Callable[[], type[BaseAlgorithm]]
    hyperparameters: dict[str, Any]
    off_policy: bool
    policy_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def cls(self) -> type[BaseAlgorithm]:
        """The algorithm's class (imported on first use)."""
        return self.loader()


def _sb3(name: str) -> Callable[[], type[BaseAlgorithm]]:
    def load() -> type[BaseAlgorithm]:
        import stable_baselines3

        return getattr(stable_baselines3, name)

    return load


def _contrib(name: str) -> Callable[[], type[BaseAlgorithm]]:
    def load() -> type[BaseAlgorithm]:
        import sb3_contrib

        return getattr(sb3_contrib, name)

    return load


ALGORITHMS: dict[str, AlgorithmSpec] = {
    "tqc": AlgorithmSpec(
        "tqc",
        _contrib("TQC"),
        {
            **_OFF_POLICY_COMMON,
            "learning_rate": 3e-4,
            "tau": 0.005,
            "target_update_interval": 1,
            "top_quantiles_to_drop_per_net": 2,
        },
        off_policy=True,
        policy_kwargs={"n_critics": 2, "n_quantiles": 25},
    ),
    "sac": AlgorithmSpec(
        "sac",
        _sb3("SAC"),
        {**_OFF_POLICY_COMMON, "learning_rate": 3e-4, "tau": 0.005, "target_update_interval": 1},
        off_policy=True,
    ),
    "crossq": AlgorithmSpec(
        "crossq",
        _contrib("CrossQ"),
        {**_OFF_POLICY_COMMON, "learning_rate": 3e-4},
        off_policy=True,
    ),
    "td3": AlgorithmSpec(
        "td3",
        _sb3("TD3"),
        {
            **_OFF_POLICY_COMMON,
            "learning_rate": 1e-3,
            "tau": 0.005,
            "action_noise_sigma": 0.1,
            "policy_delay": 2,
            "target_policy_noise": 0.2,
            "target_noise_clip": 0.5,
        },
        off_policy=True,
    ),
    "ddpg": AlgorithmSpec(
        "ddpg",
        _sb3("DDPG"),
        {**_OFF_POLICY_COMMON, "learning_rate": 1e-3, "tau": 0.005, "action_noise_sigma": 0.1},
        off_policy=True,
    ),
    "ppo": AlgorithmSpec(
        "ppo",
        _sb3("PPO"),
        {
            "learning_rate": 3e-4,
            "n_steps": 2048,
            "batch_size": 64,
            "n_epochs": 10,
            "gamma": 0.99,
            "gae_lambda": 0.95,
            "clip_range": 0.2,
            "normalize_advantage": True,
            "ent_coef": 0.0,
            "vf_coef": 0.5,
            "max_grad_norm": 0.5,
        },
        off_policy=False,
    ),
    "a2c": AlgorithmSpec(
        "a2c",
        _sb3("A2C"),
        {
            "learning_rate": 7e-4,
            "n_steps": 5,
            "gamma": 0.99,
            "gae_lambda": 1.0,
            "ent_coef": 0.0,
            "vf_coef": 0.5,
            "max_grad_norm": 0.5,
            "rms_prop_eps": 1e-5,
            "use_rms_prop": True,
        },
        off_policy=False,
    ),
}

#: Keys the registry handles itself rather than passing to the algorithm.
_SPECIAL_KEYS = {"action_noise_sigma"}
#: Constructor arguments that the trainer sets; not hyperparameters.
_RESERVED_KEYS = {"policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}


def get_algorithm(name: str) -> AlgorithmSpec:
    """The registry's entry for ``name`` (case-insensitive); an unknown name is a ConfigError listing the valid ones."""
    try:
        return ALGORITHMS[name.lower()]
    except KeyError:
        raise ConfigError(f"unknown algorithm {name!r}: expected one of {', '.join(ALGORITHMS)}") from None


def build_kwargs(agent: AgentConfig, n_actions: int) -> dict[str, Any]:
    """Constructor keyword arguments for ``agent.algo``: the paper's values, then the config's overrides.

    Unknown hyperparameters are refused with the list of valid ones, before any model or env is built.
    """
    spec = get_algorithm(agent.algo)
    params = {**spec.hyperparameters, **agent.hyperparameters}
    valid = set(inspect.signature(spec.cls.__init__).parameters) - {"self"} - _RESERVED_KEYS
    unknown = sorted(set(params) - valid - _SPECIAL_KEYS)
    if unknown:
        raise ConfigError(
            f"agent.hyperparameters: {', '.join(unknown)} not accepted by {agent.algo}; valid keys: "
            f"{', '.join(sorted(valid | (_SPECIAL_KEYS if 'action_noise' in valid else set())))}"
        )
    policy_kwargs = {**spec.policy_kwargs, **params.pop("policy_kwargs", {})}
    if agent.net_arch is not None:
        policy_kwargs["net_arch"] = list(agent.net_arch)
    if agent.critic_layer_norm or agent.critic_dropout > 0 or agent.critic_ensemble is not None:
        policy_kwargs.update(critic_layer_norm=agent.critic_layer_norm, critic_dropout=agent.critic_dropout)
    if agent.critic_ensemble is not None:
        policy_kwargs.update(n_critics=agent.critic_ensemble, critic_target_subset=agent.critic_target_subset)
    if policy_kwargs:
        params["policy_kwargs"] = policy_kwargs
    sigma = params.pop("action_noise_sigma", None)
    if sigma is not None:
        if "action_noise" not in valid:
            raise ConfigError(f"agent.hyperparameters: action_noise_sigma is not accepted by {agent.algo}")
        from stable_baselines3.common.noise import NormalActionNoise

        params["action_noise"] = NormalActionNoise(mean=np.zeros(n_actions), sigma=float(sigma) * np.ones(n_actions))
    return params


def policy_for(agent: AgentConfig) -> Any:
    """The policy the model is built with: SB3's ``MlpPolicy``, or one with regularised critics (DroQ)."""
    if agent.critic_layer_norm or agent.critic_dropout > 0 or agent.critic_ensemble is not None:
        from fibercouple.agents.critics import REGULARISED_POLICIES

        return REGULARISED_POLICIES[agent.algo]
    return "MlpPolicy"


def resolved_hyperparameters(agent: AgentConfig, n_actions: int, given: dict[str, Any] | None = None) -> dict[str, Any]:
    """Every constructor argument the model is built with, library defaults included, as plain data.

    :param given: the result of :func:`build_kwargs` for ``agent``, if already built.
    """
    spec = get_algorithm(agent.algo)
    given = build_kwargs(agent, n_actions) if given is None else given
    resolved: dict[str, Any] = {"algorithm": f"{spec.cls.__module__}.{spec.cls.__name__}"}
    resolved["policy"] = _plain(policy_for(agent))
    for name, param in inspect.signature(spec.cls.__init__).parameters.items():
        if name in {"self", *_RESERVED_KEYS} or param.kind in (param.VAR_KEYWORD, param.VAR_POSITIONAL):
            continue
        value = given.get(name, param.default)
        resolved[name] = _plain(value)
    if "action_noise_sigma" in {**spec.hyperparameters, **agent.hyperparameters}:
        resolved["action_noise_sigma"] = {**spec.hyperparameters, **agent.hyperparameters}["action_noise_sigma"]
    return resolved


def _plain(value: Any) -> Any:
    if value is inspect.Parameter.empty:
        return None
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, type):
        return f"{value.__module__}.{value.__name__}"
    return repr(value)
