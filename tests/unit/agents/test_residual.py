from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fibercouple.agents.actor_updates import ActorSettings, ActorUpdates
from fibercouple.agents.callbacks import StopRequest
from fibercouple.agents.registry import build_kwargs, get_algorithm, policy_for, residual_entropy_target
from fibercouple.agents.residual import (
    ALIGNER_STATE_FILE,
    ResidualPolicy,
    make_residual_aligner,
    residual_env_of,
    start_as_the_aligner,
    told_the_table,
)
from fibercouple.agents.sources import load_agent
from fibercouple.agents.train import train
from fibercouple.agents.training_envs import make_train_env
from fibercouple.aligners import make_aligner
from fibercouple.env import make_env
from fibercouple.episodes.loop import run_episodes
from fibercouple.errors import CheckpointError, ConfigError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet
from tests.unit.agents.test_train import StopAt

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

RESIDUAL = [*TINY, "agent.residual='quadratic'", "env.p_goal=0.9", "testbed.noise_factor=1"]


def _fresh_model(cfg):  # type: ignore[no-untyped-def]
    spec = get_algorithm(cfg.agent.algo)
    vec, single = make_train_env(cfg)
    model = spec.cls(policy_for(cfg.agent), vec, seed=cfg.seed, device="cpu", **build_kwargs(cfg.agent, cfg.n_axes))
    start_as_the_aligner(model, cfg.agent.residual_noise)
    return model, single


@pytest.mark.parametrize("algo", ["sac", "tqc", "crossq", "td3"])
def test_an_untrained_residual_agent_moves_exactly_as_its_aligner(algo: str) -> None:
    cfg = make_cfg(*RESIDUAL, f"agent.algo={algo}")
    model, _ = _fresh_model(cfg)
    agent = ResidualPolicy(model, _move(cfg))
    alone = make_residual_aligner(cfg)  # the same method, seeded alike
    moves: list[list[np.ndarray]] = [[], []]
    for index, policy in enumerate((agent, alone)):
        run_episodes(make_env(cfg), _Recorder(policy, moves[index]), 3, seed=3)
    assert len(moves[0]) == len(moves[1]) > 2
    for a, b in zip(*moves, strict=True):
        assert np.array_equal(a, b)  # exactly, not approximately


def _move(cfg):  # type: ignore[no-untyped-def]
    from fibercouple.agents.residual import ResidualMove

    return ResidualMove(make_residual_aligner(cfg), cfg.agent.residual_scale)


class _Recorder:
    """A policy that records the actions of another."""

    def __init__(self, inner, out) -> None:  # type: ignore[no-untyped-def]
        self.inner, self.out = inner, out
        self.name, self.kind, self.observation_shape = "rec", inner.kind, inner.observation_shape

    def begin_episode(self, info):  # type: ignore[no-untyped-def]
        self.inner.begin_episode(info)

    def act(self, obs, env):  # type: ignore[no-untyped-def]
        action = self.inner.act(obs, env)
        self.out.append(np.asarray(action).copy())
        return action

    def observe(self, info):  # type: ignore[no-untyped-def]
        self.inner.observe(info)


def test_the_move_is_the_proposal_plus_the_scaled_correction_clipped() -> None:
    cfg = make_cfg(*RESIDUAL, "agent.residual_scale=0.5")
    move = _move(cfg)
    move.proposal = np.array([0.2, -0.9, 0.0, 1.0], np.float32)
    sent = move.move(np.array([0.4, -1.0, 1.0, 1.0], np.float32))
    assert np.allclose(sent, [0.4, -1.0, 0.5, 1.0])
    assert np.allclose(move.correction_for(np.array([0.2, -0.4, 0.25, -1.0], np.float32)), [0.0, 1.0, 0.5, -1.0])
    obs = move.observation(np.zeros(3, np.float32))
    assert obs.tolist() == pytest.approx([0, 0, 0, 0.2, -0.9, 0.0, 1.0])
    move.proposal = None
    with pytest.raises(RuntimeError, match="before its aligner proposed"):
        move.move(np.zeros(4, np.float32))


