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
from numpy.typing import ArrayLike, NDArray
from scipy.signal import find_peaks

from fibercouple.optics.correlation import EquivalentGaussian, curvature_gaussian

#: Grid points of a 1-D overlap integral (the grid spans ten widths of the wider beam on either side).
GRID_POINTS = 2048
#: Where a scan starts, in free spectral ranges before HG00's resonance: HG00's peak lies inside the trace.
SCAN_START_FSR = -0.05
#: The transverse orders a trace keeps in each direction: a start at a few per cent matching still has 99.9 % of its
#: power below them, so that the trace's peaks hold the beam.
TRACE_ORDER_MAX = 12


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
    # A sum of products, not a matrix product: BLAS's threads would spin against a busy machine's other work.
    return np.asarray((modes * field).sum(axis=1) * dx, dtype=np.complex128)


def mode_powers(cavity: Cavity, beam_x: BeamAtWaist, beam_y: BeamAtWaist, order_max: int = 6) -> NDArray[np.float64]:
    """The share of the input power in each HGₘₙ (rows m in x, columns n in y), orders up to ``order_max`` each."""
    cx = mode_amplitudes(cavity, beam_x, order_max)
    cy = mode_amplitudes(cavity, beam_y, order_max)
    return np.asarray(np.outer(np.abs(cx) ** 2, np.abs(cy) ** 2), dtype=np.float64)


