"""The algorithms of the paper, with its hyperparameters written out.

The paper (appendix D) used the Stable-Baselines3 / sb3-contrib defaults of version 2.3.0, or the values of their
tutorials. Library defaults change between versions, so every value the paper lists is written here explicitly;
what the paper does not list is left to the library and recorded with the run (:func:`resolved_hyperparameters`).

CrossQ: the paper lists a learning rate of 3e-4, while sb3-contrib's default is 1e-3 (SPEC §3). The paper's value is
used; set ``agent.hyperparameters = {learning_rate = 1e-3}`` for the library's.
"""

from __future__ import annotations

import inspect
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fibercouple.config import AgentConfig, Config
from fibercouple.errors import ConfigError

if TYPE_CHECKING:  # Stable-Baselines3 loads with the first algorithm used: the names are read without it (help)
    from stable_baselines3.common.base_class import BaseAlgorithm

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
    """An algorithm of the registry: everything fibercouple knows of it, in one place.

    :param name: the name of ``agent.algo``.
    :param loader: imports its class (on first use: sb3-contrib loads only when needed).
    :param hyperparameters: the paper's values (appendix D), written out.
    :param off_policy: it learns from a replay buffer (so it can take demonstrations, prior data, the
        asynchronous learner and more updates per step).
    :param policy_kwargs: the paper's network settings.
    :param critic_options: the ``agent.critic_*`` options it takes: ``layer_norm``, ``dropout``, ``ensemble``.
    :param regularised_policy: imports the policy its critic options build (:mod:`fibercouple.agents.critics`).
    :param log_interval: ``learn()``'s ``log_interval`` (episodes between SB3's log points off-policy, rollouts
        on-policy): SB3's defaults, which the paper's curves were logged with.
    :param actor_head: how its actor ends, which a residual agent zeroes to start as its aligner: ``gaussian``
        (``actor.mu`` and ``actor.log_std`` layers: SAC, TQC, CrossQ), ``deterministic`` (``actor.mu``, a sequence,
        and its target: TD3, DDPG) or ``policy`` (``action_net`` and ``log_std``: PPO, A2C).
    :param critic: its Q-function, which the deferring rule asks: ``twin`` (a value per critic), ``quantiles``
        (TQC: each critic's quantiles) or None (on-policy: none).
    :param steps_per_s: training steps per second on one core (``benchmarks/train_speed.py``), for the cost of a
        study; None: not measured.
    :param in_commission: ``commission``'s agent stage offers to pre-train it.
    """

    name: str
    loader: Callable[[], type[BaseAlgorithm]]
    hyperparameters: dict[str, Any]
    off_policy: bool
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    critic_options: frozenset[str] = frozenset()
    regularised_policy: Callable[[], type] | None = None
    log_interval: int = 4
    actor_head: str = "gaussian"
    critic: str | None = "twin"
    steps_per_s: float | None = None
    in_commission: bool = False

    @property
    def n_steps(self) -> int | None:
        """An on-policy algorithm's rollout length (its paper value), None off-policy."""
        return None if self.off_policy else int(self.hyperparameters["n_steps"])

    @property
    def cls(self) -> type[BaseAlgorithm]:
        """The algorithm's class (imported on first use)."""
        return self.loader()


def _sb3(name: str) -> Callable[[], type[BaseAlgorithm]]:
    def load() -> type[BaseAlgorithm]:
        import stable_baselines3

        return getattr(stable_baselines3, name)

    return load