def test_the_entropy_target_is_that_of_the_chosen_spread() -> None:
    # A Gaussian of σ has entropy ½ ln(2πe σ²) per axis; SAC's default target −1 per axis is σ ≈ 0.089.
    assert residual_entropy_target(4, 0.1) == pytest.approx(4 * 0.5 * np.log(2 * np.pi * np.e * 0.01))
    assert residual_entropy_target(1, float(np.exp(-1.5) / np.sqrt(2 * np.pi))) == pytest.approx(-1.0)
    kwargs = build_kwargs(make_cfg(*RESIDUAL, "agent.algo=sac").agent, 4)
    assert kwargs["target_entropy"] == pytest.approx(residual_entropy_target(4, 0.1))
    assert kwargs["learning_starts"] == 0 and "action_noise" not in kwargs
    td3 = build_kwargs(make_cfg(*RESIDUAL, "agent.algo=td3", "agent.residual_noise=0.05").agent, 4)
    assert np.allclose(td3["action_noise"]._sigma, 0.05)
    own = build_kwargs(make_cfg(*RESIDUAL, "agent.hyperparameters={learning_starts=50, target_entropy=-2.0}").agent, 4)
    assert own["learning_starts"] == 50 and own["target_entropy"] == -2.0  # the user's values win


def test_the_actor_waits_for_the_critics_then_learns_slowly_near_its_start() -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac")
    model, _ = _fresh_model(cfg)
    model.learn(40)  # learning_starts = 0: the critics learn from the first step
    actor = {k: v.clone() for k, v in model.actor.state_dict().items()}
    critic = {k: v.clone() for k, v in model.critic.state_dict().items()}
    settings = ActorSettings(warmup_updates=30, lr_factor=0.1, anchor=0.0)
    updates = ActorUpdates(model, settings, from_update=int(model._n_updates) + 30)
    model.learn(20, reset_num_timesteps=False)
    assert updates.held
    assert all(torch.equal(actor[k], v) for k, v in model.actor.state_dict().items())
    assert not all(torch.equal(critic[k], v) for k, v in model.critic.state_dict().items())
    model.learn(20, reset_num_timesteps=False)
    assert not updates.held
    assert not all(torch.equal(actor[k], v) for k, v in model.actor.state_dict().items())
    assert model.actor.optimizer.param_groups[0]["lr"] == pytest.approx(3e-5)  # a tenth of the model's
    assert model.critic.optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)


def test_the_anchor_pulls_the_actor_back_to_its_start() -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac")
    drift = []
    for anchor in (0.0, 0.5):
        model, _ = _fresh_model(cfg)
        updates = ActorUpdates(model, ActorSettings(0, 1.0, anchor), from_update=0)
        model.learn(60)
        start, now = updates.anchor_weights, updates.current_weights()
        drift.append(sum(float((now[k] - start[k]).abs().sum()) for k in start))
    assert drift[1] < 0.5 * drift[0]


def test_residual_agents_and_fine_tunes_take_the_careful_defaults() -> None:
    plain = ActorSettings.of(make_cfg(*TINY))
    assert plain.plain
    assert ActorSettings.of(make_cfg(*RESIDUAL)) == ActorSettings(200, 0.1, 0.0)
    # A fine-tune is also pulled back toward where it started (docs/config.md: train.actor_anchor).
    assert ActorSettings.of(make_cfg(*TINY), fine_tune=True) == ActorSettings(200, 0.1, 0.01)
    assert ActorSettings.of(make_cfg(*RESIDUAL), fine_tune=True) == ActorSettings(200, 0.1, 0.01)
    assert ActorSettings.of(make_cfg(*TINY, "train.actor_anchor=0"), fine_tune=True).anchor == 0.0
    own = make_cfg(*RESIDUAL, "train.actor_warmup_updates=5", "train.actor_lr_factor=1", "train.actor_anchor=0.01")
    assert ActorSettings.of(own) == ActorSettings(5, 1.0, 0.01)