def transmission(
    powers: NDArray[np.float64], mode_spacing_fsr: float, finesse: float, detuning_fsr: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The transmitted signal at each detuning from HG00's resonance (FSR), in units of the full transmission.

    Each mode adds its share times the Airy function ``1/(1 + (2F/π)² sin²(πδ))`` at its detuning δ, so a mode alone
    peaks at its share.
    """
    detuning = np.asarray(detuning_fsr, dtype=np.float64)
    coefficient = (2 * finesse / math.pi) ** 2
    orders = np.add.outer(np.arange(powers.shape[0]), np.arange(powers.shape[1]))
    signal = np.zeros(detuning.shape)
    for order in range(int(orders.max()) + 1):
        share = float(powers[orders == order].sum())
        if share > 0:
            signal += share / (1 + coefficient * np.sin(math.pi * (detuning - order * mode_spacing_fsr)) ** 2)
    return signal


def bowed(share_of_record: NDArray[np.float64], nonlinearity: float) -> NDArray[np.float64]:
    """Where a ramp of bow β has the cavity at each share u of the record: ``u + β·u·(1 − u)`` (FSR from its start).

    A piezo's ramp is not straight: its middle runs ahead of (β > 0) or behind a line through its ends, so the
    modes' peaks sit where a straight ramp would not put them, by up to β/4 of a free spectral range.
    """
    u = np.asarray(share_of_record, dtype=np.float64)
    return np.asarray(u + nonlinearity * u * (1 - u), dtype=np.float64)


def scan_trace(
    powers: NDArray[np.float64],
    mode_spacing_fsr: float,
    finesse: float,
    samples: int = 1024,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The transmission over one free spectral range: (detuning in FSR from HG00's resonance, signal).

    ``noise`` is the detector's σ, in units of the full-transmission signal (see :func:`transmission`).
    """
    detuning = SCAN_START_FSR + np.arange(samples) / samples
    signal = transmission(powers, mode_spacing_fsr, finesse, detuning)
    if noise > 0:
        generator = rng if rng is not None else np.random.default_rng()
        signal = signal + generator.normal(0.0, noise, samples)
    return detuning, signal


def trace_peaks(
    detuning_fsr: NDArray[np.float64], signal: NDArray[np.float64], finesse: float, floor: float = 0.01
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The modes' peaks in a scan: their samples and heights (``scipy.signal.find_peaks``, heights refined).

    :param floor: peaks lower or less prominent than this (in the signal's unit) are noise, not modes: set it to
        about five times the detector's σ. Two peaks closer than half a linewidth are one.
    """
    linewidth = 1.0 / finesse
    per_linewidth = linewidth / (detuning_fsr[1] - detuning_fsr[0])
    spacing = max(1, int(0.5 * per_linewidth))
    # A long record has many samples per linewidth: their noise, not the modes, would make peaks on the wings.
    # The peaks are found on the trace averaged over a quarter linewidth (no averaging at a few samples per
    # linewidth), and each vertex is fitted over its top quarter linewidth each side.
    half = int(0.125 * per_linewidth)
    smooth = signal if half < 1 else np.convolve(signal, np.full(2 * half + 1, 1.0 / (2 * half + 1)), mode="same")
    peaks, _ = find_peaks(smooth, height=floor, prominence=floor, distance=spacing)
    return peaks, _vertex_heights(signal, peaks, half_window=max(1, int(0.25 * per_linewidth)))


def matching_from_trace(
    detuning_fsr: NDArray[np.float64],
    signal: NDArray[np.float64],
    finesse: float,
    floor: float = 0.01,
    tolerance_fsr: float | None = None,
) -> float:
    """The HG00 share read off a scan: the height of the peak at zero detuning over the sum of all peaks' heights.

    :param floor: see :func:`trace_peaks`.
    :param tolerance_fsr: how far from zero detuning HG00's peak may lie (a ramp's jitter); none: one linewidth.
    :returns: 0 when no peak lies within the tolerance of HG00's resonance.
    """
    tolerance = 1.0 / finesse if tolerance_fsr is None else tolerance_fsr
    peaks, heights = trace_peaks(detuning_fsr, signal, finesse, floor)
    if len(peaks) == 0:
        return 0.0
    near = np.abs(detuning_fsr[peaks])
    if near.min() > tolerance:
        return 0.0
    # The one peak nearest zero is HG00 (a higher order lies a mode spacing away, farther than any tolerance).
    return float(heights[int(np.argmin(near))] / heights.sum())


def _vertex_heights(signal: NDArray[np.float64], peaks: NDArray[np.intp], half_window: int = 1) -> NDArray[np.float64]:
    """Each peak's height: the vertex of the parabola fitted to its ``half_window`` samples each side and itself.

    A trace of a few samples per linewidth misses the top of most peaks by up to several per cent, each by its own
    share; the parabola's vertex is within a fraction of that. With one neighbour each side the parabola goes through
    the three samples. A long record has many samples per linewidth: neighbours one sample apart differ by their
    noise more than by the peak's curve, and the vertex of their parabola reads the noise (HG00's share then falls as
    the record grows: ``tests/unit/optics/test_cavity.py``); a least-squares fit over the peak's top averages it out.
    A vertex outside the window, or a window without a downward curve, is the sample's own height.
    """
    heights = np.array(signal[peaks], dtype=np.float64)
    offsets = np.arange(-half_window, half_window + 1, dtype=np.float64)
    for i, peak in enumerate(peaks):
        if peak - half_window < 0 or peak + half_window >= len(signal):
            continue
        curvature, slope, top = np.polyfit(offsets, signal[peak - half_window : peak + half_window + 1], 2)
        if curvature < 0 and abs(slope / (2 * curvature)) <= half_window:
            heights[i] = top - slope**2 / (4 * curvature)
    return heights


@dataclass(frozen=True)
class CavityOptics:
    """The path into the cavity: two lenses on translation stages, then two steering mirrors, then the cavity.

    The input beam is the one the nominal optics match to the cavity's eigenmode exactly (the eigenmode propagated
    back through them), so the centre of every axis is the optimum and a move of a lens or a mirror is a mismatch.
    Distances are along the beam, in metres; the input mirror of the cavity is taken as thin (its lensing on
    transmission is left out).

    :param lens1_focal_m: the first lens' focal length; ``lens2_focal_m`` the second's.
    :param lens_gap_m: from lens 1 to lens 2 at their stages' centres.
    :param lens2_to_mirror1_m: from lens 2 (at its centre) to steering mirror 1.
    :param mirror_gap_m: from steering mirror 1 to mirror 2.
    :param mirror2_to_cavity_m: from steering mirror 2 to the cavity's input mirror.
    """

    cavity: Cavity
    lens1_focal_m: float = 0.1
    lens2_focal_m: float = 0.15
    lens_gap_m: float = 0.3
    lens2_to_mirror1_m: float = 0.15
    mirror_gap_m: float = 0.1
    mirror2_to_cavity_m: float = 0.2

    @property
    def mirror1_to_waist_m(self) -> float:
        """From steering mirror 1 to the plane of the eigenmode's waist."""
        return self.mirror_gap_m + self.mirror2_to_waist_m

    @property
    def mirror2_to_waist_m(self) -> float:
        """From steering mirror 2 to the plane of the eigenmode's waist."""
        return self.mirror2_to_cavity_m + self.cavity.waist_from_mirror1_m

    def input_q(self) -> complex:
        """The input beam's complex parameter just before lens 1: the eigenmode propagated back through the optics."""
        q = complex(0.0, self.cavity.rayleigh_m)  # at the eigenmode's waist
        q -= self.lens2_to_mirror1_m + self.mirror1_to_waist_m  # back to lens 2
        q = 1 / (1 / q + 1 / self.lens2_focal_m)  # through lens 2 backwards
        q -= self.lens_gap_m
        return 1 / (1 / q + 1 / self.lens1_focal_m)

    def q_at_waist(self, lens1_m: NDArray[np.float64], lens2_m: NDArray[np.float64]) -> NDArray[np.complex128]:
        """The beam's parameter at the eigenmode's waist plane with the lenses moved by ``lens1_m``, ``lens2_m``."""
        q: NDArray[np.complex128] = np.asarray(self.input_q() + lens1_m, dtype=np.complex128)  # to the moved lens 1
        q = np.asarray(1 / (1 / q - 1 / self.lens1_focal_m), dtype=np.complex128)
        q = np.asarray(q + self.lens_gap_m - lens1_m + lens2_m, dtype=np.complex128)
        q = np.asarray(1 / (1 / q - 1 / self.lens2_focal_m), dtype=np.complex128)
        return np.asarray(q + self.lens2_to_mirror1_m - lens2_m + self.mirror1_to_waist_m, dtype=np.complex128)


