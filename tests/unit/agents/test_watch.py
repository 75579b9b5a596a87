"""A residual agent's fine-tune that watches itself: tests of the agent and of its aligner, the fall-back to the
aligner when the agent is worse with confidence, and the return when it is not; and the deferring rules at test."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fibercouple.agents.residual import ResidualPolicy, defers
from fibercouple.agents.watch import WatchCallback, worse_with_confidence
from fibercouple.env import make_env
from fibercouple.episodes.loop import run_episodes
from tests.conftest import make_cfg
from tests.unit.agents.test_residual import RESIDUAL, _fresh_model, _move


def test_worse_with_confidence_is_a_one_sided_two_proportion_test() -> None:
    assert not worse_with_confidence([True] * 4, [True] * 4)  # too few tests to say
    assert worse_with_confidence([False] * 5, [True] * 5)
    assert not worse_with_confidence([True] * 5, [False] * 5)  # better is never worse
    # 6/10 against 9/10: pooled 0.75, z = 0.3 / sqrt(0.75 * 0.25 * 0.2) = 1.549 > 1.2816
    assert worse_with_confidence([True] * 6 + [False] * 4, [True] * 9 + [False])
    # 7/10 against 9/10: z = 0.2 / sqrt(0.8 * 0.2 * 0.2) = 1.118, not confident
    assert not worse_with_confidence([True] * 7 + [False] * 3, [True] * 9 + [False])


def test_every_episode_of_a_block_has_its_part() -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac")
    model, _ = _fresh_model(cfg)
    watch = WatchCallback(model, 4, 5, ("off", 0.0), lambda kind, message: None)
    parts = []
    for episode in range(8):
        watch.episode = episode
        parts.append(watch.mode)
    assert parts == ["explore", "agent", "explore", "aligner"] * 2
    watch.fallen_back = True
    watch.episode = 0
    assert watch.mode == "aligner" and [watch.mode for watch.episode in (1, 2, 3)] == ["agent", "aligner", "aligner"]
    with pytest.raises(ValueError, match="watch_every_episodes=2"):
        WatchCallback(model, 2, 5, ("off", 0.0), lambda kind, message: None)


def test_a_corrupted_agent_falls_back_to_its_aligner_and_returns_once_restored() -> None:
    no_updates = "agent.hyperparameters={learning_starts=100000}"
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac", "env.max_episode_steps=12", no_updates)
    model, _ = _fresh_model(cfg)  # no update runs: what moves is the actor as set here
    events: list[str] = []
    watch = WatchCallback(model, 3, 5, ("off", 0.0), lambda kind, message: events.append(message))
    with torch.no_grad():
        model.actor.mu.bias.fill_(3.0)  # every correction +0.5 a_max on every axis: off the peak
    model.learn(total_timesteps=400, callback=watch)
    assert watch.fallen_back and len(events) == 1 and "below its aligner" in events[0]
    assert sum(r for r, _ in watch.agent_tests) < sum(r for r, _ in watch.aligner_tests)
    assert "acting as the aligner" in watch.status()
    start = model.replay_buffer.pos
    model.learn(total_timesteps=30, callback=watch, reset_num_timesteps=False)
    explored = model.replay_buffer.actions[start : model.replay_buffer.pos]
    assert explored.size and np.count_nonzero(explored) < explored.size  # the agent's tests still correct
    with torch.no_grad():
        model.actor.mu.bias.zero_()  # restored: the agent's move is its aligner's
    model.learn(total_timesteps=400, callback=watch, reset_num_timesteps=False)
    assert not watch.fallen_back and len(events) == 2 and "as good as its aligner again" in events[1]
    state = watch.state_dict()
    again = WatchCallback(model, 3, 5, ("off", 0.0), lambda kind, message: None)
    again.load_state_dict(state)
    assert again.state_dict() == state


def test_an_agent_whose_critics_never_learned_moves_as_its_aligner() -> None:
    cfg = make_cfg(*RESIDUAL, "agent.algo=sac")
    model, _ = _fresh_model(cfg)
    with torch.no_grad():
        model.actor.mu.bias.fill_(0.7)  # a correction on every move, which untrained critics cannot vouch for
    env, twin = make_env(cfg), make_env(cfg)
    agent = ResidualPolicy(model, _move(cfg), defer="agree", defer_margin=cfg.agent.residual_defer_margin)
    records = run_episodes(env, agent, 3, seed=4)
    aligner_alone = run_episodes(twin, _move(cfg).aligner, 3, seed=4)
    assert [r.trace for r in records] == [r.trace for r in aligner_alone]
    assert all(r.figures["deferred"] == r.figures["moves"] == r.steps for r in records)
    obs = np.zeros(model.observation_space.shape, np.float32)
    assert not defers(model, obs, np.zeros(4, np.float32), "agree")  # no correction: nothing to defer
    with pytest.raises(ValueError, match="residual_defer='sometimes'"):
        defers(model, obs, np.ones(4, np.float32), "sometimes")


def test_compare_shows_how_often_the_agent_deferred(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import csv

    from fibercouple.studies import compare

    cfg = make_cfg(*RESIDUAL, "agent.algo=sac")
    model, _ = _fresh_model(cfg)
    with torch.no_grad():
        model.actor.mu.bias.fill_(0.7)
    agent = ResidualPolicy(model, _move(cfg), name="agent", defer="agree")
    aligner = _move(cfg).aligner
    done = compare(cfg, [agent, aligner], tmp_path, tries=2, protocol="episodes")
    header, agent_row, aligner_row = done.table.splitlines()[1:4]
    assert header.split()[-1] == "deferred"
    assert agent_row.split()[-1] == "100%" and aligner_row.split()[-1] == "–"
    assert done.summaries[0]["deferred"] == 1.0 and done.summaries[1]["deferred"] is None
    with (tmp_path / "agent.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["deferred"]) for r in rows] == [int(r["moves"]) for r in rows] and rows[0]["moves"] != "0"


def test_the_deferring_count_reaches_the_runs_step_log_and_the_episodes_csv(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import csv

    from fibercouple.agents.reports import evaluate_run
    from fibercouple.agents.train import train
    from fibercouple.store.steplog import StepLog
    from tests.unit.agents.conftest import quiet

    train(make_cfg(*RESIDUAL, "agent.algo=sac", "train.total_steps=60"), tmp_path / "run", reporter=quiet())
    report = evaluate_run(tmp_path / "run", "episodes", episodes=3)
    assert report.summary["deferred"] is not None and 0.0 <= report.summary["deferred"] <= 1.0
    events = StepLog(tmp_path / "run" / "steps.sqlite").query("SELECT message FROM events WHERE kind = 'deferred'")
    assert len(events) == 1 and "the aligner moved alone in" in events[0][0]
    with next(p for p in report.files if p.suffix == ".csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 and all(int(r["deferred"]) <= int(r["steps"]) for r in rows)