def _critics(name: str) -> Callable[[], type]:
    def load() -> type:
        from fibercouple.agents import critics

        return getattr(critics, name)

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
        critic_options=frozenset({"layer_norm", "dropout"}),
        regularised_policy=_critics("RegularisedTQCPolicy"),
        critic="quantiles",
        steps_per_s=35.3,
        in_commission=True,
    ),
    "sac": AlgorithmSpec(
        "sac",
        _sb3("SAC"),
        {**_OFF_POLICY_COMMON, "learning_rate": 3e-4, "tau": 0.005, "target_update_interval": 1},
        off_policy=True,
        critic_options=frozenset({"layer_norm", "dropout", "ensemble"}),
        regularised_policy=_critics("RegularisedSACPolicy"),
        steps_per_s=70.8,
        in_commission=True,
    ),
    "crossq": AlgorithmSpec(
        "crossq",
        _contrib("CrossQ"),
        {**_OFF_POLICY_COMMON, "learning_rate": 3e-4},
        off_policy=True,
        steps_per_s=7.8,
        in_commission=True,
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
        actor_head="deterministic",
        steps_per_s=72.5,
        in_commission=True,
    ),
    "ddpg": AlgorithmSpec(
        "ddpg",
        _sb3("DDPG"),
        {**_OFF_POLICY_COMMON, "learning_rate": 1e-3, "tau": 0.005, "action_noise_sigma": 0.1},
        off_policy=True,
        actor_head="deterministic",
        steps_per_s=80.9,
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
        log_interval=1,
        actor_head="policy",
        critic=None,
        steps_per_s=1046.5,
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
        log_interval=100,
        actor_head="policy",
        critic=None,
        steps_per_s=869.7,
    ),
}