def test_a_residual_run_resumes_exactly_with_its_aligner(tmp_path: Path) -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=240", "train.actor_warmup_updates=50")
    train(cfg, tmp_path / "a", reporter=quiet())
    stop = StopRequest()
    first = train(cfg, tmp_path / "b", stop=stop, reporter=StopAt(130, stop))
    assert first.interrupted and first.steps == 130
    train(RunDir.open(tmp_path / "b").config(), tmp_path / "b", resume=True, reporter=quiet())
    logs = [StepLog(tmp_path / r / "steps.sqlite") for r in ("a", "b")]
    rows = [log.query("SELECT step, power, reward, action_steps FROM steps ORDER BY step") for log in logs]
    assert rows[0] == rows[1] and len(rows[0]) == 240
    files = [tmp_path / r / "checkpoints" / "step_000000240" / ALIGNER_STATE_FILE for r in "ab"]
    states = [json.loads(f.read_text()) for f in files]
    assert states[0] == states[1] and states[0]["state"]["moves"] > 100  # the aligner learned from every move
    agent = load_agent(str(tmp_path / "b"))
    assert isinstance(agent, ResidualPolicy) and agent.residual.aligner.moves == states[0]["state"]["moves"]
    assert agent.observation_shape == make_env(cfg).observation_space.shape


def test_a_residual_agent_trains_with_demonstrations_and_prior_episodes(tmp_path: Path) -> None:
    cfg = make_cfg(
        *RESIDUAL, "agent.algo=sac", "train.total_steps=150", "train.demos='quadratic:2'", "train.prior=['hill:1']"
    )
    result = train(cfg, tmp_path / "run", reporter=quiet())
    assert result.steps == 150
    with np.load(tmp_path / "run" / "checkpoints" / "step_000000150" / "replay_buffer.npz") as data:
        actions, observations = data["actions"], data["observations"]
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    demo_steps = log.query("SELECT COUNT(*) FROM steps WHERE source = 'demo:quadratic'")[0][0]
    log.close()
    assert demo_steps > 0 and observations.shape[-1] == make_env(cfg).observation_space.shape[0] + 4
    # The teacher is the residual's own method, seeded apart: its moves are nearly the proposals, so the corrections
    # stored for them are small next to the agent's range.
    assert np.median(np.abs(actions[:demo_steps])) < 0.2


def test_what_does_not_fit_a_residual_agent_is_refused(tmp_path: Path) -> None:
    plain = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=100")
    train(plain, tmp_path / "plain", reporter=quiet())
    residual = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=200")
    with pytest.raises(CheckpointError, match=r"agent.residual=None, this one 'quadratic'"):
        train(residual, tmp_path / "r1", init_from=str(tmp_path / "plain"), reporter=quiet())
    with pytest.raises(ConfigError, match="a step log does not hold"):
        train(
            make_cfg(*RESIDUAL, "agent.algo=sac", f"train.demos='{tmp_path / 'plain'}'"),
            tmp_path / "r2",
            reporter=quiet(),
        )
    with pytest.raises(ConfigError, match=r"agent\.residual"):
        make_cfg("agent.residual='gradient'")
    with pytest.raises(ConfigError, match=r"agent\.residual_scale"):
        make_cfg("agent.residual_scale=0")
    with pytest.raises(ConfigError, match=r"train\.actor_warmup_updates=10"):
        train(make_cfg("agent.algo=a2c", "train.actor_warmup_updates=10"), tmp_path / "r3", reporter=quiet())
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r3").exists()


def test_a_fine_tune_of_a_residual_agent_takes_its_aligner_along(tmp_path: Path) -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=120")
    train(cfg, tmp_path / "source", reporter=quiet())
    source = json.loads((tmp_path / "source" / "checkpoints" / "step_000000120" / ALIGNER_STATE_FILE).read_text())
    longer = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=60", "seed=5")
    train(longer, tmp_path / "tune", init_from=str(tmp_path / "source"), reporter=quiet())
    tuned = json.loads((tmp_path / "tune" / "checkpoints" / "step_000000060" / ALIGNER_STATE_FILE).read_text())
    assert tuned["state"]["moves"] == source["state"]["moves"] + 60


