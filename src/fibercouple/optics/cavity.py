"""A two-mirror Fabry–Pérot cavity, a beam mode-matched into it, and its transmission as its length is scanned.

The cavity (length ``L``, mirror radii ``R1``, ``R2``; ``inf`` for a flat mirror) has the stability parameters
``gᵢ = 1 − L/Rᵢ`` and, for ``0 < g1·g2 < 1``, a Gaussian eigenmode of waist ``w0`` with

    w0⁴ = (λL/π)² · g1g2(1 − g1g2) / (g1 + g2 − 2g1g2)²,

its waist ``L·g2(1 − g1)/(g1 + g2 − 2g1g2)`` from mirror 1 (Siegman, *Lasers*, ch. 19). The transverse mode HGₘₙ
resonates ``(m + n)·Δ`` of a free spectral range away from HG00, with ``Δ = arccos(±√(g1g2))/π`` (+ for positive
g's): the round trip's Gouy phase.

An input beam, described at the plane of the eigenmode's waist in each transverse direction by its own waist, the
distance from that plane to its waist, a displacement ``a`` and a tilt ``θ``, is decomposed into the eigenmode's
Hermite–Gauss modes: the coefficient of HGₘₙ is the product of the 1-D overlaps in x and in y, computed on a grid. In
closed form (the tests check them): a displacement alone puts a Poisson share ``e^{−ξ} ξⁿ/n!`` with ``ξ = a²/w0²``
into order n, a tilt alone the same with ``ξ = (π w0 θ/λ)²``, a waist of ``s·w0`` at the plane ``2s/(1 + s²)`` into
HG0 in each direction (and only even orders), and a waist of the right size ``z`` away from the plane
``1/√(1 + (z/2z_R)²)`` in each direction. The mode-matching efficiency is the HG00 share.

The scanned transmission (:func:`scan_trace`) is the sum over the modes of their share times the Airy function of the
finesse centred on their resonance, sampled over one free spectral range; :func:`matching_from_trace` finds its peaks
(``scipy.signal.find_peaks``) and returns the HG00 peak's height over the sum of all peaks', as a lab reads it off an
oscilloscope.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import find_peaks

#: Grid points of a 1-D overlap integral (the grid spans ten widths of the wider beam on either side).
GRID_POINTS = 4096
#: Where a scan starts, in free spectral ranges before HG00's resonance: HG00's peak lies inside the trace.
SCAN_START_FSR = -0.05


@dataclass(frozen=True)
class Cavity:
    """A two-mirror cavity: ``length_m``, the mirrors' radii of curvature (``inf`` = flat), its finesse.

    :raises ValueError: the cavity is not stable (no Gaussian eigenmode), or a setting is out of range.
    """

    length_m: float
    r1_m: float
    r2_m: float
    finesse: float
    wavelength_m: float = 1064e-9

    def __post_init__(self) -> None:
        if not (math.isfinite(self.length_m) and self.length_m > 0):
            raise ValueError(f"cavity length {self.length_m} m: expected a length above zero")
        if not (math.isfinite(self.finesse) and self.finesse > 1):
            raise ValueError(f"cavity finesse {self.finesse}: expected a finesse above 1")
        product = self.g1 * self.g2
        if not 0 < product < 1:
            raise ValueError(
                f"a cavity of length {self.length_m} m with mirror radii {self.r1_m} m and {self.r2_m} m has "
                f"g1·g2 = {product:.4g}, outside (0, 1): it is not stable and has no Gaussian mode"
            )

    @property
    def g1(self) -> float:
        """1 − L/R1."""
        return 1.0 - self.length_m / self.r1_m

    @property
    def g2(self) -> float:
        """1 − L/R2."""
        return 1.0 - self.length_m / self.r2_m

    @property
    def waist_m(self) -> float:
        """The eigenmode's waist radius w0 (m)."""
        g1, g2 = self.g1, self.g2
        scale = self.wavelength_m * self.length_m / math.pi
        return float((scale**2 * g1 * g2 * (1 - g1 * g2) / (g1 + g2 - 2 * g1 * g2) ** 2) ** 0.25)

    @property
    def waist_from_mirror1_m(self) -> float:
        """Where the eigenmode's waist lies, from mirror 1 towards mirror 2 (m)."""
        g1, g2 = self.g1, self.g2
        return float(self.length_m * g2 * (1 - g1) / (g1 + g2 - 2 * g1 * g2))

    @property
    def rayleigh_m(self) -> float:
        """The eigenmode's Rayleigh range (m)."""
        return math.pi * self.waist_m**2 / self.wavelength_m

    @property
    def mode_spacing_fsr(self) -> float:
        """Δ: how far one transverse order resonates from the next, in free spectral ranges."""
        root = math.sqrt(self.g1 * self.g2)
        return math.acos(root if self.g1 > 0 else -root) / math.pi


