from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fibercouple.errors import DataFileError
from fibercouple.optics import (
    BacklashActuators,
    DeadZoneActuators,
    DeadZoneDistribution,
    IdealActuators,
    load_dead_zone_csv,
    make_actuators,
    paper_dead_zones,
)
from fibercouple.optics import paper_data as paper
from tests.conftest import AXES_FILES


def _measurements(shared_data: Path, name: str) -> np.ndarray:
    path = shared_data / "dead_zone" / f"backlashStudy_act{name}.csv"
    with path.open() as fh:
        return np.array([float(r["Difference start-end"]) for r in csv.DictReader(fh)])


def test_embedded_quantiles_are_those_of_the_measurements(shared_data: Path) -> None:
    for axis, name in zip(paper.AXIS_NAMES, AXES_FILES, strict=True):
        values = _measurements(shared_data, name)
        expected = np.quantile(values, paper.DEAD_ZONE_QUANTILE_LEVELS)
        assert np.allclose(paper.DEAD_ZONE_QUANTILES_STEPS[axis], expected, atol=0.5)
        assert paper.DEAD_ZONE_MEAN_STEPS[axis] == pytest.approx(values.mean(), abs=0.01)


def test_loaded_csv_reproduces_the_measured_distribution(shared_data: Path) -> None:
    for name in AXES_FILES:
        values = _measurements(shared_data, name)
        dist = load_dead_zone_csv(shared_data / "dead_zone" / f"backlashStudy_act{name}.csv")
        # Linear interpolation between the sorted values shaves half of each extreme off the mean (≈ 2 % at most).
        assert dist.mean_steps == pytest.approx(values.mean(), rel=0.02)
        assert dist.quantiles_steps[0] == values.min() and dist.quantiles_steps[-1] == values.max()


