"""Actuator imprecision: how far the mechanism really moves when the controller counts a move.

The paper's stepper actuators have no encoder: the controller's counter always moves by the commanded steps, the
mirror does not (backlash, dead zone, step loss; appendix B). Two models are offered, both driven by the measured
dead-zone distribution of each axis scaled by a noise factor N (N = 0 is an ideal actuator):

* ``DeadZoneActuators`` — the paper's noise model (appendix C, "Effect of noise"): each move's magnitude is reduced
  by N·d, d drawn per move and axis from that axis' dead-zone distribution, clamped at zero. It is *action* noise:
  as in the paper's testbed, positions stay known exactly (the counter follows the mechanism), so a move to the
  neutral positions really arrives there. Applied to an encoder-less counter it would be a random walk of the
  mechanism away from the counter, unbounded over a long run — that is step loss, not the dead zone measured.
* ``BacklashActuators`` — a play (hysteresis) model: the mechanism lags the counter by a play of width N·d that must
  be taken up whenever the direction reverses; moves in the same direction are exact. The controller's counter and
  the mechanism differ by at most the play, as on the real, encoder-less table.

Both report the *lost steps* of a move (the part of the command that did not move the mechanism). The lost steps
are taken up at the start of the move, so a path sampled during the move first stands still, then follows the
counter.

* ``StepSizeActuators`` — piezo-inertia and Picomotor mounts (``inertia``, ``picomotor``): no play and no dead zone,
  but a step size that depends on the direction, varies from move to move and wanders slowly; the counter counts
  the command.

``StepLoss`` adds what neither model has and a table shows over days: steps the motor misses at random (a slipping
leadscrew, a stalled step). The controller counts them, the mechanism does not move, nothing takes them back, so the
counters slowly stop meaning where the mirrors are.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from fibercouple.errors import DataFileError
from fibercouple.optics import paper_data


@dataclass(frozen=True)
class DeadZoneDistribution:
    """A distribution of dead-zone sizes (steps) given by its quantile function, sampled by inverse transform.

    :param levels: increasing probability levels from 0 to 1.
    :param quantiles_steps: the dead zone (steps) at each level, non-decreasing.
    """

    levels: tuple[float, ...]
    quantiles_steps: tuple[float, ...]

    def __post_init__(self) -> None:
        lv = np.asarray(self.levels, dtype=float)
        q = np.asarray(self.quantiles_steps, dtype=float)
        if lv.size < 2 or lv.shape != q.shape:
            raise ValueError("a dead-zone distribution needs at least two (level, quantile) pairs of equal length")
        if lv[0] != 0.0 or lv[-1] != 1.0 or np.any(np.diff(lv) <= 0):
            raise ValueError("dead-zone quantile levels must increase from 0 to 1")
        if np.any(q < 0) or np.any(np.diff(q) < 0):
            raise ValueError("dead-zone quantiles must be non-negative and non-decreasing")

    @classmethod
    def from_samples(cls, samples_steps: Sequence[float], n_levels: int = 101) -> DeadZoneDistribution:
        """The empirical distribution of measured dead zones (steps)."""
        values = np.asarray(samples_steps, dtype=float)
        if values.size == 0 or np.any(~np.isfinite(values)) or np.any(values < 0):
            raise ValueError("dead-zone samples must be a non-empty list of non-negative numbers of steps")
        levels = np.linspace(0.0, 1.0, n_levels)
        return cls(tuple(levels.tolist()), tuple(np.quantile(values, levels).tolist()))

    @property
    def mean_steps(self) -> float:
        """Mean of the distribution (exact for the piecewise-linear quantile function)."""
        lv = np.asarray(self.levels)
        q = np.asarray(self.quantiles_steps)
        return float(np.sum(np.diff(lv) * (q[1:] + q[:-1]) / 2))

    def sample(self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None) -> NDArray[np.float64]:
        """Dead zones (steps) drawn by interpolating the quantile function at uniform levels."""
        return np.interp(rng.random(size), self.levels, self.quantiles_steps)


def paper_dead_zones() -> list[DeadZoneDistribution]:
    """The paper's measured dead-zone distributions, in the paper's axis order."""
    levels = paper_data.DEAD_ZONE_QUANTILE_LEVELS
    return [
        DeadZoneDistribution(levels, tuple(float(v) for v in paper_data.DEAD_ZONE_QUANTILES_STEPS[name]))
        for name in paper_data.AXIS_NAMES
    ]


def load_dead_zone_csv(path: str | Path) -> DeadZoneDistribution:
    """Read a dead-zone measurement file (the format of the paper's ``backlashStudy_act*.csv``).

    The file has a header with a column ``Difference start-end`` (steps); other columns are ignored.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"dead-zone file {path} does not exist")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        column = "Difference start-end"
        if reader.fieldnames is None or column not in reader.fieldnames:
            raise DataFileError(f"{path}: expected a column '{column}' (steps), found {reader.fieldnames}")
        try:
            values = [float(row[column]) for row in reader]
        except ValueError as err:
            raise DataFileError(f"{path}: column '{column}' must hold numbers of steps ({err})") from None
    try:
        return DeadZoneDistribution.from_samples(values)
    except ValueError as err:
        raise DataFileError(f"{path}: {err}") from None


