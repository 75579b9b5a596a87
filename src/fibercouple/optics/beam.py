"""Coupling efficiency from a table's optics: a beam steered by two mirrors into a single-mode fiber through a lens.

The geometry (one transverse plane; x and y alike)::

    beam waist ──z0── mirror 1 ──d1── mirror 2 ──d2── lens (focal f) ──f + δ── fiber face

A tilt θ of a mirror deflects the beam by 2θ. Ray transfer (ABCD) takes the beam axis to the fiber face: with the
deflections α1, α2 the axis crosses the lens at ``x_L = α1·(d1 + d2) + α2·d2`` with the angle ``a = α1 + α2``, and
meets the fiber face at the offset ``Δ = x_L·(1 − (f + δ)/f) + (f + δ)·a`` and the tilt ``t = a − x_L/f``. The
Gaussian parameter ``q`` of the beam goes through the same elements (free space ``q + z``, lens ``1/q − 1/f``).

The efficiency is the overlap of the beam at the fiber face with the fiber's mode, a Gaussian of the mode-field
radius at its waist there, times ``amplitude`` (losses that no alignment removes)::

    η = amplitude · |Σ_mn c_mn · O_m(Δx, tx) · O_n(Δy, ty)|² / Σ_mn |c_mn|²

for a beam in the superposition ``Σ c_mn HG_mn`` of Hermite–Gauss modes (LG modes enter through their HG expansion,
:func:`laguerre_as_hermite`). Each 1-D overlap ``O_m`` is in closed form: the product of the two fields is a
polynomial times a complex Gaussian, and ``∫ x^k exp(−A x² + B x) dx`` follows from the moments of a (complex)
normal distribution. Nothing is integrated numerically per step.

The mirror tilt of each axis is ``(counter − centre)·tilt_per_step``, with a mount's x and y mixed by ``crosstalk``;
the axes are (m1x, m1y, m2x, m2y). Two mirrors steering one beam change the offset and the tilt at the fiber
together, so their tilts couple in η: the off-diagonal curvature a 1-D scan cannot see (see
:meth:`BeamCoupling.equivalent_gaussian`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.polynomial import hermite as herm
from numpy.typing import ArrayLike, NDArray

from fibercouple.optics.correlation import EquivalentGaussian, coupling_words, curvature_gaussian
from fibercouple.optics.coupling import Coupling, GaussianCoupling


@dataclass(frozen=True)
class BeamGeometry:
    """The optics between the laser and the fiber (SI units: metres, radians).

    :param wavelength_m: the light's wavelength.
    :param waist_m: the incoming beam's waist radius (1/e² intensity).
    :param waist_before_mirror1_m: where that waist is, before mirror 1 (negative: after it).
    :param mirror_gap_m: mirror 1 to mirror 2 (d1).
    :param mirror_to_lens_m: mirror 2 to the coupling lens (d2).
    :param focal_m: the lens' focal length (f).
    :param focus_error_m: the fiber face's distance from the lens' focal plane (δ, positive: farther).
    :param fiber_mode_radius_m: the fiber mode's radius (half its mode-field diameter).
    """

    wavelength_m: float = 1064e-9
    waist_m: float = 1.2e-3
    waist_before_mirror1_m: float = 0.0
    mirror_gap_m: float = 0.10
    mirror_to_lens_m: float = 0.20
    focal_m: float = 11e-3
    focus_error_m: float = 0.0
    fiber_mode_radius_m: float = 3.1e-6

    def __post_init__(self) -> None:
        for name in ("wavelength_m", "waist_m", "focal_m", "fiber_mode_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: expected a positive length")
        for name in ("mirror_gap_m", "mirror_to_lens_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r}: expected a distance ≥ 0")

    @property
    def k(self) -> float:
        """The wavenumber 2π/λ (1/m)."""
        return 2.0 * math.pi / self.wavelength_m

    def q_at_fiber(self) -> complex:
        """The incoming beam's Gaussian parameter q at the fiber face (m)."""
        rayleigh = math.pi * self.waist_m**2 / self.wavelength_m
        q = complex(self.waist_before_mirror1_m + self.mirror_gap_m + self.mirror_to_lens_m, rayleigh)
        q = 1.0 / (1.0 / q - 1.0 / self.focal_m)  # the thin lens
        return q + self.focal_m + self.focus_error_m

    def axis_at_fiber(
        self, alpha1: NDArray[np.float64], alpha2: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The beam axis' offset (m) and tilt (rad) at the fiber face for the deflections of mirror 1 and 2 (rad)."""
        x_lens = alpha1 * (self.mirror_gap_m + self.mirror_to_lens_m) + alpha2 * self.mirror_to_lens_m
        angle = alpha1 + alpha2
        to_fiber = self.focal_m + self.focus_error_m
        offset = x_lens * (1.0 - to_fiber / self.focal_m) + to_fiber * angle
        tilt = angle - x_lens / self.focal_m
        return offset, tilt


def hermite_overlaps(
    max_order: int,
    q_beam: complex,
    mode_radius_m: float,
    k: float,
    offset_m: NDArray[np.float64],
    tilt_rad: NDArray[np.float64],
) -> NDArray[np.complex128]:
    """⟨fiber mode | HG_m beam, displaced by ``offset_m`` and tilted by ``tilt_rad``⟩ for m = 0 … ``max_order``.

    The fiber mode is a Gaussian of radius ``mode_radius_m`` with its waist at the face; the beam an HG_m mode of
    parameter ``q_beam`` there (its Gouy phase included, so that the modes of a superposition interfere as they
    should). The result has shape ``offset.shape + (max_order + 1,)``.
    """
    return Overlaps(max_order, q_beam, mode_radius_m, k)(offset_m, tilt_rad)


class Overlaps:
    """:func:`hermite_overlaps` with everything that does not depend on the offset and tilt worked out once."""

    def __init__(self, max_order: int, q_beam: complex, mode_radius_m: float, k: float) -> None:
        """See :func:`hermite_overlaps`."""
        inv_q = 1.0 / q_beam
        w_beam = math.sqrt(-2.0 / (k * inv_q.imag))  # 1/q = 1/R − i·2/(k w²)
        gouy = math.atan2(q_beam.real, q_beam.imag)
        self.max_order, self.k = max_order, k
        self.a = 0.5j * k * inv_q  # the beam's exp(−a x²); Re a = 1/w²
        self.big_a = 1.0 / mode_radius_m**2 + self.a
        self.root = np.sqrt(np.pi / self.big_a)
        # X ~ N(μ, σ²) with complex μ = B/2A, σ² = 1/2A; the beam's Hermite argument is y = √2 (X − Δ)/w.
        self.scale = math.sqrt(2.0) / w_beam
        self.var_y = self.scale**2 / (2.0 * self.big_a)
        norm_fiber = (2.0 / math.pi) ** 0.25 / math.sqrt(mode_radius_m)
        self.factors = [
            norm_fiber
            * (2.0 / math.pi) ** 0.25
            / math.sqrt(2.0**m * math.factorial(m) * w_beam)
            * np.exp(1j * (m + 0.5) * gouy)
            for m in range(max_order + 1)
        ]
        self.hermite = [herm.herm2poly([0] * m + [1]) for m in range(max_order + 1)]  # H_m as powers of y

    def __call__(self, offset_m: ArrayLike, tilt_rad: ArrayLike) -> NDArray[np.complex128]:
        """The overlaps, shape ``offset.shape + (max_order + 1,)``."""
        offset = np.asarray(offset_m, dtype=np.float64)
        b = (2.0 * self.a) * offset + (1j * self.k) * np.asarray(tilt_rad, dtype=np.float64)
        gauss = self.root * np.exp(b * b / (4.0 * self.big_a) - self.a * offset * offset)
        out = np.empty((*offset.shape, self.max_order + 1), dtype=np.complex128)
        out[..., 0] = self.factors[0] * gauss
        if self.max_order == 0:
            return out
        mean_y = self.scale * (b / (2.0 * self.big_a) - offset)
        moments = [np.ones_like(mean_y), mean_y]
        for j in range(2, self.max_order + 1):
            moments.append(mean_y * moments[j - 1] + (j - 1) * self.var_y * moments[j - 2])
        for m in range(1, self.max_order + 1):
            coefficients = self.hermite[m]
            expected = sum(coefficients[j] * moments[j] for j in range(m + 1) if coefficients[j])
            out[..., m] = self.factors[m] * gauss * expected
        return out


def laguerre_as_hermite(p: int, l: int) -> dict[tuple[int, int], complex]:  # noqa: E741 (the optics' name)
    """LG_pl as a superposition of HG_(N−k, k), N = 2p + |l| (Beijersbergen et al., Opt. Commun. 96, 123, 1993).

    ``LG_(n,m) = Σ_k i^k b(n, m, k) HG_(N−k, k)`` with n = p + |l|, m = p for l ≥ 0 (n and m swapped for l < 0) and
    ``b(n, m, k) = √((N−k)! k! / (2^N n! m!)) · [t^k] (1 − t)^n (1 + t)^m``.
    """
    if p < 0:
        raise ValueError(f"LG mode p={p}: expected p ≥ 0")
    n, m = (p + abs(l), p) if l >= 0 else (p, p + abs(l))
    total = n + m
    poly = np.polynomial.Polynomial([1.0])
    poly = poly * np.polynomial.Polynomial([1.0, -1.0]) ** n * np.polynomial.Polynomial([1.0, 1.0]) ** m
    coefficients = np.pad(poly.coef, (0, total + 1 - poly.coef.size))
    out = {}
    for k in range(total + 1):
        b = math.sqrt(
            math.factorial(total - k) * math.factorial(k) / (2**total * math.factorial(n) * math.factorial(m))
        )
        weight = (1j**k) * b * coefficients[k]
        if abs(weight) > 1e-12:
            out[(total - k, k)] = complex(weight)
    return out


@dataclass(frozen=True)
class BeamCoupling:
    """Coupling efficiency of the beam described by ``geometry`` and ``modes`` (see the module docstring).

    The same interface as :class:`~fibercouple.optics.coupling.GaussianCoupling`: ``efficiency(positions, offset)``
    vectorised over leading dimensions, ``optimum_steps``, ``n_axes``.

    :param amplitude: the efficiency of a perfectly aligned, mode-matched TEM00 beam (losses besides the overlap).
    :param centre_steps: the counters at which every mirror tilt is zero (the beam on the fiber's axis).
    :param tilt_per_step_rad: each axis' mechanical mirror tilt per motor step (m1x, m1y, m2x, m2y).
    :param modes: (m, n) → complex weight of HG_mn in the incoming beam; default a pure TEM00 beam.
    :param crosstalk: the share of a mount's y tilt that also tilts x, and the other way round.
    """

    amplitude: float
    centre_steps: NDArray[np.float64]
    tilt_per_step_rad: NDArray[np.float64]
    geometry: BeamGeometry = field(default_factory=BeamGeometry)
    modes: Mapping[tuple[int, int], complex] = field(default_factory=lambda: {(0, 0): 1.0 + 0j})
    crosstalk: float = 0.0

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre_steps, dtype=np.float64).reshape(-1)
        tilt = np.asarray(self.tilt_per_step_rad, dtype=np.float64).reshape(-1)
        if centre.size != 4 or tilt.size != 4:
            raise ValueError(
                f"the beam model steers one beam with two mirrors: 4 axes (m1x, m1y, m2x, m2y), got {centre.size} "
                f"centres and {tilt.size} tilts per step"
            )
        if not 0.0 < self.amplitude <= 1.0:
            raise ValueError(f"amplitude={self.amplitude!r}: expected an efficiency in (0, 1]")
        if np.any(~np.isfinite(tilt)) or np.any(tilt == 0):
            raise ValueError(f"tilt_per_step_rad={tilt.tolist()}: every axis needs a finite, non-zero tilt per step")
        if not self.modes or any(min(mn) < 0 for mn in self.modes):
            raise ValueError(f"modes={dict(self.modes)!r}: expected HG orders (m, n) ≥ 0 with their weights")
        power = sum(abs(w) ** 2 for w in self.modes.values())
        if not power > 0:
            raise ValueError("modes: every weight is zero; the beam carries no light")
        if not -1.0 < self.crosstalk < 1.0:
            raise ValueError(f"crosstalk={self.crosstalk!r}: expected a share in (-1, 1)")
        object.__setattr__(self, "centre_steps", centre)
        object.__setattr__(self, "tilt_per_step_rad", tilt)
        object.__setattr__(self, "modes", {tuple(mn): complex(w) for mn, w in self.modes.items()})

    @property
    def n_axes(self) -> int:
        """The number of axes (4)."""
        return 4

    @cached_property
    def _overlaps(self) -> Overlaps:
        g = self.geometry
        return Overlaps(self._max_order, g.q_at_fiber(), g.fiber_mode_radius_m, g.k)

    @cached_property
    def _max_order(self) -> int:
        return max(max(mn) for mn in self.modes)

    @cached_property
    def _power(self) -> float:
        return float(sum(abs(w) ** 2 for w in self.modes.values()))

    @cached_property
    def _to_fiber(self) -> NDArray[np.float64]:
        """The linear map from the counters' distance to the centres (steps) to (Δx, Δy, tx, ty) at the fiber."""
        tilt = np.diag(self.tilt_per_step_rad)
        c = self.crosstalk
        mix = np.eye(4) + c * np.eye(4)[[1, 0, 3, 2]]  # a mount's x and y tilts share ``crosstalk``
        alpha = 2.0 * mix @ tilt  # a mirror tilted by θ deflects the beam by 2θ
        out = np.zeros((4, 4))
        for plane, (first, second) in enumerate(((0, 2), (1, 3))):
            basis = np.eye(4)
            for axis in range(4):
                a1, a2 = alpha[first] @ basis[axis], alpha[second] @ basis[axis]
                offset, tilt_at_fiber = self.geometry.axis_at_fiber(np.asarray(a1), np.asarray(a2))
                out[plane, axis], out[2 + plane, axis] = float(offset), float(tilt_at_fiber)
        return out

    def efficiency(self, positions_steps: ArrayLike, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """Efficiency at ``positions_steps`` (shape ``(..., 4)``); ``offset_steps`` shifts the centres."""
        x = np.asarray(positions_steps, dtype=np.float64)
        centre = self.centre_steps if offset_steps is None else self.centre_steps + np.asarray(offset_steps, float)
        at_fiber = (x - centre) @ self._to_fiber.T  # (..., Δx Δy tx ty): the optics are linear in the tilts
        o = self._overlaps(at_fiber[..., :2], at_fiber[..., 2:])  # (..., plane, order)
        if self._max_order == 0:  # a TEM00 beam: one product
            total = o[..., 0, 0] * o[..., 1, 0]
            return self.amplitude * (total.real**2 + total.imag**2)
        total = np.zeros(o.shape[:-2], dtype=np.complex128)
        for (m, n), weight in self.modes.items():
            total = total + weight * o[..., 0, m] * o[..., 1, n]
        return self.amplitude * (total.real**2 + total.imag**2) / self._power

    @cached_property
    def width_steps(self) -> NDArray[np.float64]:
        """σ per axis (steps) as a 1-D scan through the optimum shows it (the equivalent Gaussian's)."""
        return self.equivalent_gaussian().width_steps

    @cached_property
    def _optimum(self) -> NDArray[np.float64]:
        return _maximise(self)

    def optimum_steps(self, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """The highest efficiency near the axis (steps): within :data:`SEARCH_RADIUS`, found once from several starts.

        A superposition of higher-order modes can peak again far out along the mirrors' beam-walking valley (the
        beam off the lens' centre by millimetres); the maximum a table aligned by hand sits by is the near one.
        """
        return self._optimum if offset_steps is None else self._optimum + np.asarray(offset_steps)

    def equivalent_gaussian(self, rel_step: float = 1e-3) -> EquivalentGaussian:
        """The Gaussian with this coupling's curvature of ``−ln η`` at its optimum (finite differences)."""
        scales = 1.0 / np.abs(self.tilt_per_step_rad) * self.geometry.fiber_mode_radius_m / self.geometry.focal_m
        return curvature_gaussian(lambda x: float(self.efficiency(x)), self.optimum_steps(), rel_step * scales)


#: How far from ``centre_steps`` the optimum is looked for, in units of the tilt that moves the focus by one fiber
#: mode radius (about one 1-D width σ): a beam in higher-order modes has maxima all along a ring, and the one nearest
#: the centre is the one a table aligned by hand sits by.
SEARCH_RADIUS = 4.0


def _maximise(coupling: BeamCoupling) -> NDArray[np.float64]:
    """The counters of the highest efficiency near the centre: a grid of starts, then a bounded local search."""
    from scipy.optimize import minimize

    # The natural scale of each axis: the tilt that moves the focus by one fiber mode radius.
    g = coupling.geometry
    scale = g.fiber_mode_radius_m / g.focal_m / (2.0 * np.abs(coupling.tilt_per_step_rad))
    grid = np.array(np.meshgrid(*[np.linspace(-2.0, 2.0, 5)] * 4, indexing="ij")).reshape(4, -1).T
    starts = coupling.centre_steps + grid * scale
    values = coupling.efficiency(starts)
    best = starts[np.argsort(values)[::-1][:6]]

    def loss(z: NDArray[np.float64]) -> float:
        return -float(coupling.efficiency(coupling.centre_steps + z * scale))

    bounds = [(-SEARCH_RADIUS, SEARCH_RADIUS)] * 4
    found = [minimize(loss, (b - coupling.centre_steps) / scale, method="L-BFGS-B", bounds=bounds) for b in best]
    winner = min(found, key=lambda r: r.fun)
    # Of maxima as high as the best (a ring of them), the nearest to the centre.
    ties = [r for r in found if r.fun <= winner.fun * (1 - 1e-6)] or [winner]
    nearest = min(ties, key=lambda r: float(np.sum(r.x**2)))
    return np.asarray(coupling.centre_steps + nearest.x * scale, dtype=np.float64)


def modes_from_settings(
    entries: Sequence[Mapping[str, Sequence[float] | Sequence[int]]],
) -> dict[tuple[int, int], complex]:
    """``[{hg = [m, n], weight = [re, im]}, {lg = [p, l], weight = [re, im]}, …]`` → HG weights (summed)."""
    modes: dict[tuple[int, int], complex] = {}
    for entry in entries:
        re, im = (list(entry.get("weight", [1.0, 0.0])) + [0.0])[:2]
        weight = complex(float(re), float(im))
        if "hg" in entry:
            m, n = (int(v) for v in entry["hg"])
            parts = {(m, n): 1.0 + 0j}
        else:
            p, l = (int(v) for v in entry["lg"])  # noqa: E741
            parts = laguerre_as_hermite(p, l)
        for mn, w in parts.items():
            modes[mn] = modes.get(mn, 0j) + weight * w
    return modes


def separable_fit(coupling: Coupling) -> GaussianCoupling:
    """What 1-D scans through the optimum would calibrate: the paper's separable model with the same widths and peak."""
    centre = coupling.optimum_steps()
    return GaussianCoupling(float(coupling.efficiency(centre)), centre, np.asarray(coupling.width_steps))


def describe_coupling(coupling: Coupling, axis_names: Sequence[str]) -> str:
    """The coupling in figures: the optimum, the 1-D widths, the correlation of every pair of axes, the peak."""
    if isinstance(coupling, BeamCoupling):
        eq, kind = coupling.equivalent_gaussian(), "beam (from the optics)"
    elif isinstance(coupling, GaussianCoupling):
        lam = np.eye(coupling.n_axes) if coupling.precision is None else coupling.precision
        eq = EquivalentGaussian(coupling.centre_steps, coupling.width_steps, lam, coupling.amplitude)
        kind = "gaussian (the paper's fit)"
    else:
        from fibercouple.optics.cavity import CavityCoupling

        if not isinstance(coupling, CavityCoupling):
            raise TypeError(f"no description for {type(coupling).__name__}")
        eq, kind = coupling.equivalent_gaussian(), "cavity (mode-matching into its HG00, from the optics)"
    correlation, centre, width, peak = eq.correlation, eq.centre_steps, eq.width_steps, eq.amplitude
    lines = [f"testbed model: {kind}", f"  peak efficiency {peak:.4f}"]
    cavity = getattr(getattr(coupling, "optics", None), "cavity", None)
    if cavity is not None:
        lines.append(
            f"  the cavity's HG00: waist {cavity.waist_m * 1e6:.0f} µm, {cavity.waist_from_mirror1_m * 1e3:.0f} mm "
            f"past its input mirror; transverse orders {cavity.mode_spacing_fsr:.3f} of a free spectral range apart, "
            f"finesse {cavity.finesse:g}"
        )
    if isinstance(coupling, BeamCoupling):
        overlap = peak / coupling.amplitude
        lines[-1] += (
            f" = amplitude {coupling.amplitude:g} × mode overlap {overlap:.4f} (mode-mismatch loss {1 - overlap:.2%})"
        )
        shift = centre - coupling.centre_steps
        if np.any(np.abs(shift) >= 0.5):
            lines.append("  the optimum lies off testbed.centre_steps (a beam with higher-order modes):")
    lines.append(f"  {'axis':<6}{'optimum (steps)':>16} {'σ (steps)':>11}")
    for name, c, w in zip(axis_names, centre, width, strict=True):
        lines.append(f"  {name:<6}{c:>16.0f} {w:>11.0f}")
    lines.append(
        "  correlation of the equivalent Gaussian (what a 1-D scan cannot show; 0 in the paper's separable model):"
    )
    lines.append("        " + "".join(f"{n:>9}" for n in axis_names))
    for name, row in zip(axis_names, correlation, strict=True):
        lines.append(f"  {name:<6}" + "".join(f"{v:>9.4f}" for v in row))
    lines += [f"  {w}" for w in coupling_words(correlation, axis_names)] or ["  no pair of axes is coupled"]
    return "\n".join(lines)


@dataclass(frozen=True)
class BeamFit:
    """A beam coupling whose tilts per step reproduce measured 1-D widths, and how well.

    :param coupling: the coupling with the fitted tilts, its centres placed so that its optimum is the scans'.
    :param equivalent: its equivalent Gaussian (widths, the correlation its optics imply, the peak).
    :param iterations: how many corrections the fit took.
    """

    coupling: BeamCoupling
    equivalent: EquivalentGaussian
    iterations: int


def fit_tilts_to_widths(
    template: BeamCoupling,
    width_steps: ArrayLike,
    optimum_steps: ArrayLike,
    rel_tol: float = 1e-5,
    max_iterations: int = 40,
) -> BeamFit:
    """The tilts per step that make ``template``'s 1-D widths ``width_steps``, its optimum at ``optimum_steps``.

    Everything else of the template (geometry, modes, crosstalk, amplitude) is kept. A width is the tilt that moves
    the focus by a fixed fraction of the fiber's mode over the tilt per step, so it scales as 1/tilt per step exactly
    for a mount without crosstalk; each correction multiplies the tilts by (model width / measured width) until they
    agree within ``rel_tol``. What the optics then imply for the coupling of the axes follows from the geometry: it is
    not fitted (1-D widths cannot tell it, and two mirrors before a lens leave it little freedom).

    :raises ValueError: a width that is not a positive number, or a fit that does not settle.
    """
    target = np.asarray(width_steps, dtype=np.float64).reshape(-1)
    where = np.asarray(optimum_steps, dtype=np.float64).reshape(-1)
    if target.size != 4 or where.size != 4 or np.any(~np.isfinite(target)) or np.any(target <= 0):
        raise ValueError(f"width_steps={target.tolist()}: expected 4 positive widths (m1x, m1y, m2x, m2y)")
    tilt = template.tilt_per_step_rad.copy()
    for iteration in range(1, max_iterations + 1):
        coupling = replace(template, tilt_per_step_rad=tilt)
        widths = coupling.equivalent_gaussian().width_steps
        ratio = widths / target
        if np.all(np.abs(ratio - 1.0) < rel_tol):
            shift = where - coupling.optimum_steps()  # the optimum of a higher-order beam is not its centre
            fitted = replace(coupling, centre_steps=coupling.centre_steps + shift)
            return BeamFit(fitted, fitted.equivalent_gaussian(), iteration)
        tilt = tilt * ratio
    raise ValueError(
        f"the tilts per step did not settle on the widths {target.round(1).tolist()} in {max_iterations} corrections "
        f"(last widths {widths.round(1).tolist()}): the beam's modes or crosstalk make them depend on each other more "
        "than a fit of each alone can follow"
    )