#: Keys the registry handles itself rather than passing to the algorithm.
_SPECIAL_KEYS = {"action_noise_sigma"}
#: Constructor arguments that the trainer sets; not hyperparameters.
_RESERVED_KEYS = {"policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}


def spec_of(model: BaseAlgorithm) -> AlgorithmSpec:
    """The registry's entry of ``model``'s algorithm (its class, or the class it derives from)."""
    found = ALGORITHMS.get(type(model).__name__.lower())
    if found is not None:
        return found
    for spec in ALGORITHMS.values():
        if isinstance(model, spec.cls):
            return spec
    raise ConfigError(f"a model of {type(model).__name__}: not an algorithm of the registry ({', '.join(ALGORITHMS)})")


def residual_entropy_target(n_axes: int, noise: float) -> float:
    """The entropy of a Gaussian of spread ``noise`` per axis (nats): SAC's target for a residual agent.

    SAC's default, −1 per axis, is a spread of 0.09; this keeps the agent's exploration where it started.
    """
    return float(n_axes * 0.5 * np.log(2.0 * np.pi * np.e * noise**2))


def get_algorithm(name: str) -> AlgorithmSpec:
    """The registry's entry for ``name`` (case-insensitive); an unknown name is a ConfigError listing the valid ones."""
    try:
        return ALGORITHMS[name.lower()]
    except KeyError:
        raise ConfigError(f"agent.algo={name!r}: unknown algorithm, expected one of {', '.join(ALGORITHMS)}") from None


#: What a hyperparameter of the registry's algorithms may be: (kinds accepted, lowest, highest, what it is).
#: Bounds are inclusive; ``None`` leaves a side open. Keys not listed are checked by the algorithm's signature.
_HYPERPARAMETER_RULES: dict[str, tuple[tuple[type, ...], float | None, float | None, str]] = {
    "learning_rate": ((int, float), 1e-12, None, "a positive number"),
    "buffer_size": ((int,), 1, None, "a whole number of transitions ≥ 1"),
    "learning_starts": ((int,), 0, None, "a whole number of steps ≥ 0"),
    "batch_size": ((int,), 1, None, "a whole number ≥ 1"),
    "tau": ((int, float), 1e-12, 1, "a number in (0, 1]"),
    "gamma": ((int, float), 0, 1, "a number in [0, 1]"),
    "train_freq": ((int,), 1, None, "a whole number of steps ≥ 1"),
    "gradient_steps": ((int,), -1, None, "a whole number ≥ 1, or -1 (as many as env steps)"),
    "target_update_interval": ((int,), 1, None, "a whole number ≥ 1"),
    "policy_delay": ((int,), 1, None, "a whole number ≥ 1"),
    "target_policy_noise": ((int, float), 0, None, "a number ≥ 0"),
    "target_noise_clip": ((int, float), 0, None, "a number ≥ 0"),
    "action_noise_sigma": ((int, float), 0, None, "a number ≥ 0"),
    "top_quantiles_to_drop_per_net": ((int,), 0, None, "a whole number ≥ 0"),
    "n_steps": ((int,), 1, None, "a whole number ≥ 1"),
    "n_epochs": ((int,), 1, None, "a whole number ≥ 1"),
    "gae_lambda": ((int, float), 0, 1, "a number in [0, 1]"),
    "clip_range": ((int, float), 1e-12, None, "a positive number"),
    "vf_coef": ((int, float), 0, None, "a number ≥ 0"),
    "max_grad_norm": ((int, float), 1e-12, None, "a positive number"),
    "rms_prop_eps": ((int, float), 1e-12, None, "a positive number"),
}


def _check_hyperparameter(key: str, value: Any) -> None:
    rule = _HYPERPARAMETER_RULES.get(key)
    if key == "ent_coef":
        if isinstance(value, str) and re.fullmatch(r"auto(_\d+(\.\d*)?(e-?\d+)?)?", value):
            return
        rule = ((int, float), 0, None, "a number ≥ 0, 'auto' or 'auto_<initial value>'")
    if rule is None:
        return
    kinds, low, high, expected = rule
    ok = isinstance(value, kinds) and not isinstance(value, bool)
    if ok and isinstance(value, float):
        ok = math.isfinite(value)
    if ok and low is not None:
        ok = value >= low and not (key == "gradient_steps" and value == 0)
    if ok and high is not None:
        ok = value <= high
    if not ok:
        raise ConfigError(f"agent.hyperparameters.{key}={value!r}: expected {expected}")


def check_settings(cfg: Config) -> None:
    """Refuse, with the key, the value and what is expected, what ``cfg.agent.algo`` cannot do.

    Hyperparameter values, the critic options it takes, and the training settings that need a replay buffer.
    Called before any run folder is made or anything moves (``train``, studies, ``config show``).

    :raises ConfigError: the first setting that does not fit.
    """
    agent, tr = cfg.agent, cfg.train
    spec = get_algorithm(agent.algo)
    for key, value in agent.hyperparameters.items():
        _check_hyperparameter(key, value)
    build_kwargs(agent, cfg.n_axes)  # names the algorithm does not take
    asked = {
        "ensemble": ("agent.critic_ensemble (REDQ)", agent.critic_ensemble is not None),
        "layer_norm": ("agent.critic_layer_norm", agent.critic_layer_norm),
        "dropout": ("agent.critic_dropout", agent.critic_dropout > 0),
    }
    for option, (key, used) in asked.items():
        if used and option not in spec.critic_options:
            takers = [name for name, other in ALGORITHMS.items() if option in other.critic_options]
            raise ConfigError(
                f"{key} is for agent.algo {' or '.join(repr(t) for t in takers)}, not {agent.algo!r}"
                + (" (crossq brings its own batch renormalisation)" if agent.algo == "crossq" else "")
            )
    actor_settings = {
        "actor_warmup_updates": (tr.actor_warmup_updates, 0),
        "actor_lr_factor": (tr.actor_lr_factor, 1.0),
        "actor_anchor": (tr.actor_anchor, 0.0),
    }
    for key, (value, neutral) in actor_settings.items():
        if value is not None and value != neutral and not spec.off_policy:
            raise ConfigError(
                f"train.{key}={value} guides an actor with its own optimiser; agent.algo={agent.algo!r} updates "
                f"actor and critic together: leave it unset"
            )
    if spec.off_policy:
        train_freq = {**spec.hyperparameters, **agent.hyperparameters}.get("train_freq", 1)
        if train_freq != 1:
            raise ConfigError(
                f"agent.hyperparameters.train_freq={train_freq!r}: expected 1. The trainer's safe points (checkpoints, "
                "Ctrl-C, the snapshot a failed step falls back on) come before every env step only with train_freq "
                "= 1; for more updates per step set train.updates_per_step"
            )
        if tr.updates_per_step is not None and "gradient_steps" in agent.hyperparameters:
            raise ConfigError(
                f"train.updates_per_step={tr.updates_per_step} and agent.hyperparameters.gradient_steps="
                f"{agent.hyperparameters['gradient_steps']} set the same thing: keep one"
            )
        return
    needs_buffer = {
        "train.learner='async'": tr.learner == "async",
        f"train.updates_per_step={tr.updates_per_step}": tr.updates_per_step is not None,
        f"train.demos={tr.demos!r}": tr.demos is not None,
        "train.prior": bool(tr.prior),
    }
    for key, used in needs_buffer.items():
        if used:
            raise ConfigError(
                f"{key} needs an off-policy algorithm with a replay buffer; agent.algo={agent.algo!r} learns from "
                "its own rollouts"
            )


def build_kwargs(agent: AgentConfig, n_actions: int) -> dict[str, Any]:
    """Constructor keyword arguments for ``agent.algo``: the paper's values, then the config's overrides.

    Unknown hyperparameters are refused with the list of valid ones, before any model or env is built.
    """
    spec = get_algorithm(agent.algo)
    params = {**spec.hyperparameters, **_residual_defaults(agent, spec, n_actions), **agent.hyperparameters}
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


def _residual_defaults(agent: AgentConfig, spec: AlgorithmSpec, n_actions: int) -> dict[str, Any]:
    """What a residual agent changes in the paper's values (its own settings win over these).

    Its exploration starts where ``agent.residual_noise`` puts it and stays there: SAC's entropy target is that of
    a Gaussian of that spread (:func:`residual_entropy_target`), TD3's and DDPG's
    action noise is that spread. No uniform random warm-up actions (``learning_starts = 0``): the critics learn
    alone on the first transitions instead (``train.actor_warmup_updates``).
    """
    if agent.residual is None:
        return {}
    out: dict[str, Any] = {}
    if "target_entropy" in inspect.signature(spec.cls.__init__).parameters:
        out["target_entropy"] = residual_entropy_target(n_actions, agent.residual_noise)
    if "action_noise_sigma" in spec.hyperparameters:  # the deterministic actors: TD3, DDPG
        out["action_noise_sigma"] = agent.residual_noise
    if spec.off_policy:
        out["learning_starts"] = 0
    return out


def policy_for(agent: AgentConfig) -> Any:
    """The policy the model is built with: SB3's ``MlpPolicy``, or one with regularised critics (DroQ)."""
    regularised = get_algorithm(agent.algo).regularised_policy
    if regularised is not None and (agent.critic_layer_norm or agent.critic_dropout > 0 or agent.critic_ensemble):
        return regularised()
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


def model_kwargs(cfg: Config) -> dict[str, Any]:
    """The keyword arguments a model of ``cfg`` is built with (training, checkpoint loading and studies).

    Its hyperparameters and, with ``train.prior``, the replay buffer that keeps the prior data apart.
    """
    kwargs = build_kwargs(cfg.agent, cfg.n_axes)
    if cfg.train.prior:
        from fibercouple.agents.prior_buffer import prior_buffer_kwargs

        kwargs.update(prior_buffer_kwargs(cfg.train.prior_fraction, cfg.train.prior_size))
    return kwargs


def algorithm_names(commission_only: bool = False) -> str:
    """The registry's names as a help string lists them ("sac, tqc, … or a2c")."""
    names = [name for name, spec in ALGORITHMS.items() if spec.in_commission or not commission_only]
    return ", ".join(names[:-1]) + " or " + names[-1]
