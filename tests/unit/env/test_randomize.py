"""Domain randomisation: every episode's testbed drawn from the configured ranges, seeded, kept in checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from fibercouple.config import Config
from fibercouple.env import make_env
from fibercouple.env.fiber_env import fiber_env
from fibercouple.errors import ConfigError
from fibercouple.optics import DeadZoneActuators
from tests.conftest import make_cfg

SIGMA = np.array(Config().testbed.width_steps)
RANGES = [
    "testbed.noise_factor=2",
    "testbed.randomize={width_scale=[0.8, 1.25], rho=[-0.9, 0.9], amplitude=[0.88, 0.95], "
    "noise_factor=[0.0, 2.0], offset_sigma=0.3}",
]


def _draws(seed: int, episodes: int, *overrides: str) -> list[dict]:
    env = make_env(make_cfg(*RANGES, *overrides))
    draws = []
    for k in range(episodes):
        _, info = env.reset(seed=seed if k == 0 else None)
        draws.append(info["testbed"])
    return draws


def test_every_episode_draws_within_the_ranges() -> None:
    draws = _draws(0, 60)
    widths = np.array([d["width_steps"] for d in draws]) / SIGMA
    assert widths.min() >= 0.8 and widths.max() <= 1.25 and widths.std() > 0.05
    rho = np.array([d["rho"] for d in draws])
    assert rho.min() >= -0.9 and rho.max() <= 0.9 and rho.std() > 0.2
    amplitude = np.array([d["amplitude"] for d in draws])
    assert amplitude.min() >= 0.88 and amplitude.max() <= 0.95
    noise = np.array([d["noise_factor"] for d in draws])
    assert noise.min() >= 0.0 and noise.max() <= 2.0
    offset = np.array([d["offset_steps"] for d in draws]) / widths / SIGMA
    assert np.abs(offset).max() <= 0.3 + 1e-9
    assert len({tuple(d["width_steps"]) for d in draws}) == 60  # a new testbed every episode


def test_the_draws_are_seeded() -> None:
    assert _draws(3, 5) == _draws(3, 5)
    assert _draws(3, 5) != _draws(4, 5)


def test_the_bench_becomes_the_drawn_testbed() -> None:
    env = make_env(make_cfg(*RANGES))
    _, info = env.reset(seed=1)
    bench = fiber_env(env).bench
    draw = info["testbed"]
    assert np.allclose(bench.coupling.width_steps, draw["width_steps"])  # type: ignore[attr-defined]
    assert bench.coupling.amplitude == draw["amplitude"]  # type: ignore[attr-defined]
    precision = bench.coupling.precision  # type: ignore[attr-defined]
    assert (precision is not None and precision[0, 2] == pytest.approx(-draw["rho"], abs=1e-9)) or draw["rho"] == 0
    actuators = bench.actuators  # type: ignore[attr-defined]
    assert isinstance(actuators, DeadZoneActuators) and actuators.noise_factor == draw["noise_factor"]
    assert info["power"] >= 0.2  # the reset ran on the drawn testbed


def test_a_checkpointed_env_continues_with_the_same_testbed_and_draws() -> None:
    cfg = make_cfg(*RANGES)
    a = make_env(cfg)
    a.reset(seed=2)
    a.step(np.zeros(4, dtype=np.float32))
    b = make_env(cfg)
    b.reset(seed=99)
    fiber_env(b).set_state(fiber_env(a).get_state())
    assert np.array_equal(fiber_env(b).bench.coupling.width_steps, fiber_env(a).bench.coupling.width_steps)  # type: ignore[attr-defined]
    _, info_a = a.reset()
    _, info_b = b.reset()
    assert info_a["testbed"] == info_b["testbed"]


def test_without_randomisation_nothing_is_drawn() -> None:
    _, info = make_env(make_cfg()).reset(seed=0)
    assert "testbed" not in info


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("testbed.randomize={width_scale=[1.2, 0.8]}", r"width_scale=\[1.2, 0.8\]: expected \[low, high\]"),
        ("testbed.randomize={rho=[-1.0, 0.5]}", r"rho=\[-1.0, 0.5\]: expected values in \(-1, 1\)"),
        ("testbed.randomize={amplitude=[0.8, 0.9]}", r"reaches down to or below env.p_goal=0.85"),
        ("testbed.randomize={noise_factor=[0, 1]}", r"needs testbed.noise_factor > 0"),
        ("testbed.randomize={size=[1, 2]}", r"testbed.randomize.size: unknown key"),
    ],
)
def test_bad_ranges_are_refused_with_their_key(setting: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        make_cfg(setting)


FAMILY = [
    "testbed.noise_factor=3",
    "testbed.randomize={backlash_share=0.5, step_loss=[0.0, 0.05], meter_noise=[0.0, 0.02], "
    "drift_random_walk=[0.0, 10.0], noise_factor=[0.0, 3.0]}",
]


def test_the_tables_imprecision_is_drawn_too_and_the_bench_becomes_it() -> None:
    from fibercouple.optics import BacklashActuators

    env = make_env(make_cfg(*FAMILY))
    kinds = []
    for k in range(40):
        _, info = env.reset(seed=5 if k == 0 else None)
        draw, bench = info["testbed"], fiber_env(env).bench
        assert 0 <= draw["step_loss"] <= 0.05 and 0 <= draw["meter_noise"] <= 0.02
        assert 0 <= draw["drift_random_walk"] <= 10
        assert np.allclose(bench.step_loss.mean_fraction, draw["step_loss"])  # type: ignore[attr-defined]
        assert bench.meter_noise_relative == draw["meter_noise"]  # type: ignore[attr-defined]
        assert np.allclose(bench.drift_random_walk_steps, draw["drift_random_walk"])  # type: ignore[attr-defined]
        backlash = isinstance(bench.actuators, BacklashActuators)  # type: ignore[attr-defined]
        assert backlash == (draw["actuator_model"] == "backlash")
        kinds.append(draw["actuator_model"])
    assert 10 < kinds.count("backlash") < 30
    assert make_cfg(*FAMILY).neutral_mode() == "follow"  # some drawn tables lose steps


def test_a_checkpoint_taken_on_a_drawn_backlash_table_continues_exactly() -> None:
    cfg = make_cfg(*FAMILY)
    a = make_env(cfg)
    a.reset(seed=0)
    while fiber_env(a).bench.draw.actuator_model != "backlash":  # type: ignore[attr-defined]
        a.reset()
    a.step(np.full(4, 0.5, dtype=np.float32))
    b = make_env(cfg)
    b.reset(seed=99)
    fiber_env(b).set_state(fiber_env(a).get_state())
    moves = [np.array([0.3, -0.6, 0.2, -0.1], np.float32), np.array([-0.5, 0.4, -0.3, 0.6], np.float32)]
    for move in moves:
        assert a.step(move)[4]["power"] == b.step(move)[4]["power"]
    assert a.reset()[1]["testbed"] == b.reset()[1]["testbed"]


def test_backlash_share_needs_dead_zones() -> None:
    with pytest.raises(ConfigError, match=r"backlash_share .* needs noise_factor > 0"):
        make_cfg("testbed.randomize={backlash_share=0.5}")
    with pytest.raises(ConfigError, match=r"testbed\.randomize\.step_loss=\[0\.0, 0\.7\]"):
        make_cfg("testbed.randomize={step_loss=[0.0, 0.7]}")


HELD = ["testbed.noise_factor=2", "testbed.randomize={width_scale=[0.8, 1.25], rho=[-0.9, 0.9], episodes_per_table=3}"]


def test_a_table_is_held_for_its_episodes_and_then_drawn_anew() -> None:
    env = make_env(make_cfg(*HELD))
    draws = []
    for k in range(7):
        _, info = env.reset(seed=4 if k == 0 else None)
        draws.append(info["testbed"])
    assert [d["episode_on_table"] for d in draws] == [0, 1, 2, 0, 1, 2, 0]
    tables = [tuple(d["width_steps"]) for d in draws]
    assert tables[0] == tables[1] == tables[2] != tables[3] == tables[4] == tables[5] != tables[6]
    # The tables drawn are the first three draws of a family that draws every episode, from the same seed.
    every = _draws(4, 3, "testbed.randomize={width_scale=[0.8, 1.25], rho=[-0.9, 0.9]}")
    assert [tables[0], tables[3], tables[6]] == [tuple(d["width_steps"]) for d in every]
    _, again = env.reset(seed=4)  # a seeded reset begins on a new draw: the same one as before
    assert again["testbed"]["episode_on_table"] == 0 and tuple(again["testbed"]["width_steps"]) == tables[0]


def test_a_checkpoint_keeps_how_many_episodes_the_table_has_had() -> None:
    cfg = make_cfg(*HELD)
    a = make_env(cfg)
    a.reset(seed=2)
    a.reset()
    b = make_env(cfg)
    b.reset(seed=99)
    fiber_env(b).set_state(fiber_env(a).get_state())
    for _ in range(2):  # the third episode on that table, then a new one: on both
        assert a.reset()[1]["testbed"] == b.reset()[1]["testbed"]


def test_episodes_per_table_is_refused_below_one() -> None:
    with pytest.raises(ConfigError, match=r"episodes_per_table"):
        make_cfg("testbed.randomize={width_scale=[0.8, 1.2], episodes_per_table=0}")
