"""The family a shipped agent is trained on reaches what real mounts do: x–y cross-talk on the Gaussian table,
piezo-inertia steps whose size differs by direction and axis, and plays the residual aligner is told or not."""

from __future__ import annotations

import numpy as np
import pytest

from fibercouple.agents.residual import ResidualEnv, ResidualMove, make_residual_aligner
from fibercouple.bench.randomize import with_crosstalk
from fibercouple.env import make_env
from fibercouple.env.fiber_env import fiber_env
from fibercouple.optics import BacklashActuators
from fibercouple.optics.actuators import StepSizeActuators
from fibercouple.optics.coupling import GaussianCoupling, two_mirror_precision
from tests.conftest import make_cfg


def test_crosstalk_mixes_each_mounts_axes_into_the_precision() -> None:
    precision, width = with_crosstalk(np.eye(4), np.array([100.0, 200.0, 300.0, 400.0]), 0.1)
    # M = [[1, .1], [.1, 1]] per mount: MᵀM = [[1.01, 0.2], [0.2, 1.01]], its diagonal taken into the widths
    assert precision[0, 1] == pytest.approx(0.2 / 1.01) and precision[2, 3] == pytest.approx(0.2 / 1.01)
    assert precision[0, 2] == 0 and np.allclose(np.diag(precision), 1)
    assert np.allclose(width, np.array([100.0, 200.0, 300.0, 400.0]) / np.sqrt(1.01))


def test_a_gaussian_table_with_crosstalk_is_the_table_seen_through_the_mix() -> None:
    rho, c = 0.9, 0.15
    centre, width = np.zeros(4), np.array([1e4, 2e4, 1.2e4, 1.8e4])
    precision, mixed_width = with_crosstalk(two_mirror_precision(rho), width, c)
    table = GaussianCoupling(0.9, centre, mixed_width, precision)
    mix = np.eye(4)
    mix[0, 1] = mix[1, 0] = mix[2, 3] = mix[3, 2] = c
    for u in np.random.default_rng(1).normal(0, 0.7, (5, 4)):  # σ units of the table without cross-talk
        seen = mix @ u
        want = 0.9 * np.exp(-0.5 * seen @ two_mirror_precision(rho) @ seen)
        assert table.efficiency(u * width) == pytest.approx(want, rel=1e-9)


FAMILY = [
    "testbed.noise_factor=2",
    "testbed.actuator_model='backlash'",
    "testbed.randomize={rho=[-0.9, 0.9], crosstalk=[-0.15, 0.15], step_size_share=0.4, "
    "step_backward_ratio=[0.7, 1.3], told_play_share=0.5}",
]


def test_some_tables_have_direction_dependent_steps_and_the_others_keep_their_mounts() -> None:
    env = make_env(make_cfg(*FAMILY))
    kinds, mounts = [], set()
    for k in range(40):
        _, info = env.reset(seed=2 if k == 0 else None)
        draw, bench = info["testbed"], fiber_env(env).bench
        actuators = bench.actuators  # type: ignore[attr-defined]
        assert -0.15 <= draw["crosstalk"] <= 0.15
        if draw.get("actuator_model") == "inertia":
            assert isinstance(actuators, StepSizeActuators) and "play_steps" not in draw
            assert np.allclose(actuators.backward_ratio, draw["step_backward_ratio"])
            assert all(0.7 <= r <= 1.3 for r in draw["step_backward_ratio"])
        else:
            assert isinstance(actuators, BacklashActuators) and len(draw["play_steps"]) == 4
            mounts.add(id(actuators))
        kinds.append(draw.get("actuator_model"))
    assert 8 < kinds.count("inertia") < 28
    assert len(mounts) == 1  # the table's own mounts come back after a table of piezo-inertia steps


def test_the_residual_aligner_is_told_the_play_of_some_tables() -> None:
    cfg = make_cfg(*FAMILY, "agent.residual='quadratic'", "testbed.randomize.episodes_per_table=2")
    env = ResidualEnv(make_env(cfg), ResidualMove(make_residual_aligner(cfg), 0.5))
    told = []
    for k in range(30):
        _, info = env.reset(seed=8 if k == 0 else None)
        draw, aligner = info["testbed"], env.residual.aligner
        if draw["episode_on_table"] == 0:
            expected = draw.get("play_steps") if draw["told_play"] else None
            assert aligner.cfg.aligner.play_steps == expected
            told.append(expected is not None)
    assert 2 < sum(told) < len(told) - 2


def test_a_table_of_other_actuators_starts_with_the_mechanism_where_the_counters_are() -> None:
    from dataclasses import replace

    env = make_env(make_cfg(*FAMILY))
    env.reset(seed=3)
    bench = fiber_env(env).bench
    randomizer = bench.randomizer  # type: ignore[attr-defined]
    draw = randomizer.draw(np.random.default_rng(0))
    inertia = replace(draw, actuator_model="inertia", step_backward_ratio=(0.8, 1.2, 0.9, 1.1))
    backlash = replace(draw, actuator_model="backlash", step_backward_ratio=None)
    randomizer.apply(bench, backlash)  # whatever the first table was
    for kind in (inertia, backlash):
        bench._true = bench.positions_steps() + 50_000.0  # type: ignore[attr-defined]  # parted by the last table
        randomizer.apply(bench, kind)
        assert np.array_equal(bench.true_positions_steps(), bench.positions_steps())  # type: ignore[attr-defined]
    parted = bench.positions_steps() + 50_000.0  # type: ignore[attr-defined]
    bench._true = parted.copy()  # type: ignore[attr-defined]
    randomizer.apply(bench, inertia, misalign=False)  # a saved table continued: its mechanism is the saved one
    assert np.array_equal(bench.true_positions_steps(), parted)  # type: ignore[attr-defined]
