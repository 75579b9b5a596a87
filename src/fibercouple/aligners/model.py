"""Model-based aligners: log P is a quadratic in the mirror tilts, fitted from every reading an episode gives.

For Gaussian modes the coupling efficiency is a Gaussian in the beam's offset and tilt at the fiber, both linear in
small mirror tilts, so in coordinates z = (x − x_ref)/σ (σ the calibrated width of each axis)

    log P = a − ½ (z − z*)ᵀ H (z − z*)  =  c + gᵀ z − ½ zᵀ H z,     g = H z*,

with H symmetric positive definite: the identity for separate axes, strongly coupled when two mirrors steer one
beam. The second form is linear in (c, g, H), so every reading — the one after the reset, each settled reading and
each in-motion sample along a move (weight ``aligner.in_motion_weight``, at positions along the move) — is one linear
equation, and a Gaussian prior makes the fit well posed from the first reading on:

* H near the calibrated diagonal (the scans' widths, :data:`H_DIAGONAL_SD`) with a weak prior on the coupling of
  the axes that tilt the beam in one plane (:data:`H_COUPLING_SD`; the x-plane's and the y-plane's alike, as the
  same distances set both), and next to none across the planes (:data:`H_CROSS_PLANE_SD`); once earlier episodes
  identified H, near that, as sure as those episodes made it;
* z* within ``aligner.drift_sigma`` of the previous episode's optimum, or on a new table around the first reading,
  as far as the peak says (below);
* the peak a near ``aligner.peak_power``: the start's reading then says how far the optimum is.

The fit is weighted least squares with a Huber loss against meter noise and lost steps, and its covariance is kept,
so the aligner knows along which directions it knows the optimum (in the metric of H, where a distance d costs
d²/2 of log P). A model whose peak is above the table's is pulled back to it (the peak as a reading at the model's
optimum). The aligner commands the estimated optimum when it is sure of it. On a new table, while it is not, each
move is chosen for what it reaches and what it tells: among the estimated optimum and probes from there and from
where the mirrors are — along the directions of its uncertainty and the diagonals that move every axis and
separate coupled ones — the one whose slice leaves the least expected loss after the move that follows it (the
posterior after a slice depends on where its readings are taken, not on what they read, so this is exact for the
linear model, and a move that the next cannot follow within a_max pays for the distance left). On a known table
it probes along the direction whose slice tells the most while the peak the data miss puts the optimum there.

A move that undoes the one before without a gain, twice in a row (period 2), or three moves that sum to nothing
(period 3), is a dither: the model is wrong where it stands. The aligner notes it, forgets the curvature it
identified in this episode (back to the weak prior on the coupling) and probes along the valley of H, the direction
it is least sure of.

* :class:`SeparableAligner` keeps H fixed at the calibrated diagonal (fits c and g only).
* :class:`~fibercouple.aligners.quadratic.QuadraticAligner` fits H within each episode as above and, at its end,
  identifies H again from the settled readings of the last ``aligner.memory_episodes`` episodes (one (c, g) per
  episode, H shared), the next episode's prior.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.aligners.base import DARK, Aligner, MoveSeen
from fibercouple.aligners.quadratic_fit import (
    LOG_NOISE,
    best_probe,
    check_array,
    dither_period,
    from_vech,
    h_jacobian,
    matrix_root,
    nearest_positive_definite,
    ordered,
    plane_of,
    probe_directions,
    robust_fit,
    vech,
    vech_design,
)
from fibercouple.config import Config

#: A direction whose optimum is known worse than this (σ in the metric of H) is probed rather than trusted.
PROBE_ABOVE_SIGMA = 0.3
#: The smallest probe (σ in the metric of H): shorter slices show too little of the slope to be worth a move.
MIN_PROBE_SIGMA = 0.3
#: A new table's candidate probes, in σ of the metric of H, around the estimated optimum and around the mirrors.
LOOK_AHEAD_SIZES = (0.3, 0.6, 1.0)
#: Candidates whose values differ by less than this share are equal: the first of them is taken.
LOOK_AHEAD_TIE = 0.002
#: The weight of a candidate's own expected loss beside the loss after the move that follows it.
LOOK_AHEAD_NOW = 0.25
#: Closer than this (in σ) to the estimated optimum counts as there.
AT_OPTIMUM_SIGMA = 0.05
#: The prior on H's diagonal around the calibrated widths' (sd, σ⁻² units): scans give widths to a few per cent.
H_DIAGONAL_SD = 0.15
#: The weak prior on the coupling, H's off-diagonal entries (sd, σ⁻² units), of a table whose coupling is unknown.
H_COUPLING_SD = 0.5
#: The prior on the coupling of two axes that tilt the beam in different planes (x with y): cross-talk only.
H_CROSS_PLANE_SD = 0.1
#: How far apart the x-plane and the y-plane coupling of two mirrors may be (sd of their difference, σ⁻² units).
PLANE_TIE_SD: float | None = 0.1
#: The least uncertainty kept on H once identified (sd): a table's coupling may change a little from day to day.
H_LEARNED_SD_FLOOR = 0.05
#: How many readings' worth of weight the prior on H carries in the identification across episodes.
H_PRIOR_READINGS = 1.0
#: How well the peak efficiency is known (sd of its log): a model whose peak is above it by more is pulled back, and,
#: once the episode has made as many moves as there are axes, one whose peak is below it by more.
PEAK_SD = 0.03
#: Passes of that pull (each refits with the peak as a reading at the model's optimum).
PEAK_PASSES = 3
#: A stretch that raised the best reading by this share or more is progress, not a dither.
DITHER_GAIN = 0.01


class SeparableAligner(Aligner):
    """Per axis, log P is a parabola of the calibrated width; the optimum is fitted from the episode's readings."""

    name = "separable"
    #: Whether the curvature H is fitted (the full quadratic) or fixed at the calibrated diagonal.
    fits_curvature = False

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        """See :class:`~fibercouple.aligners.base.Aligner`."""
        super().__init__(cfg, rng)
        n = self.n_axes
        peak = cfg.aligner.peak_power if cfg.aligner.peak_power is not None else cfg.testbed.amplitude
        self.log_peak = float(np.log(peak))
        self.h = np.eye(n)  # the curvature the episode starts from (σ⁻²)
        self.unknown_h_var = self._new_table_h_var()  # vech(H)'s prior variance on a table of unknown coupling
        self.h_var = self.unknown_h_var.copy()  # its prior variance now, per entry of vech(H)
        self.plane_tie = self._plane_tie()
        self.h_fit = self.h.copy()  # this episode's fitted curvature
        self.reference: NDArray[np.float64] | None = None  # counters that z is measured from (steps)
        self.optimum_prior: NDArray[np.float64] | None = None  # z* of the previous episode
        self.points: list[tuple[NDArray[np.float64], float, float]] = []  # this episode: (z, log P, weight)
        self.optimum = np.zeros(n)
        self.optimum_sd = np.full(n, np.inf)
        self.optimum_cov = np.eye(n)
        self.model_peak = -np.inf  # the fitted model's log P at its optimum
        size = 1 + n + (n * (n + 1) // 2 if self.fits_curvature else 0)
        self.normal = np.eye(size)  # the fit's normal matrix (the inverse of its parameters' covariance)
        self.jacobian = np.zeros((n, size))  # ∂z*/∂θ at the fit
        self.probes = 0
        self.recent: list[tuple[NDArray[np.float64], float]] = []  # this episode: (command in σ, best P so far)
        self.start_power = 0.0  # this episode's first reading
        self.valley_probe = False  # the next move probes along H's valley (after a dither)
        self.dithers: list[tuple[int, int, float]] = []  # every dither broken: (first move, last move, P there)
        self.directions = probe_directions(n, self.width_steps)

    def _plane_tie(self) -> NDArray[np.float64]:
        """A prior that two mirrors' couplings in the two planes are alike (a precision on vech(H), to add).

        Two mirrors steering one beam couple their x tilts through the same distances as their y tilts, so in σ units
        the x coupling and the y coupling are nearly one number; the tie (sd :data:`PLANE_TIE_SD` of their difference)
        lets one plane's slices tell the other's coupling. Axes named other than m1x, m1y, m2x, m2y get none.
        """
        names = [name.lower() for name in self.cfg.testbed.axis_names]
        n = self.n_axes
        tie = np.zeros((n * (n + 1) // 2, n * (n + 1) // 2))
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        if sorted(names) != ["m1x", "m1y", "m2x", "m2y"] or PLANE_TIE_SD is None:
            return tie
        x = n + pairs.index(ordered(names.index("m1x"), names.index("m2x")))
        y = n + pairs.index(ordered(names.index("m1y"), names.index("m2y")))
        weight = 1.0 / PLANE_TIE_SD**2
        tie[x, x] = tie[y, y] = weight
        tie[x, y] = tie[y, x] = -weight
        return tie

    def _new_table_h_var(self) -> NDArray[np.float64]:
        """The prior variance of vech(H) on a table whose coupling is unknown.

        Two mirrors steering one beam couple the axes that tilt it in the same plane (m1x with m2x, m1y with m2y);
        the axes of different planes couple only through cross-talk, small. Lenses on translation stages (axes named
        ``lens…``, a cavity's) move the waist along the beam: they couple with each other, not with the tilts. Axes
        whose names do not say their plane are all given the weak prior of a coupling.
        """
        names = list(self.cfg.testbed.axis_names)
        n = self.n_axes
        planes = [plane_of(name) for name in names]
        known = None not in planes and len(set(planes)) > 1
        coupling = [
            H_COUPLING_SD**2 if not known or planes[i] == planes[j] else H_CROSS_PLANE_SD**2
            for i in range(n)
            for j in range(i + 1, n)
        ]
        return np.concatenate([np.full(n, H_DIAGONAL_SD**2), coupling])

    # -- coordinates -------------------------------------------------------------------------------------------
    def to_z(self, counters: NDArray[np.float64]) -> NDArray[np.float64]:
        """Counters (steps) in σ units from the reference point."""
        assert self.reference is not None
        return (np.asarray(counters, dtype=np.float64) - self.reference) / self.width_steps

    # -- the episode -------------------------------------------------------------------------------------------
    def start_episode(self) -> None:
        """Keep the last episode's optimum as the prior; start this episode's data from the reset's reading."""
        if self.reference is None:
            self.reference = self.counters.copy()
        if self.points:
            self.end_episode()
        self.points = []
        self.recent = []
        self.start_power = self.power
        self.probes = 0
        self.valley_probe = False
        self.h_fit = self.h.copy()
        self._add(self.to_z(self.counters), self.power, 1.0)
        self._fit()

    def end_episode(self) -> None:
        """The episode's estimate becomes the next episode's prior."""
        self.optimum_prior = self.optimum.copy()

    def learn(self, move: MoveSeen) -> None:
        """Add the move's readings to the episode's data, refit, and look for a dither."""
        self._add_move(move)
        self._fit()
        self._watch_for_dither(move)

    def _add_move(self, move: MoveSeen) -> None:
        positions = move.sample_positions()
        weight = self.cfg.aligner.in_motion_weight
        if weight > 0:
            for x, p in zip(positions[1:-1], move.in_motion[1:-1], strict=True):
                self._add(self.to_z(x), float(p), weight)
        self._add(self.to_z(move.counters_after), move.settled, 1.0)

    def _add(self, z: NDArray[np.float64], power: float, weight: float) -> None:
        if power > DARK:
            self.points.append((z, float(np.log(power)), weight))

    # -- the fit -----------------------------------------------------------------------------------------------
    def _fit(self) -> None:
        """(c, g[, H]) of this episode by robust weighted least squares under the priors; then z* = H⁻¹ g."""
        n = self.n_axes
        n_h = n * (n + 1) // 2 if self.fits_curvature else 0
        z = np.array([p[0] for p in self.points]).reshape(-1, n)
        y = np.array([p[1] for p in self.points])
        base_w = np.array([p[2] for p in self.points])
        h0 = self.h
        design = self._design_rows(z)
        if not self.fits_curvature:
            y = y + 0.5 * np.einsum("ji,ik,jk->j", z, h0, z)
        size = 1 + n + n_h
        prior_mean = np.zeros(size)
        prior_precision = np.zeros((size, size))
        prior_precision[0, 0] = 1e-8
        if self.optimum_prior is not None:
            centre = self.optimum_prior
            g_cov = self.cfg.aligner.drift_sigma**2 * h0 @ h0.T  # z* within drift_sigma (σ) of the last optimum
        else:
            # A new table: the first reading puts the optimum at the distance r = √(2 (log a − log P₀)) in the metric
            # of H, in a direction it does not tell. The Gaussian of that mean square distance, the same along every
            # direction of that metric, z* ~ N(z₀, r²/n · H⁻¹), is g = H z* ~ N(H z₀, r²/n · H).
            centre = self.points[0][0] if self.points else np.zeros(n)
            first = self.points[0][1] if self.points else self.log_peak
            distance = np.sqrt(2.0 * max(self.log_peak - first, 0.0))
            spread = max(distance / np.sqrt(n), MIN_PROBE_SIGMA)
            g_cov = spread**2 * h0
        prior_mean[1 : 1 + n] = h0 @ centre
        prior_precision[1 : 1 + n, 1 : 1 + n] = np.linalg.inv(g_cov)
        if self.fits_curvature:
            prior_mean[1 + n :] = vech(h0)
            prior_precision[1 + n :, 1 + n :] = np.diag(1.0 / self.h_var) + self.plane_tie
        delta = self.cfg.aligner.robust_delta
        theta, normal = robust_fit(design, y, base_w, prior_mean, prior_precision, delta)
        h, optimum, peak = self._read(theta, h0)
        for _ in range(PEAK_PASSES):
            known = len(self.recent) >= self.n_axes
            if peak <= self.log_peak + PEAK_SD and not (known and peak < self.log_peak - PEAK_SD):
                break
            # A model whose peak is above the table's is extrapolating: the peak is a reading at its optimum (a
            # row of the design at z*, whose linearisation is exact there as the model is stationary at z*).
            row = self._design_rows(optimum[None, :])[0]
            target = self.log_peak if self.fits_curvature else self.log_peak + 0.5 * optimum @ h0 @ optimum
            weight = (LOG_NOISE / PEAK_SD) ** 2
            theta, normal = robust_fit(
                np.vstack([design, row]), np.append(y, target), np.append(base_w, weight), prior_mean,
                prior_precision, delta,
            )  # fmt: skip
            h, optimum, peak = self._read(theta, h0)
        covariance = np.linalg.inv(normal)
        h_inv = np.asarray(np.linalg.inv(h), dtype=np.float64)
        self.h_fit = h
        self.optimum = optimum
        self.normal = normal
        # z* = H⁻¹ g: its covariance from that of g and, when fitted, of H (first order).
        self.jacobian = self._optimum_jacobian(h_inv)
        self.model_peak = peak
        self.optimum_cov = self.jacobian @ covariance @ self.jacobian.T
        self.optimum_sd = np.sqrt(np.clip(np.diag(self.optimum_cov), 0.0, None))
        self.model_peak = peak

    def _optimum_jacobian(self, h_inv: NDArray[np.float64]) -> NDArray[np.float64]:
        """∂z*/∂θ for θ = (c, g[, vech H]): z* = H⁻¹ g moves with g and, when fitted, with H (first order)."""
        n = self.n_axes
        columns = [np.zeros((n, 1)), h_inv]
        if self.fits_curvature:
            columns.append(-h_inv @ h_jacobian(self.optimum))
        return np.hstack(columns)

    def _design_rows(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fit's design rows at the points ``z`` (one per row)."""
        columns = [np.ones((len(z), 1)), z]
        if self.fits_curvature:
            columns.append(vech_design(z))
        return np.hstack(columns)

    def _read(
        self, theta: NDArray[np.float64], h0: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """H, the optimum z* = H⁻¹ g and the model's peak log P of the parameters ``theta`` = (c, g[, vech H])."""
        n = self.n_axes
        h = nearest_positive_definite(from_vech(theta[1 + n :], n)) if self.fits_curvature else h0
        g = theta[1 : 1 + n]
        optimum = np.asarray(np.linalg.solve(h, g), dtype=np.float64)
        return h, optimum, float(theta[0] + 0.5 * g @ optimum)

    # -- the next move -----------------------------------------------------------------------------------------
    def propose_steps(self) -> NDArray[np.float64]:
        """Towards the estimated optimum, and while it is unsure where that is, a move chosen also for what it tells.

        On a new table (no earlier episode) the move is the candidate that leaves the least loss after the next one
        (:meth:`_look_ahead`); once a table is known, the estimated optimum plus a probe along the direction it is
        least sure of, as long as the peak the data miss puts the optimum there.
        """
        z_now = self.to_z(self.counters)
        target = self.optimum.copy()
        root, inverse_root = matrix_root(self.h_fit)
        whitened_cov = root @ self.optimum_cov @ root  # in the metric of H: a unit costs ½ of log P
        wide = int(np.sum(np.linalg.eigvalsh(whitened_cov) > PROBE_ABOVE_SIGMA**2))
        # How far off the data the optimum lies: the peak they miss, as a distance in the metric of H.
        missing = float(np.sqrt(2.0 * max(self.log_peak - self.model_peak, 0.0)))
        if self.valley_probe:  # after a dither: along the valley of the curvature, as far as a_max allows
            self.valley_probe = False
            _, vectors = np.linalg.eigh(self.h_fit)
            valley = vectors[:, 0] * self.width_steps
            valley *= self.a_max / max(float(np.max(np.abs(valley))), 1e-12)
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            return self.clip_to_a_max((target - z_now) * self.width_steps + sign * valley)
        if wide and self.optimum_prior is None:
            target = self._look_ahead(z_now, whitened_cov, inverse_root)
        elif wide and missing > PROBE_ABOVE_SIGMA:
            direction, spread = best_probe(
                whitened_cov, root, inverse_root, self.directions, self.a_max, self.width_steps
            )
            # The missing distance, shared among the directions still unsure.
            size = float(np.clip(missing / np.sqrt(wide), MIN_PROBE_SIGMA, max(spread, MIN_PROBE_SIGMA)))
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            target = target + sign * size * direction
        elif np.linalg.norm(target - z_now) < AT_OPTIMUM_SIGMA and self.power < self.goal:
            # At the estimated optimum and still below the goal: the estimate is off where the data do not reach.
            # Step along the direction it is least sure of, so that the next readings pin it down.
            vals, vectors = np.linalg.eigh(whitened_cov)
            self.probes += 1
            sign = 1.0 if self.probes % 2 else -1.0
            size = max(2.0 * float(np.sqrt(max(vals[-1], 0.0))), 0.15)
            target = target + sign * size * (inverse_root @ vectors[:, -1])
        return self.clip_to_a_max((target - z_now) * self.width_steps)

    def _look_ahead(
        self, z_now: NDArray[np.float64], whitened_cov: NDArray[np.float64], inverse_root: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The target whose move leaves the least expected loss of log P after the move that follows it.

        For each candidate the posterior after its slice is computed (it depends on where the readings are taken,
        not on what they read): what remains uncertain of z*, plus the distance the next move could not cover
        within a_max, is the loss after the next move; the candidate's own expected loss breaks near-ties.
        """
        h = self.h_fit
        weight = self.cfg.aligner.in_motion_weight
        fractions = np.linspace(0.0, 1.0, self.cfg.testbed.in_motion_samples)[1:]
        weights = np.where(fractions < 1.0, weight, 1.0) / LOG_NOISE**2
        _, vectors = np.linalg.eigh(whitened_cov)
        diagonals = self.directions[self.n_axes :]  # every axis moves: no probe of one axis at a time
        unit = np.hstack([diagonals.T, inverse_root @ vectors])  # diagonals first: they win ties
        unit = unit / np.sqrt(np.einsum("ij,ik,kj->j", unit, h, unit))  # unit length in the metric of H
        targets = [self.optimum]
        for base in (self.optimum, z_now):
            for size in LOOK_AHEAD_SIZES:
                for sign in (1.0, -1.0):
                    targets += list(base + sign * size * unit.T)
        now_uncertain = float(np.trace(h @ self.optimum_cov))
        values = []
        for target in targets:
            reached = z_now + self._mirror_steps(self.clip_to_a_max((target - z_now) * self.width_steps))
            line = z_now + np.outer(fractions, reached - z_now)
            rows = self._design_rows(line)
            normal = self.normal + rows.T @ (rows * weights[:, None])
            after = self.jacobian @ np.linalg.solve(normal, self.jacobian.T)
            gap = self.optimum - reached
            scale = self.a_max / max(float(np.max(np.abs(gap * self.width_steps))), 1e-12)
            short = max(1.0 - scale, 0.0) * float(np.sqrt(gap @ h @ gap))
            value = 0.5 * (float(np.trace(h @ after)) + short**2)
            value += LOOK_AHEAD_NOW * 0.5 * (float(gap @ h @ gap) + now_uncertain)
            values.append(value)
        # The first of the best: a gain of less than LOOK_AHEAD_TIE keeps the earlier candidate, so that the diagonals,
        # which also show the coupling of the axes they move together, come before a probe of one axis.
        lowest = min(values)
        best = next(i for i, v in enumerate(values) if v <= lowest + LOOK_AHEAD_TIE * max(abs(lowest), 1e-12))
        return np.asarray(targets[best], dtype=np.float64)

    def _mirror_steps(self, steps: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where a proposed move takes the mirrors (σ units).

        With the mounts' play a reversal first takes the play up within the command's a_max, so a move that reverses
        an axis of large play goes less far.
        """
        if self.play is None:
            return steps / self.width_steps
        command = np.clip(self.play.command_for(steps), -self.a_max, self.a_max)
        return self.play.mirror_steps(command) / self.width_steps

    # -- dithering -------------------------------------------------------------------------------------------
    def _watch_for_dither(self, move: MoveSeen) -> None:
        """A period-2 or period-3 cycle of moves without a gain: note it, widen the curvature's prior, probe."""
        best_before = max((p for _, p in self.recent), default=0.0)
        command = np.asarray(move.sent_steps, dtype=np.float64) / self.width_steps
        self.recent.append((command, max(best_before, move.settled)))
        if len(self.recent) < 3:
            return
        period = dither_period([m for m, _ in self.recent[-3:]])
        before = self.recent[-4][1] if len(self.recent) > 3 else self.start_power
        gained = self.recent[-1][1] > before * (1.0 + DITHER_GAIN)
        last = self.dithers[-1][1] if self.dithers else -10
        if period and not gained and self.moves - last >= 3:
            first = self.moves - 2
            self.dithers.append((first, self.moves, move.settled))
            self.note(
                f"moves {first}–{self.moves} undo each other at P {move.settled:.3f} (period {period}): "
                "the coupling is fitted afresh from this episode and the next move probes along the valley"
            )
            self.h_var = self.unknown_h_var.copy()
            self.valley_probe = True
            self._fit()

    # -- state -------------------------------------------------------------------------------------------------
    def check_state(self) -> None:
        """See :meth:`Aligner.check_state`: the model's arrays fit the axes, and a fit of its data goes through."""
        super().check_state()
        n = self.n_axes
        size = 1 + n + (n * (n + 1) // 2 if self.fits_curvature else 0)
        shapes = {
            "h": (n, n),
            "h_fit": (n, n),
            "optimum": (n,),
            "optimum_cov": (n, n),
            "h_var": (n * (n + 1) // 2,),
            "normal": (size, size),
            "jacobian": (n, size),
        }
        for name, shape in shapes.items():
            check_array(name, getattr(self, name), shape)
        for name in ("reference", "optimum_prior"):
            if getattr(self, name) is not None:
                check_array(name, getattr(self, name), (n,))
        if np.any(self.h_var <= 0) or np.any(np.linalg.eigvalsh(0.5 * (self.h + self.h.T)) <= 0):
            raise ValueError("h: expected a positive-definite curvature with positive variances")
        for z, y, w in self.points:
            check_array("a point", z, (n,))
            if not (np.isfinite(y) and 0 <= w <= 1):
                raise ValueError(f"a point's log-power {y!r} or weight {w!r}: expected finite, weight in [0, 1]")
        if self.points and self.reference is not None:
            self._fit()  # the loaded data must fit: a state that cannot would fail at the first move instead

    def learned_state(self) -> dict[str, Any]:
        """The reference point, the optimum and its prior, this episode's data, and H with its uncertainty."""
        return {
            "h": self.h.copy(),
            "h_var": self.h_var.copy(),
            "h_fit": self.h_fit.copy(),
            "reference": None if self.reference is None else self.reference.copy(),
            "optimum_prior": None if self.optimum_prior is None else self.optimum_prior.copy(),
            "optimum": self.optimum.copy(),
            "optimum_sd": self.optimum_sd.copy(),
            "optimum_cov": self.optimum_cov.copy(),
            "model_peak": self.model_peak,
            "normal": self.normal.copy(),
            "jacobian": self.jacobian.copy(),
            "points": [(z.copy(), y, w) for z, y, w in self.points],
            "probes": self.probes,
            "recent": [(m.copy(), p) for m, p in self.recent],
            "start_power": self.start_power,
            "valley_probe": self.valley_probe,
            "dithers": [list(d) for d in self.dithers],
        }

    def load_learned_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`learned_state` (a state saved before the curvature's uncertainty was kept gets a new one)."""
        self.h = np.asarray(state["h"], dtype=np.float64)
        self.h_var = np.asarray(state.get("h_var", self.unknown_h_var), dtype=np.float64)
        self.h_fit = np.asarray(state.get("h_fit", self.h), dtype=np.float64)
        self.reference = None if state["reference"] is None else np.asarray(state["reference"], dtype=np.float64)
        prior = state["optimum_prior"]
        self.optimum_prior = None if prior is None else np.asarray(prior, dtype=np.float64)
        self.optimum = np.asarray(state["optimum"], dtype=np.float64)
        self.optimum_sd = np.asarray(state["optimum_sd"], dtype=np.float64)
        self.optimum_cov = np.asarray(state["optimum_cov"], dtype=np.float64)
        self.model_peak = float(state.get("model_peak", -np.inf))
        if "normal" in state:
            self.normal = np.asarray(state["normal"], dtype=np.float64)
            self.jacobian = np.asarray(state["jacobian"], dtype=np.float64)
        self.points = [(np.asarray(z, dtype=np.float64), float(y), float(w)) for z, y, w in state["points"]]
        self.probes = int(state["probes"])
        self.recent = [(np.asarray(m, dtype=np.float64), float(p)) for m, p in state.get("recent", [])]
        self.valley_probe = bool(state.get("valley_probe", False))
        self.start_power = float(state.get("start_power", 0.0))
        self.dithers = [(int(a), int(b), float(p)) for a, b, p in state.get("dithers", [])]