@runtime_checkable
class ActuatorModel(Protocol):
    """How much of each commanded move the mechanism loses."""

    #: True if the controller's counter moves with the mechanism (positions known exactly, the paper's testbed);
    #: False if the counter counts the command and the mechanism lags it (an encoder-less controller).
    counter_follows_mechanism: bool

    def lost_steps(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Steps of ``command_steps`` (per axis) that do not move the mechanism; 0 ≤ lost ≤ |command|."""
        ...

    def step_gain(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64] | None:
        """The mechanism's steps per counted step of this move, per axis (None: 1, every step as long as nominal)."""
        ...

    def restart(self, rng: np.random.Generator) -> None:
        """Return to the initial mechanical state."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """The actuators' state, for a checkpoint."""
        ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        ...


class _Stateless:
    """Actuator models whose only randomness is drawn per move: nothing to restart or to save."""

    def step_gain(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64] | None:
        """Every step is as long as nominal."""
        return None

    def restart(self, rng: np.random.Generator) -> None:
        pass

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        pass


class IdealActuators(_Stateless):
    """Actuators that move exactly as commanded (noise factor 0)."""

    counter_follows_mechanism = True

    def __init__(self, n_axes: int) -> None:
        self._zeros = np.zeros(n_axes)

    def lost_steps(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Nothing is lost: the mechanism follows every step."""
        return self._zeros


class DeadZoneActuators(_Stateless):
    """The paper's noise model: every move loses ``N·d`` steps, d drawn per move and axis, clamped at |move|.

    :param dead_zones: one distribution per axis.
    :param noise_factor: N ≥ 0; 1 is comparable to the paper's lab, above 2 is noisier than it.
    """

    counter_follows_mechanism = True

    def __init__(self, dead_zones: Sequence[DeadZoneDistribution], noise_factor: float) -> None:
        if noise_factor < 0:
            raise ValueError(f"noise_factor={noise_factor!r}: expected a value ≥ 0")
        self.dead_zones = list(dead_zones)
        self.noise_factor = float(noise_factor)
        # With shared levels (the usual case) one vectorised lookup draws all axes at once.
        levels = self.dead_zones[0].levels
        self._levels = np.asarray(levels) if all(d.levels == levels for d in self.dead_zones) else None
        self._quantiles = np.array([d.quantiles_steps for d in self.dead_zones]) if self._levels is not None else None
        self._rows = np.arange(len(self.dead_zones))

    def _draw(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """One dead zone (steps) per axis."""
        u = rng.random(len(self.dead_zones))
        if self._levels is None or self._quantiles is None:
            return np.array([np.interp(u[i], d.levels, d.quantiles_steps) for i, d in enumerate(self.dead_zones)])
        k = np.clip(np.searchsorted(self._levels, u, side="right") - 1, 0, self._levels.size - 2)
        frac = (u - self._levels[k]) / (self._levels[k + 1] - self._levels[k])
        lo = self._quantiles[self._rows, k]
        return lo + frac * (self._quantiles[self._rows, k + 1] - lo)

    def lost_steps(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Steps lost at the start of a move: a dead zone per moving axis, times the noise factor."""
        d = self._draw(rng)
        # Whole steps, so that the counter, which follows the mechanism, stays an integer.
        return np.minimum(np.abs(command_steps), np.rint(self.noise_factor * d))


class BacklashActuators(DeadZoneActuators):
    """A play (hysteresis) model: after a reversal the mechanism stands still until the play is taken up.

    Per axis the state is the lag ``o = counter − mechanism`` inside the band [−w/2, w/2], w the play width (N·d,
    one draw from the axis' dead-zone distribution per restart: the play is a property of the mount). A move of +a
    first raises o to +w/2, a move of −a first lowers it to −w/2; only the rest moves the mechanism. So the counter
    and the mechanism never differ by more than w/2 + w/2, however long the run, and a reversal costs up to w steps,
    as in the paper's dead-zone measurement (appendix B).

    :param mount_seed: the play is a property of the mount: with a seed, each axis' play is drawn once, here, and
        every restart finds the same mount (the same table from every start). Without one, every restart draws a new
        mount from the restart's random source (a family of tables, one per seeded reset).
    """

    counter_follows_mechanism = False

    def __init__(
        self, dead_zones: Sequence[DeadZoneDistribution], noise_factor: float, mount_seed: int | None = None
    ) -> None:
        super().__init__(dead_zones, noise_factor)
        n = len(self.dead_zones)
        self.mount_seed = mount_seed
        # The play per unit of noise factor (steps): N·d with d drawn once per mount.
        self._mount_draw = None if mount_seed is None else self._draw(np.random.default_rng(mount_seed))
        self.width_steps = np.zeros(n) if self._mount_draw is None else self.noise_factor * self._mount_draw
        self.lag_steps = self.width_steps / 2

    def restart(self, rng: np.random.Generator) -> None:
        """The play engaged in + (after the positioning move); a new mount drawn with ``rng`` if none is fixed."""
        draw = self._draw(rng) if self._mount_draw is None else self._mount_draw
        self.width_steps = self.noise_factor * draw
        self.lag_steps = self.width_steps / 2

    def lost_steps(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Steps taken up by the play on a reversal of direction."""
        a = np.asarray(command_steps, dtype=np.float64)
        half = self.width_steps / 2
        new_lag = np.clip(self.lag_steps + a, -half, half)
        lost = np.abs(new_lag - self.lag_steps)
        self.lag_steps = new_lag
        return lost

    def play_steps(self) -> list[float]:
        """Each axis' play w (steps): what ``fibercouple lab dead-zone`` measures and ``aligner.play_steps`` takes."""
        return [float(w) for w in self.width_steps]

    def state_dict(self) -> dict[str, Any]:
        """The play widths and positions, for a checkpoint."""
        return {"width_steps": self.width_steps.tolist(), "lag_steps": self.lag_steps.tolist()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        self.width_steps = np.asarray(state["width_steps"], dtype=np.float64)
        self.lag_steps = np.asarray(state["lag_steps"], dtype=np.float64)


@dataclass(frozen=True)
class StepSizeFigures:
    """How the steps of an open-loop stick-slip or screw actuator vary (relative to a nominal forward step).

    :param backward_ratio: a backward step's size over a forward one's (per axis, or one for all).
    :param spread: relative σ of a move's step size about the direction's (per move and axis).
    :param walk: relative σ per move of a slow random walk of the step size (load, temperature), kept within
        ``walk_bound`` of nominal.
    """

    backward_ratio: float | tuple[float, ...]
    spread: float
    walk: float
    walk_bound: float = 0.3


#: Defaults of ``testbed.actuator_model``: piezo-inertia mounts (a KIM101/TIM101 driving Polaris-K1S3P and
#: similar), whose steps differ forward and backward, and Picomotor screws (an 8742), whose step size varies by
#: ±20 % and more. Both are assumptions to be replaced by a table's own measurement (``testbed.step_*``).
STEP_SIZE_DEFAULTS: dict[str, StepSizeFigures] = {
    "inertia": StepSizeFigures(backward_ratio=0.9, spread=0.05, walk=0.002),
    "picomotor": StepSizeFigures(backward_ratio=0.9, spread=0.2, walk=0.005),
}


class StepSizeActuators:
    """Actuators without an encoder whose step size depends on the direction, varies per move and wanders slowly.

    The controller counts the commanded steps; the mechanism moves ``gain · |command|``, with gain = (1 forward,
    ``backward_ratio`` backward) × a slow factor (a bounded random walk, one step per move) × a per-move factor
    ``max(0, 1 + spread · N(0, 1))``. No step is lost and there is no play; the counter and the mechanism part
    by what the gains add up to, without bound, as on a piezo-inertia or Picomotor table (where the controller's
    counter means little over a day: neutral should follow the goal, ``reset.neutral = "follow"``).

    :param n_axes: the number of axes.
    :param figures: how the steps vary.
    """

    counter_follows_mechanism = False

    def __init__(self, n_axes: int, figures: StepSizeFigures) -> None:
        ratio = np.broadcast_to(np.asarray(figures.backward_ratio, dtype=np.float64), (n_axes,)).copy()
        if np.any(~np.isfinite(ratio)) or np.any(ratio <= 0):
            raise ValueError(f"step backward ratios {ratio.tolist()}: expected positive numbers")
        if not (figures.spread >= 0 and figures.walk >= 0 and 0 <= figures.walk_bound < 1):
            raise ValueError(f"step size figures {figures}: expected spread ≥ 0, walk ≥ 0 and a bound in [0, 1)")
        self.figures = figures
        self.backward_ratio = ratio
        self.slow = np.ones(n_axes)
        self._zeros = np.zeros(n_axes)

    def restart(self, rng: np.random.Generator) -> None:
        """The slow factor back to 1."""
        self.slow = np.ones_like(self.slow)

    def lost_steps(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """No step is lost: the size of each is what varies (:meth:`step_gain`)."""
        return self._zeros

    def step_gain(self, command_steps: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """This move's mechanism steps per counted step, per axis."""
        f = self.figures
        bound = f.walk_bound
        self.slow = np.clip(self.slow * np.exp(f.walk * rng.standard_normal(self.slow.size)), 1 - bound, 1 + bound)
        direction = np.where(np.asarray(command_steps) < 0, self.backward_ratio, 1.0)
        per_move = np.maximum(0.0, 1.0 + f.spread * rng.standard_normal(self.slow.size))
        return direction * self.slow * per_move

    def state_dict(self) -> dict[str, Any]:
        """The slow factor, for a checkpoint."""
        return {"slow": self.slow.tolist()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        self.slow = np.asarray(state["slow"], dtype=np.float64)


class StepLoss:
    """Random step loss: each move misses a random fraction ``f`` of its steps on each axis, unseen by the counter.

    ``f`` is drawn per move and axis from U(0, 2·m), m the axis' mean fraction, so the mean loss is m·|move| and
    its standard deviation m·|move|/√3. The missed steps are spread along the move (the mechanism moves
    ``1 − f`` of the way at every instant), unlike a dead zone, which is taken up first.

    :param mean_fraction: m per axis (0 ≤ m ≤ 0.5): the mean fraction of a move's steps that is lost.
    """

    def __init__(self, mean_fraction: Sequence[float] | NDArray[np.float64]) -> None:
        mean = np.asarray(mean_fraction, dtype=np.float64).reshape(-1)
        if np.any(~np.isfinite(mean)) or np.any(mean < 0) or np.any(mean > 0.5):
            raise ValueError(f"step loss fractions {mean.tolist()}: expected values in [0, 0.5]")
        self.mean_fraction = mean

    def fractions(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """The fraction of this move's steps that each axis loses."""
        return rng.uniform(0.0, 2.0 * self.mean_fraction)


def make_actuators(
    model: str,
    n_axes: int,
    noise_factor: float,
    dead_zones: Sequence[DeadZoneDistribution] | None,
    step_sizes: StepSizeFigures | None = None,
    mount_seed: int | None = None,
) -> ActuatorModel:
    """Build the actuator model named in the config (``dead_zone``, ``backlash``, ``inertia`` or ``picomotor``).

    :param step_sizes: for ``inertia`` and ``picomotor``: how the steps vary (default: :data:`STEP_SIZE_DEFAULTS`).
    :param mount_seed: for ``backlash``: the seed of the mounts' play (see :class:`BacklashActuators`).
    """
    if model in STEP_SIZE_DEFAULTS:
        return StepSizeActuators(n_axes, step_sizes or STEP_SIZE_DEFAULTS[model])
    if noise_factor == 0:
        return IdealActuators(n_axes)
    if dead_zones is None:
        if n_axes != len(paper_data.AXIS_NAMES):
            raise ValueError(
                f"testbed.noise_factor={noise_factor} on {n_axes} axes needs dead-zone data "
                "(testbed.dead_zone_files): the paper's figures cover 4 axes"
            )
        dead_zones = paper_dead_zones()
    if len(dead_zones) != n_axes:
        raise ValueError(f"{len(dead_zones)} dead-zone distributions given for {n_axes} axes")
    if model == "dead_zone":
        return DeadZoneActuators(dead_zones, noise_factor)
    if model == "backlash":
        return BacklashActuators(dead_zones, noise_factor, mount_seed)
    raise ValueError(f"testbed.actuator_model={model!r}: expected 'dead_zone', 'backlash', 'inertia' or 'picomotor'")