def test_dead_zone_csv_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="does not exist"):
        load_dead_zone_csv(tmp_path / "none.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="Difference start-end"):
        load_dead_zone_csv(bad)


@pytest.mark.parametrize("noise_factor", [0.5, 1.0, 3.0])
def test_paper_noise_reduces_moves_by_n_times_the_mean_dead_zone(noise_factor: float) -> None:
    zones = paper_dead_zones()
    model = DeadZoneActuators(zones, noise_factor)
    rng = np.random.default_rng(0)
    command = np.array([60000, -60000, 60000, -60000])  # far larger than any dead zone: no clamping
    lost = np.array([model.lost_steps(command, rng) for _ in range(20000)])
    for axis, zone in enumerate(zones):
        assert lost[:, axis].mean() == pytest.approx(noise_factor * zone.mean_steps, rel=0.03, abs=1.0)
        # and the distribution is the measured one: close to N × the paper's sample mean
        paper_mean = paper.DEAD_ZONE_MEAN_STEPS[paper.AXIS_NAMES[axis]]
        assert lost[:, axis].mean() == pytest.approx(noise_factor * paper_mean, rel=0.05, abs=1.0)


@given(st.lists(st.integers(-8000, 8000), min_size=4, max_size=4), st.floats(0, 4))
@settings(max_examples=200)
def test_lost_steps_never_exceed_the_move(command: list[int], noise_factor: float) -> None:
    model = DeadZoneActuators(paper_dead_zones(), noise_factor)
    lost = model.lost_steps(np.array(command), np.random.default_rng(0))
    assert np.all(lost >= 0) and np.all(lost <= np.abs(command))


def test_noise_factor_zero_is_ideal() -> None:
    model = make_actuators("dead_zone", 4, 0.0, None)
    assert isinstance(model, IdealActuators)
    assert not model.lost_steps(np.array([5, -5, 5, -5]), np.random.default_rng(0)).any()


def test_backlash_takes_up_the_play_only_on_reversal() -> None:
    zone = DeadZoneDistribution((0.0, 1.0), (400.0, 400.0))  # a play of exactly 400 steps
    model = BacklashActuators([zone], noise_factor=1.0)
    rng = np.random.default_rng(0)
    model.restart(rng)
    assert model.lost_steps(np.array([1000]), rng)[0] == 0  # engaged in + after the restart
    assert model.lost_steps(np.array([1000]), rng)[0] == 0
    assert model.lost_steps(np.array([-1000]), rng)[0] == 400  # reversal: the play is taken up first
    assert model.lost_steps(np.array([-1000]), rng)[0] == 0
    assert model.lost_steps(np.array([100]), rng)[0] == 100  # inside the play: the mechanism does not move
    assert model.lost_steps(np.array([-50]), rng)[0] == 50
    assert model.lost_steps(np.array([1000]), rng)[0] == 400 - 50


@given(st.lists(st.integers(-6000, 6000), min_size=1, max_size=60))
@settings(max_examples=100)
def test_backlash_keeps_the_mechanism_within_one_play_of_the_counter(moves: list[int]) -> None:
    model = BacklashActuators(paper_dead_zones(), noise_factor=2.0)
    rng = np.random.default_rng(1)
    model.restart(rng)
    counter = np.zeros(4)
    mechanism = np.zeros(4)
    for m in moves:
        command = np.array([m, -m, m // 2, m])
        lost = model.lost_steps(command, rng)
        counter += command
        mechanism += np.sign(command) * (np.abs(command) - lost)
        assert np.all(np.abs(counter - mechanism) <= model.width_steps + 1e-9)


def test_a_mount_seed_keeps_the_play_of_the_mount_through_every_restart() -> None:
    fixed = BacklashActuators(paper_dead_zones(), noise_factor=3.0, mount_seed=1)
    first = fixed.width_steps.copy()
    assert np.all(first > 0) and np.array_equal(fixed.lag_steps, first / 2)
    for seed in range(5):  # seeded resets restart the bench with other random sources: the mount stays
        fixed.lag_steps = -fixed.width_steps / 2
        fixed.restart(np.random.default_rng(seed))
        assert np.array_equal(fixed.width_steps, first)
        assert np.array_equal(fixed.lag_steps, first / 2)  # engaged in + again
    # The same seed is the same mount; another seed another one; the play is N times the drawn dead zone.
    assert np.array_equal(BacklashActuators(paper_dead_zones(), 3.0, mount_seed=1).width_steps, first)
    assert not np.array_equal(BacklashActuators(paper_dead_zones(), 3.0, mount_seed=2).width_steps, first)
    assert np.allclose(BacklashActuators(paper_dead_zones(), 1.0, mount_seed=1).width_steps * 3.0, first)
    # Without a seed every restart draws a new mount from its random source.
    free = BacklashActuators(paper_dead_zones(), noise_factor=3.0)
    free.restart(np.random.default_rng(0))
    a = free.width_steps.copy()
    free.restart(np.random.default_rng(1))
    assert not np.array_equal(free.width_steps, a)
    free.restart(np.random.default_rng(0))
    assert np.array_equal(free.width_steps, a)


def test_the_virtual_table_meets_the_same_mounts_at_every_seeded_reset() -> None:
    from fibercouple.config import load_config
    from fibercouple.env import make_env

    def plays(*overrides: str) -> list[list[float]]:
        env = make_env(load_config(None, ["testbed.noise_factor=3", "testbed.actuator_model='backlash'", *overrides]))
        out = []
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            out.append(env.unwrapped.bench.actuators.width_steps.tolist())
        return out

    table = plays()
    assert table[0] == table[1] == table[2]
    assert plays("testbed.mount_seed=1")[0] != table[0]
    family = plays("testbed.new_mount_each_reset=true")
    assert family[0] != family[1]


def test_unknown_model_and_missing_data_are_refused() -> None:
    with pytest.raises(ValueError, match="actuator_model"):
        make_actuators("magic", 4, 1.0, None)
    with pytest.raises(ValueError, match="dead-zone data"):
        make_actuators("dead_zone", 3, 1.0, None)


def test_the_harsh_tables_mounts_have_the_play_its_file_states() -> None:
    from fibercouple.config import load_config
    from fibercouple.env import make_env

    env = make_env(load_config(Path(__file__).parents[3] / "examples" / "testbed-harsh.toml"))
    env.reset(seed=123)
    plays = env.unwrapped.bench.actuators.width_steps
    assert np.rint(plays).tolist() == [697, 60, 60, 10560]  # the numbers in its header and in docs/config.md