@dataclass(frozen=True)
class BeamAtWaist:
    """The input beam in one transverse direction, at the plane of the cavity mode's waist.

    :param waist_m: its own waist radius (m).
    :param waist_after_m: how far past the plane its waist lies (m; negative: before it).
    :param offset_m: its displacement from the cavity's axis (m).
    :param tilt_rad: its angle to the cavity's axis (rad).
    """

    waist_m: float
    waist_after_m: float = 0.0
    offset_m: float = 0.0
    tilt_rad: float = 0.0


def hermite_gauss(order_max: int, x_m: NDArray[np.float64], waist_m: float) -> NDArray[np.float64]:
    """The normalised 1-D Hermite–Gauss functions of orders 0 … ``order_max`` at their waist, on ``x_m`` (rows).

    By the recurrence of the Hermite functions, so that high orders neither overflow nor lose precision.
    """
    xi = np.sqrt(2.0) * np.asarray(x_m, dtype=np.float64) / waist_m
    out = np.empty((order_max + 1, len(xi)))
    out[0] = (2.0 / math.pi) ** 0.25 / math.sqrt(waist_m) * np.exp(-(xi**2) / 2)
    if order_max >= 1:
        out[1] = np.sqrt(2.0) * xi * out[0]
    for n in range(1, order_max):
        out[n + 1] = (np.sqrt(2.0) * xi * out[n] - np.sqrt(n) * out[n - 1]) / np.sqrt(n + 1)
    return out


def mode_amplitudes(
    cavity: Cavity, beam: BeamAtWaist, order_max: int, grid_points: int = GRID_POINTS
) -> NDArray[np.complex128]:
    """The overlaps of the 1-D input beam with the cavity's HG modes of orders 0 … ``order_max`` (complex)."""
    k = 2 * math.pi / cavity.wavelength_m
    rayleigh = math.pi * beam.waist_m**2 / cavity.wavelength_m
    q = complex(-beam.waist_after_m, rayleigh)  # at the plane: its waist lies waist_after_m downstream
    width_here = beam.waist_m * math.sqrt(1 + (beam.waist_after_m / rayleigh) ** 2)
    half = 10 * max(cavity.waist_m, width_here) + abs(beam.offset_m)
    x = np.linspace(-half, half, grid_points)
    dx = x[1] - x[0]
    field = np.exp(-1j * k * (x - beam.offset_m) ** 2 / (2 * q) + 1j * k * beam.tilt_rad * x)
    field /= np.sqrt(np.sum(np.abs(field) ** 2) * dx)
    modes = hermite_gauss(order_max, x, cavity.waist_m)
    return np.asarray(modes @ field * dx, dtype=np.complex128)


def mode_powers(cavity: Cavity, beam_x: BeamAtWaist, beam_y: BeamAtWaist, order_max: int = 6) -> NDArray[np.float64]:
    """The share of the input power in each HGₘₙ (rows m in x, columns n in y), orders up to ``order_max`` each."""
    cx = mode_amplitudes(cavity, beam_x, order_max)
    cy = mode_amplitudes(cavity, beam_y, order_max)
    return np.asarray(np.outer(np.abs(cx) ** 2, np.abs(cy) ** 2), dtype=np.float64)


def scan_trace(
    powers: NDArray[np.float64],
    mode_spacing_fsr: float,
    finesse: float,
    samples: int = 1024,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The transmission over one free spectral range: (detuning in FSR from HG00's resonance, signal).

    Each mode adds its share times the Airy function ``1/(1 + (2F/π)² sin²(πδ))`` at its detuning δ, so a mode alone
    peaks at its share. ``noise`` is the detector's σ, in units of the full-transmission signal.
    """
    detuning = SCAN_START_FSR + np.arange(samples) / samples
    coefficient = (2 * finesse / math.pi) ** 2
    orders = np.add.outer(np.arange(powers.shape[0]), np.arange(powers.shape[1]))
    signal = np.zeros(samples)
    for order in range(int(orders.max()) + 1):
        share = float(powers[orders == order].sum())
        if share > 0:
            signal += share / (1 + coefficient * np.sin(math.pi * (detuning - order * mode_spacing_fsr)) ** 2)
    if noise > 0:
        generator = rng if rng is not None else np.random.default_rng()
        signal = signal + generator.normal(0.0, noise, samples)
    return detuning, signal


def matching_from_trace(
    detuning_fsr: NDArray[np.float64], signal: NDArray[np.float64], finesse: float, floor: float = 0.01
) -> float:
    """The HG00 share read off a scan: the height of the peak at zero detuning over the sum of all peaks' heights.

    :param floor: peaks lower or less prominent than this (in units of the full-transmission signal) are noise, not
        modes: set it to about five times the detector's σ.
    :returns: 0 when no peak lies within a linewidth of HG00's resonance.
    """
    linewidth = 1.0 / finesse
    spacing = max(1, int(0.5 * linewidth / (detuning_fsr[1] - detuning_fsr[0])))
    peaks, found = find_peaks(signal, height=floor, prominence=floor, distance=spacing)
    if len(peaks) == 0:
        return 0.0
    heights = found["peak_heights"]
    at_zero = np.abs(detuning_fsr[peaks]) <= linewidth
    return float(heights[at_zero].sum() / heights.sum()) if at_zero.any() else 0.0
