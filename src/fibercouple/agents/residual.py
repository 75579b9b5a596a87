"""Residual agents: an aligner proposes every move, the agent learns a correction to it.

With ``agent.residual = "quadratic"`` (any aligner's name) the move sent to the table is

    a = clip(a_aligner + agent.residual_scale · a_agent, −1, 1)      (units of a_max)

and the agent observes the paper's observation followed by the aligner's proposal ``a_aligner`` (one number per
axis, in [−1, 1]), so that it knows what it corrects. The aligner goes on learning the table from every move that was
made, as it does on its own; its state is part of the agent (saved with every checkpoint, restored on ``--resume``,
loaded with the agent by ``evaluate``, ``compare``, ``hold``). What the aligner knows is of the table it learned on:
an agent trained on a family of tables (``[testbed.randomize]``, like the shipped one) learned a correction that fits
any of them, but its aligner's state is of whichever table was drawn last (its reference point, its optimum, its
readings), so on another table the aligner starts new, as an aligner would there (:func:`aligner_state_carries`).
Wherever it runs, the aligner is told the table's widths and play (:func:`told_the_table`).

At the start the agent *is* the aligner: the last layer of its actor is zero, so its deterministic action is exactly
zero (:func:`start_as_the_aligner`); its exploration starts small (σ = ``agent.residual_noise`` before the squashing,
the entropy target of SAC, TQC and CrossQ chosen for that σ:
:func:`~fibercouple.agents.registry.residual_entropy_target`) and its critics learn alone on the first transitions
before the actor moves, and then the actor learns slowly and is held near where it started (``train.actor_*``,
:mod:`fibercouple.agents.actor_updates`).

Two faces of one mechanism (:class:`ResidualMove`): :class:`ResidualEnv` wraps the training env, so that
Stable-Baselines3 learns on the augmented observations and the corrections; :class:`ResidualPolicy` is the trained
agent as a :class:`~fibercouple.episodes.Policy` on a plain env (evaluation, comparison, holding). Both ask the
aligner in the same order: ``begin_episode`` after a reset, then a proposal before each move and ``observe`` after it
(no proposal after the last move of an episode; the terminal observation carries zeros there).
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from numpy.typing import NDArray
from stable_baselines3.common.base_class import BaseAlgorithm

from fibercouple.agents.registry import spec_of
from fibercouple.aligners import Aligner, make_aligner
from fibercouple.config import Config
from fibercouple.episodes.policy import Policy

#: Added to the run's seed for the residual aligner's random source, apart from every other stream of the run.
RESIDUAL_SEED_OFFSET = 7_000_019
#: The file of a checkpoint that holds the residual aligner's state, as JSON (reading it runs no code).
ALIGNER_STATE_FILE = "residual_aligner.json"


def make_residual_aligner(cfg: Config) -> Aligner:
    """The aligner of a residual agent of ``cfg`` (``agent.residual``), freshly seeded from the run's seed."""
    assert cfg.agent.residual is not None
    return make_aligner(cfg, np.random.default_rng(cfg.seed + RESIDUAL_SEED_OFFSET), cfg.agent.residual)


def aligner_state_carries(run_cfg: Config) -> bool:
    """Whether the residual aligner's saved state describes the table it is used on: not after a family of tables.

    Measured with an agent trained on a new table every episode (benchmarks/first_episode.py: a fresh load for each
    of 40 first episodes at 0.9 on the paper's testbed): the state of its last training table held an optimum 34
    widths away after the training's drift, and with it the agent reached the goal in 55 % of them, median 17.5
    moves; with its aligner new on the table in 100 %, median 7 (the `quadratic` aligner alone: 100 %, 6).
    """
    return run_cfg.testbed.randomize is None


def told_the_table(run_cfg: Config, table: Config) -> Config:
    """``run_cfg`` with the ``table``'s widths and mounts' play for the aligner: what an aligner is told there.

    The aligner's other settings stay the run's: the agent learned to correct an aligner that works by them.
    """
    width = table.aligner.width_steps if table.aligner.width_steps is not None else table.testbed.width_steps
    facts = {"width_steps": list(width), "play_steps": table.aligner.play_steps}
    return run_cfg.model_copy(update={"aligner": run_cfg.aligner.model_copy(update=facts)})


def residual_observation_space(base: gym.spaces.Box, n_axes: int) -> gym.spaces.Box:
    """The paper's observation space followed by the aligner's proposal (one number per axis in [−1, 1])."""
    low = np.concatenate([base.low, -np.ones(n_axes, dtype=np.float32)]).astype(np.float32)
    high = np.concatenate([base.high, np.ones(n_axes, dtype=np.float32)]).astype(np.float32)
    return gym.spaces.Box(low, high, dtype=np.float32)


