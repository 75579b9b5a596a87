"""The testbed's physics of a table over days: random step loss and a random-walk drift of the optimum."""

from __future__ import annotations

import numpy as np
import pytest

from fibercouple.bench import VirtualBench, make_virtual_bench
from fibercouple.config import load_config
from fibercouple.errors import ConfigError
from fibercouple.optics import GaussianCoupling, StepLoss
from fibercouple.optics import paper_data as paper

MU = np.array(paper.CENTRE_STEPS)
SIGMA = np.array(paper.WIDTH_STEPS)


def _bench(**kwargs: object) -> VirtualBench:
    coupling = GaussianCoupling(0.92, MU, SIGMA)
    return VirtualBench(
        coupling, np.rint(MU).astype(np.int64), paper.AXIS_NAMES, rng=np.random.default_rng(3), **kwargs
    )  # type: ignore[arg-type]


def test_step_loss_has_the_configured_mean_and_spread_and_the_counter_counts_the_command() -> None:
    mean = np.array([0.02, 0.05, 0.0, 0.1])
    bench = _bench(step_loss=StepLoss(mean))
    command = np.array([6000, -6000, 6000, 6000])
    losses = []
    for _ in range(2000):
        before_true, before_counter = bench.true_positions_steps(), bench.positions_steps()
        result = bench.move(command if len(losses) % 2 == 0 else -command)
        sent = result.positions_steps - before_counter
        assert np.array_equal(np.abs(sent), np.abs(command))  # the controller counts every step
        losses.append(1.0 - np.abs(bench.true_positions_steps() - before_true) / np.abs(command))
    fractions = np.array(losses)
    # f ~ U(0, 2m): mean m, standard deviation m/√3, never more than 2m.
    assert fractions.mean(axis=0) == pytest.approx(mean, abs=0.003)
    assert fractions.std(axis=0) == pytest.approx(mean / np.sqrt(3), abs=0.003)
    assert np.all(fractions <= 2 * mean + 1e-9) and np.all(fractions >= -1e-9)
    # What is missed is never taken back: the mechanism wanders away from the counter.
    assert np.abs(bench.true_positions_steps() - bench.positions_steps())[:2].min() > 0


def test_step_loss_is_spread_along_the_move() -> None:
    bench = _bench(step_loss=StepLoss([0.1, 0.1, 0.1, 0.1]), in_motion_samples=5)
    start = bench.true_positions_steps()
    result = bench.move(np.array([6000, 0, 0, 0]))
    travelled = bench.true_positions_steps()[0] - start[0]
    assert 4800 <= travelled <= 6000
    expected = GaussianCoupling(0.92, MU, SIGMA).efficiency(
        start + np.outer(np.linspace(0, 1, 5), [travelled, 0, 0, 0])
    )
    assert np.allclose(result.in_motion, expected)


def test_random_walk_drift_has_variance_sigma_squared_times_t_and_is_seeded() -> None:
    sigma = np.array([10.0, 0.0, 20.0, 5.0])
    ends = []
    for seed in range(400):
        bench = _bench(drift_random_walk_steps=sigma)
        bench.restart(np.random.default_rng(seed))
        for _ in range(10):
            bench.wait(100.0)  # 1000 s in all
        ends.append(bench.optimum_steps() - MU)
    drift = np.array(ends)
    assert drift.std(axis=0) == pytest.approx(sigma * np.sqrt(1000.0), rel=0.12)
    assert np.all(drift[:, 1] == 0.0)
    assert abs(drift.mean(axis=0)[0]) < 4 * sigma[0] * np.sqrt(1000.0) / np.sqrt(400)
    a, b = _bench(drift_random_walk_steps=sigma), _bench(drift_random_walk_steps=sigma)
    for bench in (a, b):
        bench.restart(np.random.default_rng(7))
        bench.move(np.array([100, 100, 100, 100]))
        bench.wait(3600.0)
    assert np.array_equal(a.optimum_steps(), b.optimum_steps())


def test_the_random_walk_runs_during_moves_on_the_bench_clock() -> None:
    bench = _bench(drift_random_walk_steps=[50.0, 50.0, 50.0, 50.0], drift_steps_per_s=[1.0, 0.0, 0.0, 0.0])
    for _ in range(200):
        bench.move(np.array([6000, 0, 0, 0]))
        bench.move(np.array([-6000, 0, 0, 0]))
    t = bench.time_s()
    offset = bench.optimum_steps() - MU
    assert t == pytest.approx(400 * 1.3)
    assert np.all(np.abs(offset - [t, 0, 0, 0]) < 5 * 50.0 * np.sqrt(t))
    assert np.all(offset[1:] != 0)


def test_wait_advances_the_clock_and_the_linear_drift() -> None:
    bench = _bench(drift_steps_per_s=[2.0, 0.0, -1.0, 0.0])
    bench.wait(10.0)
    assert bench.time_s() == 10.0
    assert np.allclose(bench.optimum_steps() - MU, [20.0, 0.0, -10.0, 0.0])
    with pytest.raises(ValueError, match="duration_s"):
        bench.wait(-1.0)


def test_the_config_builds_a_drifting_table_and_refuses_bad_values() -> None:
    cfg = load_config(None, ["testbed.step_loss_fraction=0.03", "testbed.drift_random_walk_steps=[5, 5, 5, 5]"])
    bench = make_virtual_bench(cfg, np.random.default_rng(0))
    assert bench.step_loss is not None and np.allclose(bench.step_loss.mean_fraction, 0.03)
    assert cfg.testbed.drifts() and not load_config(None).testbed.drifts()
    with pytest.raises(ConfigError, match=r"testbed.step_loss_fraction=0.7: expected fractions in \[0, 0.5\]"):
        load_config(None, ["testbed.step_loss_fraction=0.7"])
    with pytest.raises(ConfigError, match=r"testbed.step_loss_fraction has 2 entries, expected 4"):
        load_config(None, ["testbed.step_loss_fraction=[0.1, 0.1]"])
    with pytest.raises(ConfigError, match=r"testbed\.drift_random_walk_steps"):
        load_config(None, ["testbed.drift_random_walk_steps=[1, 1, -1, 1]"])
