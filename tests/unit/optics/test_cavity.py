"""The cavity's eigenmode and the decomposition of a beam into its modes, against closed forms; its scanned trace."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fibercouple.optics.cavity import (
    BeamAtWaist,
    Cavity,
    CavityCoupling,
    CavityOptics,
    hermite_gauss,
    matching_from_trace,
    mode_amplitudes,
    mode_powers,
    reduce_trace,
    scan_trace,
)

ROOT = Path(__file__).resolve().parents[3]
#: A near-symmetric cavity, non-degenerate in its low orders: 20 cm, mirrors of 50 cm and 1 m.
CAVITY = Cavity(length_m=0.2, r1_m=0.5, r2_m=1.0, finesse=300.0)


def test_the_eigenmode_of_a_symmetric_cavity_is_the_textbook_one() -> None:
    length, radius = 0.1, 0.25
    cavity = Cavity(length, radius, radius, 100.0)
    g = 1 - length / radius
    # Symmetric: w0² = (λ/2π)·√(L(2R − L)), the waist in the middle, Δ = arccos(g)/π.
    assert cavity.waist_m**2 == pytest.approx(1064e-9 / (2 * math.pi) * math.sqrt(length * (2 * radius - length)))
    assert cavity.waist_from_mirror1_m == pytest.approx(length / 2)
    assert cavity.mode_spacing_fsr == pytest.approx(math.acos(g) / math.pi)
    assert Cavity(0.1, math.inf, 0.5, 100.0).waist_from_mirror1_m == pytest.approx(0.0)  # a flat mirror holds the waist


@pytest.mark.parametrize(("r1", "r2"), [(0.1, 0.1), (0.05, 1.0), (math.inf, math.inf)])
def test_an_unstable_cavity_is_refused_with_its_g_product(r1: float, r2: float) -> None:
    with pytest.raises(ValueError, match=r"g1·g2 = .*outside \(0, 1\): it is not stable"):
        Cavity(0.2, r1, r2, 100.0)


def test_the_hermite_gauss_functions_are_orthonormal() -> None:
    x = np.linspace(-5e-3, 5e-3, 8001)
    modes = hermite_gauss(12, x, 4e-4)
    gram = modes @ modes.T * (x[1] - x[0])
    assert np.allclose(gram, np.eye(13), atol=1e-9)


def _shares(beam: BeamAtWaist, order_max: int = 20) -> np.ndarray:
    return np.abs(mode_amplitudes(CAVITY, beam, order_max)) ** 2


def test_a_displacement_or_a_tilt_alone_puts_a_poisson_share_into_each_order() -> None:
    w0 = CAVITY.waist_m
    orders = np.arange(21)
    for xi, beam in (
        (0.3**2, BeamAtWaist(w0, offset_m=0.3 * w0)),
        (0.5, BeamAtWaist(w0, tilt_rad=math.sqrt(0.5) * 1064e-9 / (math.pi * w0))),
    ):
        poisson = np.exp(-xi) * xi**orders / np.array([math.factorial(n) for n in orders])
        assert np.allclose(_shares(beam), poisson, atol=1e-9)


def test_a_waist_mismatch_feeds_the_even_orders_and_conserves_the_power() -> None:
    w0 = CAVITY.waist_m
    for s in (0.7, 1.3, 2.0):
        shares = _shares(BeamAtWaist(s * w0), order_max=40)
        assert shares[0] == pytest.approx(2 * s / (1 + s**2), abs=1e-9)
        assert np.all(shares[1::2] < 1e-12) and shares[2] > 0  # the bullseye: HG2, never HG1
        assert shares.sum() == pytest.approx(1.0, abs=1e-6)
    z = 0.8 * CAVITY.rayleigh_m  # the right size, its waist 0.8 z_R past the plane
    assert _shares(BeamAtWaist(w0, waist_after_m=z))[0] == pytest.approx(
        1 / math.sqrt(1 + (z / (2 * CAVITY.rayleigh_m)) ** 2), abs=1e-9
    )


def test_the_trace_peaks_at_the_gouy_offsets_with_the_decomposition_heights() -> None:
    w0 = CAVITY.waist_m
    powers = mode_powers(CAVITY, BeamAtWaist(0.85 * w0, offset_m=0.25 * w0), BeamAtWaist(w0, tilt_rad=2e-5))
    detuning, signal = scan_trace(powers, CAVITY.mode_spacing_fsr, CAVITY.finesse, samples=8192)
    spacing = CAVITY.mode_spacing_fsr
    orders = np.add.outer(np.arange(7), np.arange(7))
    for order in range(4):
        at = ((order * spacing - detuning[0]) % 1.0) + detuning[0]
        k = int(np.argmin(np.abs(detuning - at)))
        assert signal[k] == pytest.approx(powers[orders == order].sum(), abs=0.01)
    share = matching_from_trace(detuning, signal, CAVITY.finesse)
    assert share == pytest.approx(powers[0, 0] / powers.sum(), abs=0.01)
    noisy = scan_trace(powers, spacing, CAVITY.finesse, samples=8192, noise=0.002, rng=np.random.default_rng(0))
    assert matching_from_trace(*noisy, CAVITY.finesse) == pytest.approx(share, abs=0.02)
    dark = scan_trace(np.zeros((3, 3)), spacing, CAVITY.finesse)
    assert matching_from_trace(*dark, CAVITY.finesse) == 0.0


def _coupling() -> CavityCoupling:
    return CavityCoupling(1.0, np.full(6, 5e6), CavityOptics(CAVITY), 5e-6, np.full(4, 50e-9))


def test_the_six_axes_are_matched_at_their_centres_and_the_closed_form_is_the_decomposition() -> None:
    coupling = _coupling()
    assert coupling.n_axes == 6 and coupling.efficiency(np.full(6, 5e6)) == pytest.approx(1.0, abs=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(5):
        positions = 5e6 + rng.normal(0, 0.1, 6) * coupling.width_steps  # 0.1 σ: the valleys are narrow across
        powers = coupling.powers(positions, order_max=24)
        assert coupling.efficiency(positions) == pytest.approx(powers[0, 0], abs=1e-9)
        assert powers.sum() == pytest.approx(1.0, abs=1e-4)  # the modes kept hold the beam
    batch = 5e6 + rng.normal(0, 1, (3, 7, 6)) * coupling.width_steps
    assert coupling.efficiency(batch).shape == (3, 7)


def test_a_mirror_tilt_alone_is_a_gaussian_of_its_width_and_the_two_mirrors_walk_the_beam() -> None:
    coupling = _coupling()
    width = coupling.width_steps
    for axis in range(2, 6):  # a tilt moves and turns the beam: HG00's share is exactly a Gaussian of it
        probe = np.full(6, 5e6)
        probe[axis] += width[axis]
        assert coupling.efficiency(probe) == pytest.approx(math.exp(-0.5), rel=1e-6)
    eq = coupling.equivalent_gaussian()
    correlation = eq.correlation
    # m1x and m2x turn the beam the same way: their valley is where one undoes the other's offset at the waist.
    assert correlation[2, 4] < -0.9 and correlation[3, 5] < -0.9 and abs(correlation[2, 3]) < 1e-6
    assert correlation[0, 1] > 0.9  # the two lenses trade one waist position for another
    assert np.allclose(eq.width_steps, width, rtol=1e-3)


def test_the_cavity_example_loads_its_widths_are_the_optics_and_align_couples_it(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app
    from fibercouple.config import load_config

    example = ROOT / "examples" / "testbed-cavity.toml"
    cfg = load_config(example)
    assert np.allclose(cfg.testbed.width_steps, cfg.testbed.coupling().width_steps, atol=1.0)
    runner = CliRunner()
    aligned = runner.invoke(app, ["align", "--config", str(example), "--from-reset", "--seed", "2"])
    assert aligned.exit_code == 0, aligned.output
    assert "coupled: P 0.9" in aligned.output and "lens1" in aligned.output
    shown = runner.invoke(app, ["testbed", "show", "--config", str(example), "--out", str(tmp_path / "l.png")])
    assert shown.exit_code == 0 and "the cavity's HG00: waist 277 µm" in shown.output


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["testbed.model='cavity'"], "it needs 6 axes"),
        (["testbed.cavity={length_mm=200}"], "set that too, or leave it out"),
        (["testbed.cavity={length_mm=200, r1_mm=50}"], r"g1·g2 = .*not stable"),
    ],
)
def test_a_cavity_setting_that_cannot_work_is_refused(sets: list[str], message: str) -> None:
    from fibercouple.config import load_config
    from fibercouple.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        load_config(None, sets)


def test_a_reduced_trace_reads_each_order_s_share_in_its_bin_whatever_the_detector_s_gain() -> None:
    powers = np.zeros((3, 3))
    powers[0, 0], powers[1, 0], powers[0, 2] = 0.6, 0.3, 0.1
    detuning, signal = scan_trace(powers, CAVITY.mode_spacing_fsr, CAVITY.finesse, samples=1024)
    bins = 64
    for gain in (1.0, 3.7):  # volts per unit of transmission: the reading does not care
        reduced = reduce_trace(detuning, gain * signal, bins, CAVITY.finesse, floor=0.01 * gain)
        assert reduced.shape == (bins,) and reduced.dtype == np.float32
        # HG00 resonates 0.05 FSR after the record's start, order 1 a mode spacing later, order 2 two.
        near = np.zeros(bins, dtype=bool)
        for order, share in ((0, 0.6), (1, 0.3), (2, 0.1)):
            at = int((0.05 + order * CAVITY.mode_spacing_fsr) * bins)
            assert reduced[at] == pytest.approx(share, abs=0.01)
            near[max(0, at - 1) : at + 2] = True
        assert reduced[~near].max() < 0.01  # the bins between hold only the peaks' tails
    assert not reduce_trace(detuning, np.zeros_like(signal), bins, CAVITY.finesse, floor=0.01).any()  # laser off


def test_a_bowed_ramp_moves_the_peaks_but_the_reading_within_its_tolerance_is_unchanged() -> None:
    from fibercouple.optics.cavity import bowed, transmission

    share = np.arange(1200) / 1200
    assert bowed(share, 0.0) == pytest.approx(share) and bowed(np.array([0.0, 1.0]), 0.2) == pytest.approx([0, 1])
    assert bowed(np.array([0.5]), 0.2)[0] == pytest.approx(0.55)  # the middle runs β/4 ahead
    powers = np.zeros((3, 3))
    powers[0, 0], powers[1, 0] = 0.7, 0.3
    straight = -0.05 + share
    for bow in (-0.1, 0.1):
        signal = transmission(powers, CAVITY.mode_spacing_fsr, CAVITY.finesse, -0.05 + bowed(share, bow))
        # HG00 appears 0.05·0.95·β FSR off where a straight ramp puts it: inside a tolerance of 0.01, not a linewidth.
        assert matching_from_trace(straight, signal, CAVITY.finesse, tolerance_fsr=0.01) == pytest.approx(0.7, abs=0.01)
        assert matching_from_trace(straight, signal, CAVITY.finesse) == 0.0


@pytest.mark.parametrize("samples", [1200, 4000, 10_000, 100_000])
def test_the_trace_s_reading_does_not_drift_with_the_record_s_length(samples: int) -> None:
    # A record of many samples per linewidth has more noise maxima on each peak: read naively (the highest sample,
    # a parabola through neighbours one sample apart), its peaks grow with the record and HG00's share falls.
    w0 = CAVITY.waist_m
    powers = mode_powers(CAVITY, BeamAtWaist(0.7 * w0, offset_m=0.5 * w0), BeamAtWaist(w0, tilt_rad=5e-5))
    truth = powers[0, 0] / powers.sum()
    spacing = CAVITY.mode_spacing_fsr
    readings = [
        matching_from_trace(
            *scan_trace(powers, spacing, CAVITY.finesse, samples=samples, noise=0.002, rng=np.random.default_rng(s)),
            CAVITY.finesse,
        )
        for s in range(5)
    ]
    clean = matching_from_trace(*scan_trace(powers, spacing, CAVITY.finesse, samples=1200), CAVITY.finesse)
    assert 0.2 < truth < 0.8
    assert float(np.median(readings)) == pytest.approx(clean, abs=0.015)


@pytest.mark.parametrize("half_window", [1, 3, 8])
def test_a_peak_s_vertex_is_fitted_exactly_on_a_parabola(half_window: int) -> None:
    from fibercouple.optics.cavity import _vertex_heights

    x = np.arange(40, dtype=np.float64)
    signal = 2.0 - 0.01 * (x - 20.3) ** 2
    assert _vertex_heights(signal, np.array([20]), half_window)[0] == pytest.approx(2.0, abs=1e-9)
    # A window at the record's edge, or with no downward curve, keeps the sample's own height.
    assert _vertex_heights(signal, np.array([0]), half_window)[0] == signal[0]
    assert _vertex_heights(np.ones(40), np.array([20]), half_window)[0] == pytest.approx(1.0)