def fundamental_share(
    q: NDArray[np.complex128], offset_m: NDArray[np.float64], tilt_rad: NDArray[np.float64], cavity: Cavity
) -> NDArray[np.float64]:
    """|⟨HG0|beam⟩|² in one transverse direction, in closed form (a Gaussian integral), vectorised.

    The beam ``exp(−ik(x − a)²/2q + ikθx)`` against the eigenmode ``exp(−x²/w0²)`` at its waist, both normalised:
    ``∫exp(−Ax² + Bx + C)dx = √(π/A)·exp(B²/4A + C)``.
    """
    k = 2 * math.pi / cavity.wavelength_m
    w0 = cavity.waist_m
    q = np.asarray(q, dtype=np.complex128)
    inverse = 1 / q
    width2 = -cavity.wavelength_m / (math.pi * inverse.imag)  # 1/q = 1/R − iλ/(πw²)
    a_coef = 1j * k * inverse / 2 + 1 / w0**2
    b_coef = 1j * k * offset_m * inverse + 1j * k * tilt_rad
    c_coef = -1j * k * offset_m**2 * inverse / 2
    norm = np.sqrt(2 / (math.pi * width2)) * math.sqrt(2 / (math.pi * w0**2))
    value = norm * np.abs(np.pi / a_coef) * np.abs(np.exp(b_coef**2 / (4 * a_coef) + c_coef)) ** 2
    return np.asarray(value, dtype=np.float64)


