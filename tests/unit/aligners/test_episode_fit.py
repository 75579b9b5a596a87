"""The model aligners know a new table within its first episode: the fit of one episode's readings, and no dithering."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from fibercouple.aligners import QuadraticAligner, make_aligner
from fibercouple.optics.coupling import two_mirror_precision
from tests.conftest import make_cfg

WIDTHS = np.array([12000.0, 19000.0, 13000.0, 18000.0])
REFERENCE = np.array([5.0e6, 5.0e6, 5.0e6, 5.0e6])
PEAK = 0.92


def _aligner(*overrides: str) -> QuadraticAligner:
    cfg = make_cfg(f"aligner.width_steps={WIDTHS.tolist()}", f"testbed.amplitude={PEAK}", *overrides)
    aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    assert isinstance(aligner, QuadraticAligner)
    return aligner


def _efficiency(counters: np.ndarray, optimum_z: np.ndarray, precision: np.ndarray) -> np.ndarray:
    d = (np.atleast_2d(counters) - REFERENCE) / WIDTHS - optimum_z
    return PEAK * np.exp(-0.5 * np.einsum("ji,ik,jk->j", d, precision, d))


def _episode(
    aligner: QuadraticAligner, optimum_z: np.ndarray, precision: np.ndarray, moves: np.ndarray, noise: float, seed: int
) -> None:
    """One episode of ``moves`` (steps) on the Gaussian (``optimum_z``, ``precision``), each with 10 samples."""
    rng = np.random.default_rng(seed)

    def read(counters: np.ndarray) -> np.ndarray:
        value = _efficiency(counters, optimum_z, precision)
        return value * (1.0 + noise * rng.standard_normal(value.shape))

    counters = REFERENCE.copy()
    aligner.begin_episode({"positions_steps": counters, "power": float(read(counters)[0]), "goal": 0.99})
    fractions = np.linspace(0.0, 1.0, 10)
    for move in moves:
        path = counters + np.outer(fractions, move)
        counters = counters + move
        info: dict[str, Any] = {
            "positions_steps": counters,
            "in_motion_power": read(path),
            "in_motion_times_s": fractions,
            "sent_steps": move,
            "power": float(read(counters)[0]),
        }
        aligner.observe(info)


def _lines(rng: np.random.Generator, count: int) -> np.ndarray:
    return rng.uniform(-6000, 6000, size=(count, 4))


def test_one_noise_free_episode_gives_the_optimum_and_the_precision_of_a_coupled_table(monkeypatch: Any) -> None:
    import fibercouple.aligners.model as model

    precision = two_mirror_precision(-0.9)
    optimum = np.array([0.8, -0.6, 1.1, 0.4])
    lines = _lines(np.random.default_rng(1), 12)
    aligner = _aligner("aligner.in_motion_weight=1")
    _episode(aligner, optimum, precision, lines, noise=0.0, seed=0)
    # With the priors that make the first moves well posed, close: a log-power loss at the optimum below 0.005.
    error = aligner.optimum - optimum
    assert float(np.sqrt(error @ precision @ error)) < 0.1 and np.all(np.abs(aligner.h_fit - precision) < 0.05)
    # The priors vanishing, the fit is the truth: the model is exact for a Gaussian.
    for name in ("H_DIAGONAL_SD", "H_COUPLING_SD", "H_CROSS_PLANE_SD", "MIN_PROBE_SIGMA"):
        monkeypatch.setattr(model, name, 1e4)
    exact = _aligner("aligner.in_motion_weight=1")
    _episode(exact, optimum, precision, lines, noise=0.0, seed=0)
    np.testing.assert_allclose(exact.h_fit, precision, atol=1e-6)
    np.testing.assert_allclose(exact.optimum, optimum, atol=1e-6)
    assert np.exp(exact.model_peak) == pytest.approx(PEAK, rel=1e-6)


@pytest.mark.parametrize("rho", [-0.9, -0.6, 0.0, 0.6, 0.9])
def test_under_one_per_cent_meter_noise_one_episode_puts_the_optimum_within_a_few_per_cent_of_the_peak(
    rho: float,
) -> None:
    precision = two_mirror_precision(rho)
    rng = np.random.default_rng(int(10 * (rho + 1)))
    errors, h_errors = [], []
    for case in range(12):  # 12 tables and 12 episodes of 16 random moves each
        optimum = rng.uniform(-1.2, 1.2, 4)
        aligner = _aligner()
        _episode(aligner, optimum, precision, _lines(rng, 16), noise=0.01, seed=case)
        error = aligner.optimum - optimum
        errors.append(float(np.sqrt(error @ precision @ error)))
        h_errors.append(float(np.max(np.abs(aligner.h_fit - precision))))
    # In the metric of H a distance d costs d²/2 of log P: 0.15 is 1.1 % of the peak, 0.45 is 10 %; a fit that
    # missed the coupling or the optimum would be off by the optimum's own distance, about 1.
    assert np.median(errors) < 0.15 and max(errors) < 0.45, errors
    assert np.median(h_errors) < 0.1 and max(h_errors) < 0.4, h_errors


def test_the_first_move_from_a_cold_start_moves_every_axis_not_one_at_full_stroke() -> None:
    aligner = _aligner()
    aligner.begin_episode({"positions_steps": REFERENCE.copy(), "power": 0.4, "goal": 0.9})
    steps = aligner.propose_steps()
    assert np.all(np.abs(steps) > 1000)  # a diagonal: each axis takes part


def test_a_forced_plus_minus_cycle_is_noted_and_broken() -> None:
    aligner = _aligner()
    counters = REFERENCE.copy()
    aligner.begin_episode({"positions_steps": counters.copy(), "power": 0.5, "goal": 0.9})
    move = np.array([3000.0, -2000.0, 1000.0, 500.0])
    for k in range(3):  # +, −, +: the same move undone and done again, the power never better
        step = move if k % 2 == 0 else -move
        counters = counters + step
        info = {
            "positions_steps": counters.copy(),
            "in_motion_power": np.full(10, 0.5),
            "in_motion_times_s": np.linspace(0.0, 1.0, 10),
            "sent_steps": step,
            "power": 0.5,
        }
        aligner.observe(info)
    assert aligner.dithers and aligner.dithers[0][:2] == (1, 3)
    notes = aligner.take_notes()
    assert len(notes) == 1 and "moves 1–3 undo each other" in notes[0] and "period 2" in notes[0]
    assert aligner.take_notes() == []  # taken once
    assert aligner.valley_probe
    following = aligner.propose_steps()
    # Not the next ± of the cycle: the move after a dither probes along the valley instead.
    cosine = following @ -move / (np.linalg.norm(following) * np.linalg.norm(move))
    assert cosine < 0.9 and not aligner.valley_probe


def test_the_dithers_and_the_curvatures_uncertainty_round_trip_through_the_state() -> None:
    aligner = _aligner()
    _episode(
        aligner,
        np.array([0.5, 0.2, -0.3, 0.1]),
        two_mirror_precision(-0.6),
        _lines(np.random.default_rng(2), 4),
        0.0,
        0,
    )
    aligner.dithers.append((2, 4, 0.7))
    again = _aligner()
    again.load_state_dict(aligner.state_dict())
    assert again.dithers == aligner.dithers
    np.testing.assert_array_equal(again.h_var, aligner.h_var)
    np.testing.assert_array_equal(again.propose_steps(), aligner.propose_steps())


def test_a_dither_is_a_move_undone_or_three_that_sum_to_nothing() -> None:
    from fibercouple.aligners.quadratic_fit import dither_period

    e = np.eye(4)
    assert dither_period([e[0], -e[0], e[0]]) == 2  # each undoes the one before, twice in a row
    assert dither_period([e[0], -e[0], e[1]]) == 0  # once is not a dither
    b, c = -0.5 * e[0] + 0.866 * e[1], -0.5 * e[0] - 0.866 * e[1]
    assert dither_period([e[0], b, c]) == 3  # round a triangle, back where it started
    assert dither_period([e[0], e[1], e[2]]) == 0  # three ways out
    assert dither_period([e[0], 0 * e[0], -e[0]]) == 0  # a move of nothing is no dither
    assert dither_period([e[0], -e[0]]) == 0  # two moves are not yet a cycle of three