def test_a_residual_agent_follows_the_play_of_the_table_it_is_tested_on(tmp_path: Path) -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=60", "testbed.actuator_model='backlash'")
    train(cfg, tmp_path / "run", reporter=quiet())
    plain = load_agent(str(tmp_path / "run"))
    assert isinstance(plain, ResidualPolicy) and plain.residual.aligner.play is None  # trained without one
    table = make_cfg(*RESIDUAL, "aligner.play_steps=[300, 10, 20, 4000]")
    told = load_agent(str(tmp_path / "run"), table=table)
    assert isinstance(told, ResidualPolicy) and told.residual.aligner.play is not None
    assert told.residual.aligner.play.play_steps.tolist() == [300, 10, 20, 4000]
    assert told.residual.aligner.moves == plain.residual.aligner.moves  # the same learned state besides
    assert np.array_equal(told.residual.aligner.width_steps, plain.residual.aligner.width_steps)


def test_a_residual_aligner_is_told_the_widths_of_the_table_it_is_tested_on(tmp_path: Path) -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=60")
    train(cfg, tmp_path / "run", reporter=quiet())
    table = make_cfg(*RESIDUAL, "testbed.width_steps=[9000, 21000, 15000, 12000]")
    told = load_agent(str(tmp_path / "run"), table=table)
    assert isinstance(told, ResidualPolicy)
    assert told.residual.aligner.width_steps.tolist() == [9000, 21000, 15000, 12000]
    named = load_agent(str(tmp_path / "run"), table=make_cfg(*RESIDUAL, "aligner.width_steps=[8000, 8000, 9000, 9000]"))
    assert isinstance(named, ResidualPolicy)  # the aligner's own widths, where the table names them, win
    assert named.residual.aligner.width_steps.tolist() == [8000, 8000, 9000, 9000]


FAMILY = ["testbed.randomize.width_scale=[0.8, 1.2]", "testbed.randomize.offset_sigma=0.3"]


def test_after_a_family_of_tables_the_aligner_starts_new_on_the_table(tmp_path: Path) -> None:
    """Its state is of the last table drawn; on the table under test it begins as a new aligner there would."""
    train(make_cfg(*RESIDUAL, *FAMILY, "agent.algo=sac", "train.total_steps=80"), tmp_path / "family", reporter=quiet())
    saved = json.loads((tmp_path / "family" / "checkpoints" / "step_000000080" / ALIGNER_STATE_FILE).read_text())
    assert saved["state"]["moves"] == 80
    table = make_cfg(*RESIDUAL, "aligner.play_steps=[300, 10, 20, 4000]")
    agent = load_agent(str(tmp_path / "family"), table=table)
    assert isinstance(agent, ResidualPolicy)
    aligner = agent.residual.aligner
    assert aligner.moves == 0 and aligner.episodes == 0
    run_cfg = RunDir.open(tmp_path / "family").config()
    new = make_residual_aligner(told_the_table(run_cfg, table))
    assert json.dumps(aligner.state_dict(), default=str) == json.dumps(new.state_dict(), default=str)
    assert aligner.play is not None and aligner.play.play_steps.tolist() == [300, 10, 20, 4000]

    # A fine-tune from it: the weights come along, its aligner begins on this table, and the run's log says so.
    tune = make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=30", "seed=5")
    train(tune, tmp_path / "tune", init_from=str(tmp_path / "family"), reporter=quiet())
    tuned = json.loads((tmp_path / "tune" / "checkpoints" / "step_000000030" / ALIGNER_STATE_FILE).read_text())
    assert tuned["state"]["moves"] == 30
    log = StepLog(tmp_path / "tune" / "steps.sqlite")
    said = log.query("SELECT message FROM events WHERE kind = 'init_from'")
    log.close()
    assert len(said) == 1 and "the residual aligner starts new on this table" in said[0][0]