@dataclass(frozen=True)
class CavityCoupling:
    """The mode-matching efficiency of six axes — lens 1, lens 2, m1x, m1y, m2x, m2y — into the cavity's HG00.

    The :class:`~fibercouple.optics.coupling.Coupling` protocol: the env, the guard and every aligner take it as they
    take the fiber's. ``centre_steps`` is the matched position of every axis; a lens moves ``lens_step_m`` along the
    beam per step, a mirror tilts ``tilt_per_step_rad`` per step (its beam twice that).
    """

    amplitude: float
    centre_steps: NDArray[np.float64]
    optics: CavityOptics
    lens_step_m: float
    tilt_per_step_rad: NDArray[np.float64]  # m1x, m1y, m2x, m2y

    @property
    def n_axes(self) -> int:
        """Six: the two lenses and the two mirrors' tilts in x and y."""
        return 6

    def _beam(
        self, u: NDArray[np.float64]
    ) -> tuple[NDArray[np.complex128], list[tuple[NDArray[np.float64], NDArray[np.float64]]]]:
        """The beam at the eigenmode's waist plane for axes ``u`` steps off the centre: its q, and (offset, angle).

        One (offset, angle) in x (m1x with m2x) and one in y (m1y with m2y); a mirror turns the beam by twice its tilt.
        """
        q = self.optics.q_at_waist(u[..., 0] * self.lens_step_m, u[..., 1] * self.lens_step_m)
        tilt = u[..., 2:] * self.tilt_per_step_rad
        planes = []
        for first, second in ((0, 2), (1, 3)):
            offset = 2 * tilt[..., first] * self.optics.mirror1_to_waist_m
            offset = offset + 2 * tilt[..., second] * self.optics.mirror2_to_waist_m
            planes.append((offset, 2 * (tilt[..., first] + tilt[..., second])))
        return q, planes

    def _shares(self, positions_steps: ArrayLike, offset_steps: ArrayLike | None) -> NDArray[np.float64]:
        u = np.asarray(positions_steps, dtype=np.float64) - self.optimum_steps(offset_steps)
        q, planes = self._beam(u)
        shares = np.ones(u.shape[:-1])
        for offset, angle in planes:
            shares = shares * fundamental_share(q, offset, angle, self.optics.cavity)
        return shares

    def efficiency(self, positions_steps: ArrayLike, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """``amplitude`` × the HG00 share at ``positions_steps`` (shape ``(..., 6)``)."""
        return np.asarray(self.amplitude * self._shares(positions_steps, offset_steps), dtype=np.float64)

    def optimum_steps(self, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """The matched positions (steps), moved by ``offset_steps``."""
        offset = np.zeros(6) if offset_steps is None else np.asarray(offset_steps, dtype=np.float64)
        return np.asarray(self.centre_steps + offset, dtype=np.float64)

    @property
    def width_steps(self) -> NDArray[np.float64]:
        """σ of each axis as a 1-D scan through the optimum shows it (from the curvature of log η there)."""
        widths = []
        for axis in range(6):
            step = 1.0
            for _ in range(60):  # a step where log η changes measurably, not at the float's last digits
                probe = np.zeros(6)
                probe[axis] = step
                drop = -math.log(float(self._shares(self.centre_steps + probe, None)))
                if drop > 1e-6:
                    break
                step *= 2
            widths.append(step / math.sqrt(2 * drop))
        return np.asarray(widths, dtype=np.float64)

    def equivalent_gaussian(self) -> EquivalentGaussian:
        """The Gaussian with this coupling's curvature of ``−ln η`` at the optimum: widths and the axes' coupling."""
        steps = 1e-3 * self.width_steps
        return curvature_gaussian(lambda x: float(self.efficiency(x)), self.optimum_steps(), steps)

    def transmission_at(
        self, positions_steps: ArrayLike, detuning_fsr: NDArray[np.float64], offset_steps: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """The scanned transmission at ``positions_steps`` (one position), at each detuning (FSR from HG00).

        In units of the whole beam in HG00, ``amplitude`` included; orders up to :data:`TRACE_ORDER_MAX` each way.
        """
        powers = self.amplitude * self.powers(positions_steps, TRACE_ORDER_MAX, offset_steps)
        cavity = self.optics.cavity
        return transmission(powers, cavity.mode_spacing_fsr, cavity.finesse, detuning_fsr)

    def powers(
        self, positions_steps: ArrayLike, order_max: int = 6, offset_steps: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """The share in each HGₘₙ at ``positions_steps`` (one position): what a scanned cavity shows."""
        q_array, planes = self._beam(np.asarray(positions_steps, dtype=np.float64) - self.optimum_steps(offset_steps))
        q = complex(q_array)
        waist = math.sqrt(self.optics.cavity.wavelength_m * q.imag / math.pi)
        beams = [BeamAtWaist(waist, -q.real, float(offset), float(angle)) for offset, angle in planes]
        return mode_powers(self.optics.cavity, beams[0], beams[1], order_max)


def reduce_trace(
    detuning_fsr: NDArray[np.float64], signal: NDArray[np.float64], bins: int, finesse: float, floor: float
) -> NDArray[np.float32]:
    """A trace as an observation: one free spectral range from its first sample in ``bins`` stretches.

    Each bin is its stretch's highest sample over the sum of the trace's peaks (:func:`trace_peaks`), so HG00's bin
    reads its share whatever the detector's gain. All zeros when no peak stands above ``floor``.
    """
    detuning = np.asarray(detuning_fsr, dtype=np.float64)
    peaks, heights = trace_peaks(detuning, signal, finesse, floor)
    total = float(heights.sum())
    out = np.zeros(bins, dtype=np.float32)
    if len(peaks) == 0 or total <= 0:
        return out
    index = np.floor((detuning - detuning[0]) * bins).astype(np.int64)
    inside = index < bins  # a record longer than one free spectral range: the rest repeats it
    np.maximum.at(out, index[inside], (np.asarray(signal)[inside] / total).astype(np.float32))
    return out