def residual_difference(mine: Config, theirs: Config) -> str | None:
    """How two configurations' agents differ in what they add to the observation and the move; None if alike."""
    for key in ("residual", "residual_scale"):
        a, b = getattr(mine.agent, key), getattr(theirs.agent, key)
        if (a != b) and (key == "residual" or mine.agent.residual is not None):
            return f"agent.{key}={b!r}, this one {a!r}"
    return None


class ResidualMove:
    """The aligner, the scale, and the arithmetic of a residual agent's move (see the module docstring)."""

    def __init__(self, aligner: Aligner, scale: float) -> None:
        """See the class docstring."""
        self.first_cfg = aligner.cfg  # what a new aligner on a new table is built with
        self.aligner = aligner
        self.scale = float(scale)
        self.proposal: NDArray[np.float32] | None = None

    @property
    def n_axes(self) -> int:
        """The number of axes."""
        return self.aligner.n_axes

    def begin(self, obs: NDArray[np.float32], env: gym.Env, info: dict[str, Any]) -> None:
        """A reset ended: the aligner is told, and it proposes the first move."""
        self.aligner.begin_episode(info)
        self.proposal = self.aligner.act(obs, env)

    def observe(self, obs: NDArray[np.float32], env: gym.Env, info: dict[str, Any], done: bool) -> None:
        """A move ended: the aligner learns from it and, unless the episode ended, proposes the next."""
        self.aligner.observe(info)
        self.proposal = None if done else self.aligner.act(obs, env)

    def observation(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        """``obs`` followed by the proposal (zeros when there is none: after the last move of an episode)."""
        proposal = np.zeros(self.n_axes, np.float32) if self.proposal is None else self.proposal
        return np.concatenate([np.asarray(obs, np.float32), proposal]).astype(np.float32)

    def move(self, correction: NDArray[np.float32]) -> NDArray[np.float32]:
        """The move sent: the proposal plus ``residual_scale`` times the agent's ``correction``, clipped to ±1."""
        if self.proposal is None:
            raise RuntimeError("the residual agent acted before its aligner proposed a move (no reset?)")
        moved = self.proposal.astype(np.float64) + self.scale * np.asarray(correction, np.float64)
        return np.clip(moved, -1.0, 1.0).astype(np.float32)

    def correction_for(self, action: NDArray[np.float32]) -> NDArray[np.float32]:
        """The agent's action that makes the move closest to ``action`` (a teacher's), within [−1, 1]."""
        if self.proposal is None:
            raise RuntimeError("no proposal to correct (no reset?)")
        wanted = (np.asarray(action, np.float64) - self.proposal) / self.scale
        return np.clip(wanted, -1.0, 1.0).astype(np.float32)

    def start_new_aligner(self, told_play: list[float] | bool | None = False) -> None:
        """Replace the aligner by a new one of the same kind and settings, drawing on the same random source.

        :param told_play: the new table's play to tell it (``aligner.play_steps``), None to tell it none, False to
            keep what the first aligner was told.
        """
        old = self.aligner
        cfg = self.first_cfg
        if told_play is not False:
            cfg = cfg.model_copy(update={"aligner": cfg.aligner.model_copy(update={"play_steps": told_play})})
        self.aligner = make_aligner(cfg, old.rng, old.name)

    def state_dict(self) -> dict[str, Any]:
        """The aligner's state and the pending proposal, for a checkpoint."""
        return {
            "aligner": copy.deepcopy(self.aligner.state_dict()),
            "proposal": None if self.proposal is None else self.proposal.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        self.aligner.load_state_dict(copy.deepcopy(state["aligner"]))
        self.proposal = None if state["proposal"] is None else np.asarray(state["proposal"], np.float32)


class ResidualEnv(gym.Wrapper):
    """The env as a residual agent learns on it: observations with the proposal, actions that correct it."""

    def __init__(self, env: gym.Env, residual: ResidualMove) -> None:
        """See the class docstring."""
        super().__init__(env)
        self.residual = residual
        base = env.observation_space
        assert isinstance(base, gym.spaces.Box)
        self.observation_space = residual_observation_space(base, residual.n_axes)

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset the env; the aligner begins its episode and proposes the first move.

        Where a family of tables holds each table for several episodes (``testbed.randomize.episodes_per_table``
        above 1), the aligner starts new on each new table, as it does on a table it has not learned (``load_agent``
        after a family): the agent learns to correct an aligner that is new as well as one that knows its table.
        """
        obs, info = self.env.reset(**kwargs)
        if self._new_table(info):
            drawn = info["testbed"]
            told = drawn.get("told_play")  # a family whose aligner is told some tables' play and not others'
            self.residual.start_new_aligner(False if told is None else drawn.get("play_steps") if told else None)
        self.residual.begin(obs, self.env, info)
        return self.residual.observation(obs), info

    def step(self, action: NDArray[np.float32]) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Send the corrected move; ``info["residual"]`` holds the proposal and the move sent (units of a_max)."""
        proposal = self.residual.proposal
        move = self.residual.move(action)
        obs, reward, terminated, truncated, info = self.env.step(move)
        info["residual"] = {"proposal": None if proposal is None else proposal.tolist(), "move": move.tolist()}
        self.residual.observe(obs, self.env, info, bool(terminated or truncated))
        return self.residual.observation(obs), float(reward), terminated, truncated, info

    def _new_table(self, info: dict[str, Any]) -> bool:
        drawn = info.get("testbed")
        if not isinstance(drawn, dict) or drawn.get("episode_on_table") != 0:
            return False
        aligner = self.residual.aligner
        randomize = aligner.cfg.testbed.randomize
        return randomize is not None and randomize.episodes_per_table > 1

    def agent_action(self, action: NDArray[np.float32]) -> NDArray[np.float32]:
        """A teacher's move (demonstrations, prior episodes) as the agent's action that comes closest to it."""
        return self.residual.correction_for(action)


def residual_env_of(env: gym.Env) -> ResidualEnv | None:
    """The :class:`ResidualEnv` among ``env``'s wrappers, if any."""
    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, ResidualEnv):
            return layer
        layer = layer.env
    return None


class ResidualPolicy(Policy):
    """A trained residual agent with its aligner, on a plain env (evaluation, comparison, holding)."""

    kind = "agent"

    def __init__(
        self,
        model: BaseAlgorithm,
        residual: ResidualMove,
        deterministic: bool = True,
        name: str = "agent",
        step: int | None = None,
        defer: str = "off",
        defer_margin: float = 0.0,
    ) -> None:
        """See the class docstring; ``residual`` carries the aligner in the state it had at the checkpoint.

        :param defer: when the aligner moves alone (``agent.residual_defer``, see :func:`defers`).
        :param defer_margin: how much more the critics must value the correction (``agent.residual_defer_margin``).
        """
        self.model = model
        self.residual = residual
        self.deterministic = deterministic
        self.name = name
        self.step = step
        self.notes: list[str] = []
        #: the deferring rule: "off" without critics to ask (PPO, A2C).
        self.defer = defer if has_critic(model) else "off"
        self.defer_margin = defer_margin
        #: moves of this episode, and those of them where the aligner moved alone.
        self.moves = 0
        self.deferred = 0

    @property
    def observation_shape(self) -> tuple[int, ...] | None:
        """The env's observation shape it takes: the model's, less the proposal."""
        shape = tuple(self.model.observation_space.shape or ())
        return (shape[0] - self.residual.n_axes,)

    def begin_episode(self, info: dict[str, Any]) -> None:
        """A reset ended: the aligner begins its episode (it proposes when asked to act)."""
        self.residual.aligner.begin_episode(info)
        self.residual.proposal = None
        self.moves = self.deferred = 0

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The aligner's proposal, corrected by the model (deterministic unless asked otherwise).

        Unless :attr:`defer` is "off", the correction is made only where the agent's own critics value it above
        the aligner's move alone (:func:`defers`): where they do not know better, the aligner moves.
        """
        self.residual.proposal = self.residual.aligner.act(obs, env)
        seen = self.residual.observation(obs)
        correction, _ = self.model.predict(seen, deterministic=self.deterministic)
        correction = np.asarray(correction, np.float32)
        self.moves += 1
        if self.defer != "off" and defers(self.model, seen, correction, self.defer, self.defer_margin):
            correction = np.zeros_like(correction)
            self.deferred += 1
        return self.residual.move(correction)

    def episode_figures(self) -> dict[str, Any]:
        """The episode's moves and those where the aligner moved alone (the deferring rule's count)."""
        return {"moves": self.moves, "deferred": self.deferred}

    def observe(self, info: dict[str, Any]) -> None:
        """A move ended: the aligner learns from it."""
        self.residual.aligner.observe(info)


def has_critic(model: BaseAlgorithm) -> bool:
    """Whether ``model`` has a Q-function of its own (the registry's ``critic``), which the deferring rule asks."""
    return spec_of(model).critic is not None


#: When a residual agent at test leaves the move to its aligner (``agent.residual_defer``).
DEFER_RULES = ("off", "q-filter", "agree")


def defers(
    model: BaseAlgorithm, obs: NDArray[np.float32], correction: NDArray[np.float32], rule: str, margin: float = 0.0
) -> bool:
    """Whether the aligner's move alone should be made instead of the corrected one.

    - ``q-filter``: the critics' pessimistic value (their minimum) of the correction is not above that of none;
    - ``agree``: not every critic values the correction above none by more than ``margin`` (the return's units):
      a lower bound on the correction's advantage, which critics that disagree never pass.

    Critics that were never updated (a model of no gradient step) vouch for nothing: the aligner moves.
    """
    if rule == "off" or not np.any(correction):
        return False
    if rule not in DEFER_RULES:
        raise ValueError(f"agent.residual_defer={rule!r}: expected one of {', '.join(DEFER_RULES)}")
    if int(getattr(model, "_n_updates", 0)) == 0:
        return True
    with_it = critic_values(model, obs, correction)
    without = critic_values(model, obs, np.zeros_like(correction))
    if rule == "q-filter":
        return bool(with_it.min() <= without.min())
    return bool((with_it - without).min() <= margin)  # agree


def critic_value(model: BaseAlgorithm, obs: NDArray[np.float32], action: NDArray[np.float32]) -> float:
    """The critics' value of ``action`` in ``obs``: the minimum over the critics (TQC: of their mean quantile)."""
    return float(critic_values(model, obs, action).min())


def critic_values(model: BaseAlgorithm, obs: NDArray[np.float32], action: NDArray[np.float32]) -> NDArray[np.float64]:
    """Each critic's value of ``action`` in ``obs`` (TQC: each critic's mean quantile)."""
    policy = model.policy
    policy.set_training_mode(False)
    obs_t, _ = policy.obs_to_tensor(obs)
    action_t = torch.as_tensor(np.asarray(action, np.float32)[None], device=policy.device)
    critic: Any = policy.critic  # SB3 types it loosely: a module on every off-policy algorithm
    with torch.no_grad():
        q = critic(obs_t, action_t)
    if spec_of(model).critic == "quantiles":  # (batch, critics, quantiles)
        return q.reshape(q.shape[0], q.shape[1], -1).mean(dim=2)[0].double().numpy()
    return torch.stack([v.reshape(-1)[0] for v in q]).double().numpy()


def start_as_the_aligner(model: BaseAlgorithm, noise: float) -> None:
    """Zero the actor's last layer (its deterministic action is 0: the move is the aligner's) and set its spread.

    The registry's ``actor_head`` says which: ``gaussian`` (SAC, TQC, CrossQ): the mean and log-σ layers are zeroed,
    the log-σ bias set to ``log(noise)``; ``deterministic`` (TD3, DDPG): the last linear layer of the actor and of
    its target; ``policy`` (PPO, A2C): the action layer, and log σ.
    """
    policy: Any = model.policy  # SB3 types it loosely: its layers are the algorithm's (the registry's actor_head)
    head = spec_of(model).actor_head
    with torch.no_grad():
        if head == "gaussian":
            _zero(policy.actor.mu)
            if isinstance(getattr(policy.actor, "log_std", None), torch.nn.Linear):
                _zero(policy.actor.log_std)
                policy.actor.log_std.bias.fill_(float(np.log(noise)))
        elif head == "deterministic":
            for net in (policy.actor, policy.actor_target):
                _zero([m for m in net.mu if isinstance(m, torch.nn.Linear)][-1])
        elif head == "policy":
            _zero(policy.action_net)
            policy.log_std.fill_(float(np.log(noise)))
        else:
            raise TypeError(f"cannot start a {type(model).__name__} as its aligner: actor_head {head!r} is not known")


def _zero(layer: torch.nn.Linear) -> None:
    layer.weight.zero_()
    if layer.bias is not None:
        layer.bias.zero_()


def copy_of(residual: ResidualMove) -> ResidualMove:
    """A residual move with an aligner of its own, in the state ``residual``'s aligner has now."""
    aligner = residual.aligner
    twin = make_aligner(aligner.cfg, np.random.default_rng(0), aligner.name)
    twin.load_state_dict(copy.deepcopy(aligner.state_dict()))
    return ResidualMove(twin, residual.scale)


def policy_in_training(model: BaseAlgorithm, train_env: gym.Env) -> Policy:
    """The agent being trained on ``train_env``, as a deterministic policy (evaluations during training).

    A residual agent comes with a copy of its aligner as it is now: what the evaluation teaches that copy is not
    carried back into training.
    """
    from fibercouple.agents.policies import ModelPolicy

    found = residual_env_of(train_env)
    if found is None:
        return ModelPolicy(model, deterministic=True)
    agent = found.residual.aligner.cfg.agent
    return ResidualPolicy(
        model, copy_of(found.residual), deterministic=True, defer=agent.residual_defer,
        defer_margin=agent.residual_defer_margin,
    )  # fmt: skip
