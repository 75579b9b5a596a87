from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import fibercouple
from fibercouple.bench import VirtualBench
from fibercouple.config import Config
from fibercouple.env import ENV_ID, FiberCouplingEnv, make_env, reward, round_half_away
from tests.conftest import make_cfg

MU = np.array(Config().testbed.centre_steps)
SIGMA = np.array(Config().testbed.width_steps)


def _bench(env: FiberCouplingEnv) -> VirtualBench:
    assert isinstance(env.bench, VirtualBench)
    return env.bench


def test_registered_with_the_papers_time_limit() -> None:
    assert fibercouple.__version__
    assert gym.spec(ENV_ID).max_episode_steps == 30
    env = gym.make(ENV_ID)
    assert isinstance(env.unwrapped, FiberCouplingEnv)


@pytest.mark.parametrize(
    "overrides",
    [
        (),
        ("testbed.noise_factor=1",),
        ("testbed.noise_factor=2", "testbed.actuator_model=backlash", "testbed.meter_noise_relative=0.01"),
        ("env.obs_power_average=false", "env.obs_power_max=false", "env.obs_positions=true"),
        ("reset.method=random_box",),
        ("reset.method=neutral", "env.history_length=1"),
    ],
)
def test_passes_the_gymnasium_and_sb3_checkers(overrides: tuple[str, ...]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        gym_check_env(FiberCouplingEnv(make_cfg(*overrides)), skip_render_check=True)
        sb3_check_env(FiberCouplingEnv(make_cfg(*overrides)))


def test_observation_after_reset_is_the_papers_layout() -> None:
    env = FiberCouplingEnv()
    obs, info = env.reset(seed=0)
    p0 = np.float32(info["power"])
    expected = np.array([p0] + 4 * [0, 0, 0, 0, p0, p0, 0, p0], dtype=np.float32)
    assert obs.shape == (33,)
    assert np.array_equal(obs, expected)
    assert info["power"] >= 0.2


@pytest.mark.parametrize(
    ("overrides", "size"),
    [
        ((), 1 + 8 * 4),
        (("env.obs_power_average=false",), 1 + 7 * 4),
        (("env.obs_power_max=false",), 1 + 6 * 4),
        (("env.obs_power_average=false", "env.obs_power_max=false"), 1 + 5 * 4),
        (("env.history_length=6", "env.obs_positions=true"), 1 + 8 * 6 + 4),
    ],
)
def test_observation_size_follows_the_flags(overrides: tuple[str, ...], size: int) -> None:
    env = FiberCouplingEnv(make_cfg(*overrides))
    assert env.observation_space.shape == (size,)
    obs, _ = env.reset(seed=1)
    env.action_space.seed(1)
    obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (size,) and env.observation_space.contains(obs)


def test_step_appends_a_block_from_the_real_in_motion_samples() -> None:
    env = FiberCouplingEnv()
    obs0, _ = env.reset(seed=0)
    bench = _bench(env)
    start = bench.positions_steps()
    action = np.array([0.5, -0.25, 1.0, 0.0], dtype=np.float32)
    obs, r, _, truncated, info = env.step(action)
    sent = np.array([3000, -1500, 6000, 0])
    assert np.array_equal(info["sent_steps"], sent)
    path = start + np.outer(np.linspace(0, 1, 10), sent)
    samples = bench.coupling.efficiency(path)
    assert np.allclose(info["in_motion_power"], samples)
    block = obs[-8:]
    assert np.allclose(block[:4], sent / 6000)
    assert block[4] == pytest.approx(samples.mean(), abs=1e-6)  # P_ave
    assert block[5] == pytest.approx(samples.max(), abs=1e-6)  # P_max
    assert block[6] == pytest.approx(samples.argmax() / 9)  # x_max
    assert block[7] == pytest.approx(info["power"], abs=1e-6)  # P_t, settled after the move
    # The history shifted by one block: the new leading scalar is the P of the oldest remaining block.
    assert np.array_equal(obs[:-8], obs0[8:])
    assert r == pytest.approx(reward(info["power"], 1, 30, 0.05, 0.85, 0.2, env.config.reward))
    assert np.array_equal(info["positions_steps"], start + sent)
    assert not truncated


def test_x_max_marks_where_a_move_crossed_the_peak() -> None:
    env = FiberCouplingEnv()
    env.reset(seed=0)
    guard, bench = env.guard, _bench(env)
    guard.move_to(np.rint(MU - [4500, 0, 0, 0]).astype(np.int64))  # 4500 steps left of the peak on m1x
    obs, _, _, _, info = env.step(np.array([1.5, 0, 0, 0], dtype=np.float32))  # clipped to +6000: crosses it
    samples = info["in_motion_power"]
    assert int(samples.argmax()) == 7  # 4500/6000 of the way = sample 6.75 → the nearest sample is 7
    assert obs[-2] == pytest.approx(7 / 9)
    assert samples.max() == pytest.approx(bench.coupling.efficiency(MU + [-4500 + 6000 * 7 / 9, 0, 0, 0]))


def test_rounding_is_half_away_from_zero() -> None:
    assert round_half_away(np.array([0.5, -0.5, 1.5, 2.5, -2.5, 0.49])).tolist() == [1, -1, 2, 3, -3, 0]


def test_goal_terminates_with_the_goal_reward() -> None:
    env = FiberCouplingEnv()
    env.reset(seed=0)
    env.guard.move_to(np.rint(MU - [3000, 0, 0, 0]).astype(np.int64))
    _, r, terminated, truncated, info = env.step(np.array([0.5, 0, 0, 0], dtype=np.float32))
    assert info["outcome"] == "goal" and terminated and not truncated
    expected = 100 * (0.5 * math.exp(-5 / 30) + 0.5 * math.exp(info["power"] / 0.85))
    assert r == pytest.approx(expected)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4, dtype=np.float32))


