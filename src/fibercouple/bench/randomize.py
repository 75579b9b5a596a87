"""Domain randomisation of the virtual testbed: every episode on a testbed drawn from ranges.

A testbed calibrated from 1-D scans sees each axis' width and the peak, not the coupling between the mirrors, and
its dead zones are a few measurements. An agent pre-trained on one such testbed learns that testbed. Drawing the
widths, the coupling, the amplitude, the noise factor and the optimum's offset anew for every episode
(``testbed.randomize``) makes it learn what every table of the family has in common, so that it keeps working on
the table (Tobin et al. 2017, and the sim-to-real practice since). The virtual bench holds its randomiser and draws
a testbed when an episode begins (:meth:`~fibercouple.bench.virtual.VirtualBench.new_episode`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fibercouple.config import RandomizeConfig
from fibercouple.optics.actuators import (
    STEP_SIZE_DEFAULTS,
    ActuatorModel,
    BacklashActuators,
    DeadZoneActuators,
    StepLoss,
    StepSizeActuators,
)
from fibercouple.optics.beam import BeamCoupling
from fibercouple.optics.coupling import Coupling, GaussianCoupling, two_mirror_precision


class DrawnBench(Protocol):
    """What a draw changes of a simulated bench.

    :class:`~fibercouple.bench.virtual.VirtualBench` holds its randomiser; the randomiser knows the bench by these
    alone, so that neither module imports the other.
    """

    coupling: Coupling
    actuators: ActuatorModel
    rng: np.random.Generator
    step_loss: StepLoss | None
    meter_noise_relative: float
    drift_random_walk_steps: NDArray[np.float64] | None

    @property
    def n_axes(self) -> int:
        """The number of axes."""
        ...

    def misalign(self, offset_steps: ArrayLike) -> None:
        """Move the optimum to ``offset_steps`` from its configured place."""
        ...

    def rehome(self) -> None:
        """Put the mechanism where the counters say it is."""
        ...


@dataclass(frozen=True)
class TestbedDraw:
    """One episode's testbed: widths (steps), coupling ρ, amplitude, noise factor and optimum offset (steps)."""

    __test__ = False  # not a pytest test class

    width_steps: NDArray[np.float64]
    rho: float | None
    amplitude: float
    noise_factor: float | None
    offset_steps: NDArray[np.float64]
    #: a beam testbed's optics: the focus error (m) and the mounts' crosstalk (None: as configured).
    focus_error_m: float | None = None
    crosstalk: float | None = None
    #: the table's imprecision beyond the dead zones' size (None: as configured): the actuator model (``dead_zone``
    #: or ``backlash``), the mean step loss, the meter's relative noise, the optimum's random walk (steps per √s).
    actuator_model: str | None = None
    step_loss: float | None = None
    meter_noise: float | None = None
    drift_random_walk: float | None = None
    #: a beam testbed's incoming beam: its waist (m), the factor on its higher modes' weights and the phase added to
    #: them (rad) (None: as configured).
    waist_m: float | None = None
    mode_weight_scale: float | None = None
    mode_phase_rad: float | None = None
    #: piezo-inertia tables (``actuator_model`` "inertia"): each axis' backward step over a forward one.
    step_backward_ratio: tuple[float, ...] | None = None
    #: a residual agent's aligner is told the mounts' play on this table (None: as configured).
    told_play: bool | None = None

    def as_info(self) -> dict[str, object]:
        """The draw as plain data, for the reset's ``info["testbed"]``."""
        info: dict[str, object] = {
            "width_steps": self.width_steps.tolist(),
            "rho": self.rho,
            "amplitude": self.amplitude,
            "noise_factor": self.noise_factor,
            "offset_steps": self.offset_steps.tolist(),
        }
        if self.focus_error_m is not None:
            info["focus_error_um"] = self.focus_error_m * 1e6
        if self.crosstalk is not None:
            info["crosstalk"] = self.crosstalk
        if self.waist_m is not None:
            info["waist_um"] = self.waist_m * 1e6
        for key in ("actuator_model", "step_loss", "meter_noise", "drift_random_walk", "mode_weight_scale",
                    "mode_phase_rad", "step_backward_ratio", "told_play"):  # fmt: skip
            if getattr(self, key) is not None:
                info[key] = getattr(self, key)
        return info


