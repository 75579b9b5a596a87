"""The curvature of the peak from the probes: exact on a Gaussian, refused where there is no peak."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fibercouple.commission.curvature import CurvatureError, fit_curvature, probe_points
from fibercouple.optics.coupling import GaussianCoupling


def test_the_probes_cover_every_axis_and_pair_and_return_to_the_centre() -> None:
    points = probe_points(4, 0.5)
    assert len(points) == 1 + 8 + 24 + 2
    assert np.count_nonzero(np.all(points == 0, axis=1)) == 3  # first, middle and last
    assert np.allclose(np.linalg.norm(points, axis=1)[np.any(points != 0, axis=1)], 0.5)


@settings(max_examples=30, deadline=None)
@given(
    rho=st.floats(-0.9, 0.9),
    width_scale=st.lists(st.floats(0.7, 1.4), min_size=4, max_size=4),
    offset=st.lists(st.floats(-0.3, 0.3), min_size=4, max_size=4),
    amplitude=st.floats(0.5, 0.95),
)
def test_a_gaussian_peak_gives_back_its_widths_coupling_optimum_and_amplitude(
    rho: float, width_scale: list[float], offset: list[float], amplitude: float
) -> None:
    true_widths = np.array([12000.0, 19000.0, 12800.0, 17900.0])
    precision = np.eye(4)
    precision[0, 2] = precision[2, 0] = precision[1, 3] = precision[3, 1] = rho
    centre = np.array([5.47e6, 5.57e6, 5.46e6, 5.18e6])
    coupling = GaussianCoupling(amplitude=amplitude, centre_steps=centre, width_steps=true_widths, precision=precision)
    scanned = true_widths * np.asarray(width_scale)  # the probes' σ units need not be the true widths
    start = centre + np.asarray(offset) * true_widths
    points = probe_points(4)
    targets = start + points * scanned
    eta = np.array([coupling.efficiency(x) for x in targets])
    fit = fit_curvature((targets - start) / scanned, eta)
    assert fit.peak == pytest.approx(amplitude, rel=1e-9)
    assert np.allclose(fit.precision, precision, atol=1e-9)
    assert np.allclose(fit.widths_steps(scanned), true_widths, rtol=1e-9)
    assert np.allclose(start + fit.optimum_sigma * scanned, centre, atol=1e-3)


def test_a_dark_probe_or_a_valley_is_refused() -> None:
    points = probe_points(2)
    with pytest.raises(CurvatureError, match="no light"):
        fit_curvature(points, np.r_[np.ones(len(points) - 1), 0.0])
    valley = np.exp(0.5 * (points**2).sum(axis=1))  # a minimum, not a peak
    with pytest.raises(CurvatureError, match="not positive definite"):
        fit_curvature(points, valley)


def test_the_coupling_comes_with_standard_errors_that_cover_the_truth_and_shrink_with_less_noise() -> None:
    from fibercouple.optics.correlation import correlation_of

    precision = np.eye(4)
    precision[0, 2] = precision[2, 0] = precision[1, 3] = precision[3, 1] = -0.6
    points = probe_points(4)
    clean = 0.92 * np.exp(-0.5 * np.einsum("ij,jk,ik->i", points, precision, points))
    spreads = []
    for noise in (0.003, 0.0003):
        rng = np.random.default_rng(5)
        fit = fit_curvature(points, clean * (1 + noise * rng.normal(size=len(points))))
        assert fit.precision_sd is not None and fit.correlation_sd is not None
        error = np.abs(correlation_of(fit.precision) - correlation_of(precision))
        assert np.all(error <= 4 * fit.correlation_sd + 1e-12)  # the truth within four standard errors
        spreads.append(float(fit.correlation_sd[0, 2]))
    assert spreads[1] < spreads[0] / 5  # ten times less noise, ten times smaller errors (roughly)
    exact = fit_curvature(points, clean)
    assert exact.correlation_sd is not None and np.nanmax(exact.correlation_sd) < 1e-8


def test_a_valley_flatter_than_the_noise_is_taken_at_its_standard_error_and_the_stiff_direction_kept() -> None:
    # Two lenses that undo each other's shift (a cavity's): along their sum the peak is all but flat.
    curvature = np.array([[1.0, -0.999], [-0.999, 1.0]])  # eigenvalues 1.999 (across) and 0.001 (along)
    points = probe_points(2)
    clean = 0.95 * np.exp(-0.5 * np.einsum("ij,jk,ik->i", points, curvature, points))
    across, along = np.array([1.0, -1.0]) / np.sqrt(2), np.array([1.0, 1.0]) / np.sqrt(2)
    unresolved = 0
    for seed in range(40):
        noisy = clean * (1 + 0.005 * np.random.default_rng(seed).normal(size=len(points)))
        fit = fit_curvature(points, noisy)  # never refused: the valley is within the noise, not a minimum
        assert np.all(np.linalg.eigvalsh(fit.curvature) > 0)
        assert across @ fit.curvature @ across == pytest.approx(1.999, rel=0.1)
        assert along @ fit.curvature @ along < 0.1
        unresolved += fit.unresolved
    assert unresolved > 0  # some of the fits put the valley's curvature below zero, and were resolved