def test_fail_terminates_with_the_fail_reward() -> None:
    env = FiberCouplingEnv()
    env.reset(seed=0)
    env.guard.move_to(np.rint(MU + 2.5 * SIGMA).astype(np.int64))
    _, r, terminated, _, info = env.step(np.array([1, 1, 1, 1], dtype=np.float32))
    assert info["outcome"] == "fail" and terminated
    expected = -100 * (0.5 * math.exp(-5 / 30) + 0.5 * math.exp(-5 * info["power"] / 0.05))
    assert r == pytest.approx(expected)


def test_truncation_comes_from_the_time_limit_only() -> None:
    cfg = make_cfg("env.max_episode_steps=5")
    env = make_env(cfg)
    env.reset(seed=0)
    env.unwrapped.guard.move_to(np.rint(MU + [0, 0, 0, 1.3 * SIGMA[3]]).astype(np.int64))  # P ≈ 0.4
    flags = [env.step(np.zeros(4, dtype=np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    bare = FiberCouplingEnv(cfg)
    bare.reset(seed=0)
    assert all(not bare.step(np.zeros(4, dtype=np.float32))[3] for _ in range(5))


def test_a_time_limit_longer_than_t_is_refused() -> None:
    env = gym.make(ENV_ID, config=make_cfg("env.max_episode_steps=3"))  # the registered limit is 30
    env.reset(seed=0)
    env.unwrapped.guard.move_to(np.rint(MU + [0, 0, 0, 1.3 * SIGMA[3]]).astype(np.int64))
    for _ in range(3):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(RuntimeError, match="max_episode_steps=3"):
        env.step(np.zeros(4, dtype=np.float32))


def test_a_seed_reproduces_a_whole_sequence_of_episodes() -> None:
    def run(seed: int) -> list[np.ndarray]:
        env = make_env(make_cfg("testbed.noise_factor=1", "testbed.meter_noise_relative=0.01"))
        env.action_space.seed(seed)
        out = [env.reset(seed=seed)[0]]
        for _ in range(200):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            out.append(obs)
            if terminated or truncated:
                out.append(env.reset()[0])
        return out

    a, b, c = run(3), run(3), run(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=False))


def test_a_seeded_reset_restarts_the_virtual_bench() -> None:
    env = FiberCouplingEnv()
    first, _ = env.reset(seed=7)
    env.action_space.seed(7)
    for _ in range(5):
        env.step(env.action_space.sample())
    again, _ = env.reset(seed=7)
    assert np.array_equal(first, again)


def test_bad_actions_move_nothing() -> None:
    env = FiberCouplingEnv()
    env.reset(seed=0)
    before = env.guard.positions_steps()
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
    assert np.array_equal(env.guard.positions_steps(), before)


def test_goal_can_be_changed_and_is_validated() -> None:
    env = FiberCouplingEnv()
    env.set_goal(0.9)
    assert env.goal == 0.9
    assert env.max_return() == pytest.approx(100 * (0.5 * math.exp(-1 / 6) + 0.5 * math.exp(0.92 / 0.9)))
    with pytest.raises(ValueError, match=r"goal=0\.25"):
        env.set_goal(0.25)


def test_docstring_has_the_gymnasium_sections() -> None:
    doc = FiberCouplingEnv.__doc__ or ""
    for section in (
        "Description",
        "Action Space",
        "Observation Space",
        "Rewards",
        "Starting State",
        "Episode End",
        "Arguments",
        "Version History",
    ):
        assert f"## {section}" in doc
    assert "Termination" in doc and "Truncation" in doc