class TestbedRandomizer:
    """Draws a testbed per episode from ``cfg``'s ranges around the configured one, and applies it to a bench.

    :param cfg: the ranges (``testbed.randomize``).
    :param base: the configured coupling (its widths are scaled, its centre kept): the paper's Gaussian or a beam.
    :param base_offset_steps: the configured misalignment (the drawn offset is added to it).
    """

    __test__ = False

    def __init__(
        self, cfg: RandomizeConfig, base: GaussianCoupling | BeamCoupling, base_offset_steps: NDArray[np.float64]
    ) -> None:
        self.cfg = cfg
        self.base = base
        self.base_offset_steps = np.asarray(base_offset_steps, dtype=np.float64)
        self._mounts: DeadZoneActuators | None = None  # the bench's own, while a draw swaps in step-size actuators

    def draw(self, rng: np.random.Generator) -> TestbedDraw:
        """One testbed, every quantity uniform in its range (per axis for the widths and the offset)."""
        c, n = self.cfg, self.base.n_axes
        width = np.asarray(self.base.width_steps, dtype=np.float64)
        if c.width_scale is not None:
            width = width * rng.uniform(c.width_scale[0], c.width_scale[1], size=n)
        rho = None if c.rho is None else float(rng.uniform(c.rho[0], c.rho[1]))
        amplitude = self.base.amplitude if c.amplitude is None else float(rng.uniform(c.amplitude[0], c.amplitude[1]))
        noise = None if c.noise_factor is None else float(rng.uniform(c.noise_factor[0], c.noise_factor[1]))
        offset = self.base_offset_steps.copy()
        if c.offset_sigma is not None:
            offset = offset + rng.uniform(-c.offset_sigma, c.offset_sigma, size=n) * width
        # Drawn last, so that a study without them draws the rest exactly as before.
        focus = (
            None if c.focus_error_um is None else 1e-6 * float(rng.uniform(c.focus_error_um[0], c.focus_error_um[1]))
        )
        crosstalk = None if c.crosstalk is None else float(rng.uniform(c.crosstalk[0], c.crosstalk[1]))
        model = None
        if c.backlash_share is not None:
            model = "backlash" if rng.random() < c.backlash_share else "dead_zone"
        loss, meter, walk = (
            None if r is None else float(rng.uniform(r[0], r[1]))
            for r in (c.step_loss, c.meter_noise, c.drift_random_walk)
        )
        # The beam's own draws come after every other, so that a family without them draws as it always did.
        waist = None
        if c.waist_scale is not None and isinstance(self.base, BeamCoupling):
            waist = self.base.geometry.waist_m * float(rng.uniform(c.waist_scale[0], c.waist_scale[1]))
        scale, phase = (
            None if r is None else float(rng.uniform(r[0], r[1])) for r in (c.mode_weight_scale, c.mode_phase_rad)
        )
        ratio = None  # the draws added last: a family without them draws as it did
        if c.step_size_share is not None and rng.random() < c.step_size_share:
            model = "inertia"
            low, high = c.step_backward_ratio or (0.9, 0.9)  # the inertia model's default
            ratio = tuple(float(v) for v in rng.uniform(low, high, size=n))
        told = None if c.told_play_share is None else bool(rng.random() < c.told_play_share)
        return TestbedDraw(
            width, rho, amplitude, noise, offset, focus, crosstalk, model, loss, meter, walk, waist, scale, phase,
            ratio, told,
        )  # fmt: skip

    def coupling(self, draw: TestbedDraw) -> GaussianCoupling | BeamCoupling:
        """The coupling of a draw.

        A beam testbed scales each axis' tilt per step inversely to its drawn width (a wider axis: a mount that
        tilts less per step) and takes the drawn focus error and crosstalk; its coupling follows from the optics.
        """
        base = self.base
        if isinstance(base, BeamCoupling):
            tilt = base.tilt_per_step_rad * np.asarray(base.width_steps) / draw.width_steps
            geometry = base.geometry
            if draw.focus_error_m is not None:
                geometry = replace(geometry, focus_error_m=draw.focus_error_m)
            if draw.waist_m is not None:
                geometry = replace(geometry, waist_m=draw.waist_m)
            crosstalk = base.crosstalk if draw.crosstalk is None else draw.crosstalk
            factor = (1.0 if draw.mode_weight_scale is None else draw.mode_weight_scale) * np.exp(
                1j * (draw.mode_phase_rad or 0.0)
            )
            modes = {mn: w if mn == (0, 0) else w * factor for mn, w in base.modes.items()}
            if not any(abs(w) > 0 for w in modes.values()):
                modes = dict(base.modes)  # a beam of higher modes alone scaled to nothing: it keeps its light
            return replace(
                base,
                amplitude=draw.amplitude,
                tilt_per_step_rad=tilt,
                geometry=geometry,
                crosstalk=crosstalk,
                modes=modes,
            )
        precision = base.precision if draw.rho is None else two_mirror_precision(draw.rho)
        width = draw.width_steps
        if draw.crosstalk is not None and draw.crosstalk != 0:
            own = np.eye(base.n_axes) if precision is None else precision  # None: uncoupled axes
            precision, width = with_crosstalk(own, width, draw.crosstalk)
        return GaussianCoupling(draw.amplitude, base.centre_steps, width, precision)

    def apply(self, bench: DrawnBench, draw: TestbedDraw, misalign: bool = True) -> None:
        """Make ``bench`` the drawn testbed (positions, counters and clock stay).

        :param misalign: also move the optimum to the draw's offset (not when continuing a saved state, whose
            offset has drifted since).
        """
        bench.coupling = self.coupling(draw)
        if misalign:
            bench.misalign(draw.offset_steps)
        self._apply_imprecision(bench, draw, fresh=misalign)
        actuators = bench.actuators
        if draw.noise_factor is not None and isinstance(actuators, DeadZoneActuators):
            if isinstance(actuators, BacklashActuators) and actuators.noise_factor > 0:
                actuators.width_steps = actuators.width_steps * (draw.noise_factor / actuators.noise_factor)
                actuators.lag_steps = np.clip(
                    actuators.lag_steps, -actuators.width_steps / 2, actuators.width_steps / 2
                )
            actuators.noise_factor = draw.noise_factor

    def _apply_imprecision(self, bench: DrawnBench, draw: TestbedDraw, fresh: bool = True) -> None:
        """The draw's actuator model, step loss, meter noise and random walk (those it draws).

        :param fresh: a new table (not a saved one continued): one of step-size actuators, or the first after one,
            starts with the mechanism where the counters say (step-size actuators part them without bound).
        """
        n = bench.n_axes
        if isinstance(bench.actuators, DeadZoneActuators):
            self._mounts = bench.actuators  # the dead zones a table of step-size actuators sets aside
        if draw.actuator_model == "inertia":
            default = STEP_SIZE_DEFAULTS["inertia"]
            ratio = draw.step_backward_ratio or default.backward_ratio
            bench.actuators = StepSizeActuators(n, replace(default, backward_ratio=ratio))
            if fresh:  # a new table: its counters and mechanism agree, until its steps part them
                bench.rehome()
        elif isinstance(bench.actuators, StepSizeActuators) and self._mounts is not None:
            bench.actuators = self._mounts
            if fresh:
                bench.rehome()
        actuators = bench.actuators
        wanted = {"dead_zone": DeadZoneActuators, "backlash": BacklashActuators}.get(draw.actuator_model or "")
        if wanted is not None and isinstance(actuators, DeadZoneActuators) and type(actuators) is not wanted:
            swapped = wanted(actuators.dead_zones, actuators.noise_factor)
            swapped.restart(bench.rng)  # a new mount: its play drawn anew
            bench.actuators = swapped
        if draw.step_loss is not None:
            bench.step_loss = StepLoss(np.full(n, draw.step_loss)) if draw.step_loss > 0 else None
        if draw.meter_noise is not None:
            bench.meter_noise_relative = draw.meter_noise
        if draw.drift_random_walk is not None:
            bench.drift_random_walk_steps = np.full(n, draw.drift_random_walk) if draw.drift_random_walk > 0 else None


def with_crosstalk(
    precision: NDArray[np.float64], width_steps: NDArray[np.float64], crosstalk: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A Gaussian table's precision and widths when each mount's x and y axes (0–1, 2–3, …) cross-talk.

    A move of u (σ units) on one axis of a mount also moves its other axis by ``crosstalk``·u: the beam sees M u,
    M the identity with ``crosstalk`` on each mount's off-diagonal, so the precision in the counters' σ units is
    Mᵀ Λ M. Its diagonal is taken into the widths (a width over √(Mᵀ Λ M)ᵢᵢ), which leaves a precision of unit
    diagonal, as the Gaussian model takes it.
    """
    n = len(width_steps)
    mix = np.eye(n)
    for a in range(0, n - 1, 2):
        mix[a, a + 1] = mix[a + 1, a] = crosstalk
    full = mix.T @ np.asarray(precision, dtype=np.float64) @ mix
    scale = np.sqrt(np.diag(full))
    return full / np.outer(scale, scale), np.asarray(width_steps, dtype=np.float64) / scale
