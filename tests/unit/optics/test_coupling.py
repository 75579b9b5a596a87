from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fibercouple.optics import GaussianCoupling, shifted_offsets, two_mirror_precision
from fibercouple.optics import paper_data as paper

MU = np.array(paper.CENTRE_STEPS)
SIGMA = np.array(paper.WIDTH_STEPS)


@pytest.fixture
def testbed() -> GaussianCoupling:
    return GaussianCoupling(0.92, MU, SIGMA)


def test_peak_is_the_amplitude(testbed: GaussianCoupling) -> None:
    assert testbed.efficiency(MU) == pytest.approx(0.92, abs=1e-15)


def test_matches_the_papers_formula(testbed: GaussianCoupling) -> None:
    # Appendix C: 0.92·exp(−½ Σ((x_i − μ_i)/σ_i)²), evaluated by hand at one point.
    x = np.array([5470785 + 11994, 5573194 - 2 * 19145, 5461786 + 0.5 * 12769, 5178016])
    expected = 0.92 * math.exp(-0.5 * (1.0 + 4.0 + 0.25 + 0.0))
    assert testbed.efficiency(x) == pytest.approx(expected, rel=1e-12)


@given(st.lists(st.floats(-4, 4), min_size=4, max_size=4))
def test_separable_model_is_a_product_of_four_gaussians(z: list[float]) -> None:
    model = GaussianCoupling(0.92, MU, SIGMA)
    x = MU + np.array(z) * SIGMA
    product = 0.92 * np.prod([math.exp(-0.5 * zi * zi) for zi in z])
    assert model.efficiency(x) == pytest.approx(product, rel=1e-9, abs=1e-300)


def test_vectorised_over_leading_dimensions(testbed: GaussianCoupling) -> None:
    x = MU + np.random.default_rng(0).normal(size=(3, 5, 4)) * SIGMA
    out = testbed.efficiency(x)
    assert out.shape == (3, 5)
    assert out[2, 4] == pytest.approx(testbed.efficiency(x[2, 4]))


def test_offset_moves_the_optimum(testbed: GaussianCoupling) -> None:
    offset = np.array([SIGMA[0], 0, 0, 0])
    assert testbed.efficiency(MU + offset, offset) == pytest.approx(0.92)
    assert testbed.efficiency(MU, offset) == pytest.approx(0.92 * math.exp(-0.5))


def test_coupled_axes_hide_from_one_dimensional_scans() -> None:
    lam = two_mirror_precision(0.8)
    assert np.allclose(np.diag(lam), 1.0)
    coupled = GaussianCoupling(0.92, MU, SIGMA, precision=lam)
    # A 1-D scan through the optimum shows exactly the width σ, as in the separable model ...
    for axis in range(4):
        x = MU.copy()
        x[axis] += SIGMA[axis]
        assert coupled.efficiency(x) == pytest.approx(0.92 * math.exp(-0.5))
    # ... but a tilt of mirror 1 is best compensated by moving mirror 2 the same way, not by staying put.
    scan = MU + np.outer(np.linspace(-2, 2, 401), [0, 0, 1, 0]) * SIGMA
    scan[:, 0] += SIGMA[0]
    best = np.linspace(-2, 2, 401)[np.argmax(coupled.efficiency(scan))]
    assert best > 0.5
    assert coupled.efficiency(scan).max() > coupled.efficiency(scan[200])


def test_identity_precision_is_the_papers_model(testbed: GaussianCoupling) -> None:
    same = GaussianCoupling(0.92, MU, SIGMA, precision=np.eye(4))
    x = MU + np.random.default_rng(1).normal(size=(10, 4)) * SIGMA
    assert np.allclose(same.efficiency(x), testbed.efficiency(x))


@pytest.mark.parametrize(
    ("precision", "message"),
    [
        (np.eye(3), "shape"),
        (np.array([[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "symmetric"),
        (2 * np.eye(4), "diagonal"),
        (np.array([[1, 1.5, 0, 0], [1.5, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "positive definite"),
    ],
)
def test_invalid_precision_is_refused(precision: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        GaussianCoupling(0.92, MU, SIGMA, precision=precision)


def test_invalid_model_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="amplitude"):
        GaussianCoupling(1.2, MU, SIGMA)
    with pytest.raises(ValueError, match="width"):
        GaussianCoupling(0.9, MU, -SIGMA)
    with pytest.raises(ValueError, match="axes"):
        GaussianCoupling(0.9, MU, SIGMA[:3])


@pytest.mark.parametrize("k", range(5))
def test_shifted_means_move_k_axes_by_one_sigma(k: int) -> None:
    offset = shifted_offsets(SIGMA, k, np.random.default_rng(k))
    assert np.count_nonzero(offset) == k
    assert np.allclose(np.abs(offset[offset != 0]), SIGMA[offset != 0])
    with pytest.raises(ValueError, match="k=5"):
        shifted_offsets(SIGMA, 5, np.random.default_rng(0))
