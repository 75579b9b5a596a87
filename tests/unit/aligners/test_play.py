"""An aligner that knows the mounts' play: it follows the play as the mount does and its moves take it up."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fibercouple.aligners import make_aligner
from fibercouple.aligners.align import load_state, save_state
from fibercouple.aligners.play import PlayTracker
from fibercouple.env import make_env
from fibercouple.episodes.evaluation import evaluate_episodes
from fibercouple.errors import ConfigError
from fibercouple.optics import BacklashActuators, DeadZoneDistribution
from tests.conftest import make_cfg

PLAYS = [400.0, 0.0, 1500.0, 7000.0]


def _mount(plays: list[float]) -> BacklashActuators:
    """A backlash mount whose play is exactly ``plays`` (steps), engaged in + as after a restart."""
    zones = [DeadZoneDistribution((0.0, 1.0), (w, w)) for w in plays]
    mount = BacklashActuators(zones, noise_factor=1.0, mount_seed=0)
    mount.restart(np.random.default_rng(0))
    return mount


@given(st.lists(st.tuples(*[st.integers(-9000, 9000)] * 4), min_size=1, max_size=40))
@settings(max_examples=100, deadline=None)
def test_the_tracker_follows_the_play_exactly_as_the_mount_takes_it_up(moves: list[tuple[int, ...]]) -> None:
    mount, tracker = _mount(PLAYS), PlayTracker(PLAYS, 4)
    rng = np.random.default_rng(0)
    counters = np.zeros(4)
    mirror = -np.asarray(PLAYS) / 2  # counter 0, the play engaged in +: the mirror lags by half the play
    assert np.array_equal(tracker.after_reset(counters), mirror)
    for move in moves:
        command = np.array(move, dtype=np.int64)
        lost = mount.lost_steps(command, rng)
        counters = counters + command
        mirror = mirror + np.sign(command) * (np.abs(command) - lost)
        seen, taken = tracker.after_move(counters)
        assert np.allclose(seen, mirror, atol=1e-9)
        assert np.allclose(taken, lost)
        assert np.allclose(tracker.lag_steps, mount.lag_steps)


@given(st.lists(st.tuples(*[st.integers(-9000, 9000)] * 4), min_size=1, max_size=20))
@settings(max_examples=100, deadline=None)
def test_a_command_for_a_mirror_move_moves_the_mirror_by_exactly_that(wanted: list[tuple[int, ...]]) -> None:
    mount, tracker = _mount(PLAYS), PlayTracker(PLAYS, 4)
    rng = np.random.default_rng(0)
    counters = np.zeros(4)
    tracker.after_reset(counters)
    for move in wanted:
        m = np.array(move, dtype=np.float64)
        command = tracker.command_for(m)
        assert np.all(np.abs(command) >= np.abs(m)) and np.all(np.sign(command) == np.sign(m))
        lost = mount.lost_steps(command.astype(np.int64), rng)
        assert np.allclose(np.sign(command) * (np.abs(command) - lost), m)  # the mirror moved by m
        counters = counters + command
        tracker.after_move(counters)


def test_a_reversal_adds_the_play_and_a_reset_is_followed_by_the_counters_net_change() -> None:
    tracker = PlayTracker([1000.0, 0.0], 2)
    assert tracker.after_reset(np.array([0.0, 0.0])).tolist() == [-500.0, 0.0]
    assert tracker.command_for(np.array([300.0, 300.0])).tolist() == [300.0, 300.0]  # engaged in +: as asked
    assert tracker.command_for(np.array([-300.0, -300.0])).tolist() == [-1300.0, -300.0]  # a reversal: + the play
    assert tracker.command_for(np.array([0.0, 0.0])).tolist() == [0.0, 0.0]
    tracker.after_move(np.array([-200.0, 0.0]))  # 200 of the 1000 steps of play taken up: the mirror stood still
    assert tracker.lag_steps.tolist() == [300.0, 0.0]
    assert tracker.mirrors(np.array([-200.0, 0.0])).tolist() == [-500.0, 0.0]
    assert tracker.after_reset(np.array([-5000.0, 0.0])).tolist() == [-4500.0, 0.0]  # a reset that moved back


def test_without_play_an_aligner_acts_as_before_and_bad_plays_are_refused() -> None:
    results = []
    for extra in ([], ["aligner.play_steps=[0, 0, 0, 0]"]):
        cfg = make_cfg("env.p_goal=0.85", *extra)
        env = make_env(cfg)
        env.reset(seed=4)
        result = evaluate_episodes(env, make_aligner(cfg, np.random.default_rng(0), "quadratic"), 5)
        results.append([(r.outcome, r.steps, r.trace) for r in result.records])
    assert results[0] == results[1]
    with pytest.raises(ConfigError, match=r"aligner\.play_steps has 3 entries, expected 4"):
        make_cfg("aligner.play_steps=[1, 2, 3]")
    for bad in ("[1, 2, 3, -4]", "[1, 2, 3, nan]"):
        with pytest.raises(ConfigError, match=r"aligner\.play_steps=.*expected 4 plays \(steps, ≥ 0\)"):
            make_aligner(make_cfg(f"aligner.play_steps={bad}"), np.random.default_rng(0), "quadratic")


@pytest.mark.parametrize("method", ["separable", "quadratic", "hill"])
def test_with_the_play_known_the_aligner_knows_where_the_mirrors_are(method: str) -> None:
    """On a mount with play and nothing else, the aligner's positions are the mechanism's, move after move."""
    cfg = make_cfg(
        "env.p_goal=0.85",
        "testbed.actuator_model='backlash'",
        "testbed.noise_factor=3",
        "testbed.mount_seed=1",
        "env.max_episode_steps=60",
    )
    env = make_env(cfg)
    env.reset(seed=0)
    play = env.unwrapped.bench.actuators.width_steps
    cfg.aligner.play_steps = play.tolist()
    aligner = make_aligner(cfg, np.random.default_rng(0), method)
    obs, info = env.reset(seed=1)
    bench = env.unwrapped.bench
    aligner.begin_episode(info)
    assert aligner.play is not None

    def error() -> np.ndarray:
        # The bench's mechanism equals its counter after a restart, with the play engaged in +: the aligner's
        # positions (counters − lag) are the mechanism's less half the play, once the lags agree.
        return np.abs(bench._true - aligner.counters - play / 2)

    # The reset's path is not seen, so at first the lag is known only up to this error; the play only shrinks it
    # (both lags are clipped to the same band), and once a move has pressed an axis against the play's edge the
    # aligner knows where that mirror is, exactly.
    errors = [error()]
    assert np.allclose(errors[0], np.abs(aligner.play.lag_steps - bench.actuators.lag_steps))
    for _ in range(20):
        obs, _, terminated, truncated, info = env.step(aligner.act(obs, env))
        aligner.observe(info)
        errors.append(error())
        assert np.all(errors[-1] <= errors[-2] + 1e-6), errors
        if terminated or truncated:
            break
    assert errors[0].max() > 0 and np.allclose(errors[-1], 0.0), errors


def test_the_play_state_round_trips_through_a_checkpoint_and_a_state_file(tmp_path: Path) -> None:
    cfg = make_cfg("env.p_goal=0.85", "testbed.actuator_model='backlash'", "testbed.noise_factor=3")
    cfg.aligner.play_steps = PLAYS
    first = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    env = make_env(cfg)
    env.reset(seed=4)
    evaluate_episodes(env, first, 3)
    obs, info = env.reset()
    first.begin_episode(info)
    state = first.state_dict()
    assert first.play is not None and np.array_equal(state["play"]["lag_steps"], first.play.lag_steps)
    restored = make_aligner(cfg, np.random.default_rng(9), "quadratic")
    restored.load_state_dict(pickle.loads(pickle.dumps(state)))
    again = make_aligner(cfg, np.random.default_rng(9), "quadratic")
    load_state(again, save_state(first, tmp_path / "aligner.json"))
    expected = first.act(obs, env)  # once: a probe's sign draws from the aligner's random state
    for other in (restored, again):
        assert other.play is not None
        assert np.array_equal(other.play.lag_steps, first.play.lag_steps)
        assert np.array_equal(other.play.last_counters, first.play.last_counters)
        assert np.array_equal(other.act(obs, env), expected)