@pytest.mark.parametrize(("episodes_per_table", "expected"), [(1, [1, 2, 3, 4, 5]), (2, [1, 2, 1, 2, 1])])
def test_on_a_family_that_holds_its_tables_the_aligner_starts_new_on_each(
    episodes_per_table: int, expected: list[int]
) -> None:
    family = f"testbed.randomize={{width_scale=[0.8, 1.2], episodes_per_table={episodes_per_table}}}"
    _, single = make_train_env(make_cfg(*RESIDUAL, "agent.algo=sac", family))
    residual = residual_env_of(single)
    assert residual is not None
    seen = []
    for k in range(5):
        single.reset(seed=0 if k == 0 else None)
        seen.append(residual.residual.aligner.episodes)
    # Each episode a new table: the aligner goes on learning across them (as the shipped agent was trained); tables
    # held for two episodes: it starts new on each, as on a table it does not know.
    assert seen == expected


def test_the_in_training_evaluation_of_a_residual_agent_uses_a_copy_of_its_aligner(tmp_path: Path) -> None:
    cfg = make_cfg(
        *RESIDUAL, "agent.algo=sac", "train.total_steps=120", "train.eval_every_steps=60", "train.eval_episodes=2"
    )
    train(cfg, tmp_path / "run", reporter=quiet())
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    evaluations = log.query("SELECT step, episodes FROM evaluations ORDER BY step")
    log.close()
    assert [e[1] for e in evaluations] == [2, 2]
    state = json.loads((tmp_path / "run" / "checkpoints" / "step_000000120" / ALIGNER_STATE_FILE).read_text())
    assert state["state"]["moves"] == 120  # the evaluations' moves taught only the copy


def test_make_aligner_names_every_residual_choice() -> None:
    cfg = make_cfg(*RESIDUAL)
    for name in ("quadratic", "separable", "hill", "spsa", "random"):
        assert make_aligner(cfg, np.random.default_rng(0), name).name == name
        assert make_cfg(f"agent.residual='{name}'").agent.residual == name
    with pytest.raises(ConfigError, match="a checkpoint cannot hold"):
        make_cfg("agent.residual='nelder-mead'")


@pytest.mark.parametrize("prefers_correction", [True, False])
def test_the_q_filter_keeps_the_aligners_move_where_the_critics_prefer_it(
    prefers_correction: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    import fibercouple.agents.residual as residual_module

    cfg = make_cfg(*RESIDUAL, "agent.algo=sac")
    model, _ = _fresh_model(cfg)
    with torch.no_grad():  # an actor that always corrects by tanh(0.7) ≈ 0.6
        model.actor.mu.bias.fill_(0.7)
    model._n_updates = 1  # critics that have learned (of a model of no update the aligner moves alone)
    favourite = np.full(4, np.tanh(0.7), np.float32) if prefers_correction else np.zeros(4, np.float32)
    monkeypatch.setattr(residual_module, "critic_values", lambda m, o, a: -np.abs(a - favourite).sum() + np.zeros(2))
    env = make_env(cfg)
    obs, info = env.reset(seed=0)
    agent = ResidualPolicy(model, _move(cfg), defer="q-filter")
    agent.begin_episode(info)
    sent = agent.act(obs, env)
    proposal = agent.residual.proposal
    assert proposal is not None
    expected = np.clip(proposal + 0.5 * favourite, -1, 1)
    assert np.allclose(sent, expected, atol=1e-6)


@pytest.mark.parametrize("algo", ["sac", "tqc", "td3"])
def test_the_critic_value_is_the_minimum_over_the_critics(algo: str) -> None:
    from fibercouple.agents.residual import critic_value

    cfg = make_cfg(*RESIDUAL, f"agent.algo={algo}")
    model, _ = _fresh_model(cfg)
    obs = np.random.default_rng(0).uniform(-1, 1, model.observation_space.shape).astype(np.float32)
    action = np.full(4, 0.3, np.float32)
    with torch.no_grad():
        q = model.policy.critic(torch.as_tensor(obs[None]), torch.as_tensor(action[None]))
    want = q.mean(dim=2).min() if algo == "tqc" else torch.min(torch.cat(q))
    assert critic_value(model, obs, action) == pytest.approx(float(want), rel=1e-6)
