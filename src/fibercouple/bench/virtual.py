"""The virtual testbed: the optics model behind the :class:`~fibercouple.bench.protocol.Bench` protocol.

The controller counters and the true mechanical positions are separate state: the actuator model decides how much
of each commanded move the mechanism loses, and whether the counter follows the mechanism (the paper's action-noise
model) or counts the full command (backlash on the real, encoder-less table). The coupling efficiency depends on
the true positions only. Random step loss (missed steps the counter still counts) and a drift of the optimum, linear
and as a random walk, make it behave like a table over days. Time is simulated: a move lasts
``move_overhead_s + max|steps| · move_time_per_step_s`` (by default a 6000-step move takes 1.3 s, the median step
time of the paper's lab), so time-to-couple can be reported in seconds; :meth:`VirtualBench.wait` lets simulated time
pass without a move (a day of drift takes seconds). With ``real_time_factor`` > 0 a move also takes wall time (its
simulated duration times the factor), so that what runs while the motors move — the asynchronous learner — is tested
without a table.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fibercouple.bench.protocol import MoveResult
from fibercouple.errors import BenchClosedError, EmergencyStopError
from fibercouple.optics.actuators import ActuatorModel, IdealActuators, StepLoss
from fibercouple.optics.cavity import (
    SCAN_START_FSR,
    CavityCoupling,
    bowed,
    matching_from_trace,
    reduce_trace,
)
from fibercouple.optics.coupling import Coupling

if TYPE_CHECKING:
    from fibercouple.bench.randomize import TestbedDraw, TestbedRandomizer

#: A cavity's scanned trace: its samples over one free spectral range, and how far from where a straight ramp puts
#: HG00 its peak is taken for it (FSR; lab.scope.hg00_tolerance_fsr's default).
TRACE_SAMPLES, TRACE_TOLERANCE_FSR = 1024, 0.01


class VirtualBench:
    """A simulated fiber-coupling bench.

    :param coupling: the coupling model (positions → efficiency).
    :param start_steps: initial counter and true positions of every axis (steps).
    :param axis_names: one name per axis.
    :param actuators: the actuator imprecision model; ideal when omitted.
    :param in_motion_samples: m, the number of efficiency samples along each move, both ends included (≥ 2).
    :param meter_noise_relative: relative σ of the Gaussian noise on every reading (0 = exact).
    :param optimum_offset_steps: initial misalignment of the optimum (steps).
    :param drift_steps_per_s: drift of the optimum (steps per simulated second).
    :param drift_random_walk_steps: σ of a random walk of the optimum per axis (steps per √s of simulated time): over
        t seconds the optimum wanders by N(0, σ²·t) on each axis, beside the linear drift.
    :param step_loss: random missed steps; none = every step the actuator model passes moves the mechanism.
    :param move_overhead_s: duration of any move besides travel (s).
    :param move_time_per_step_s: travel time per step of the longest move (s).
    :param moves_in_turns: the axes move one after another (a KIM101, an 8742): the travel is the sum of the axes'.
    :param rng: the random source for actuator noise and meter noise.
    :param real_time_factor: wall seconds per simulated second of a move (0: moves take no wall time; 1: real time;
        0.1: ten times faster). A stop during the wait ends the move before the mechanism went anywhere.
    :param randomizer: draws a testbed for every episode (domain randomisation, ``testbed.randomize``), from a random
        source of its own (:meth:`seed_variation`) so that a bench without one draws exactly what it drew before.
    :param trace_noise: a cavity's detector σ on its scanned trace (:meth:`trace`), in units of full transmission.
    :param trace_bow: the bow β of its ramp (``fibercouple.optics.cavity.bowed``).
    :param read_from_trace: a cavity's every reading is the HG00 share read off a fresh trace, as a table with a scope
        reads it (its noise the trace's, not ``meter_noise_relative``), instead of the optics' share.
    """

    def __init__(
        self,
        coupling: Coupling,
        start_steps: ArrayLike,
        axis_names: Sequence[str],
        *,
        actuators: ActuatorModel | None = None,
        in_motion_samples: int = 10,
        meter_noise_relative: float = 0.0,
        optimum_offset_steps: ArrayLike | None = None,
        drift_steps_per_s: ArrayLike | None = None,
        drift_random_walk_steps: ArrayLike | None = None,
        step_loss: StepLoss | None = None,
        move_overhead_s: float = 0.3,
        move_time_per_step_s: float = 1.0 / 6000.0,
        moves_in_turns: bool = False,
        rng: np.random.Generator | None = None,
        real_time_factor: float = 0.0,
        randomizer: TestbedRandomizer | None = None,
        trace_noise: float = 0.0,
        trace_bow: float = 0.0,
        read_from_trace: bool = False,
    ) -> None:
        n = coupling.n_axes
        self.randomizer = randomizer
        self._variation_rng = np.random.default_rng(0)
        self.draw: TestbedDraw | None = None
        self.episodes_on_draw = 0  # episodes begun on the current draw (testbed.randomize.episodes_per_table)
        self.coupling = coupling
        self._axis_names = tuple(axis_names)
        self._start = np.asarray(start_steps, dtype=np.int64).reshape(-1)
        if len(self._axis_names) != n or self._start.size != n:
            raise ValueError(f"the coupling model has {n} axes; axis_names and start_steps must have {n} entries")
        if in_motion_samples < 2:
            raise ValueError(f"in_motion_samples={in_motion_samples}: expected ≥ 2 (both ends of the move)")
        self.actuators = actuators if actuators is not None else IdealActuators(n)
        self.meter_noise_relative = float(meter_noise_relative)
        self._initial_offset = (
            np.zeros(n) if optimum_offset_steps is None else np.asarray(optimum_offset_steps, dtype=np.float64)
        )
        self.drift_steps_per_s = None if drift_steps_per_s is None else np.asarray(drift_steps_per_s, dtype=np.float64)
        self.drift_random_walk_steps = (
            None if drift_random_walk_steps is None else np.asarray(drift_random_walk_steps, dtype=np.float64)
        )
        if self.drift_random_walk_steps is not None and np.any(self.drift_random_walk_steps < 0):
            raise ValueError(f"drift_random_walk_steps={self.drift_random_walk_steps.tolist()}: expected values ≥ 0")
        self.step_loss = step_loss
        self.move_overhead_s = float(move_overhead_s)
        self.move_time_per_step_s = float(move_time_per_step_s)
        self.moves_in_turns = bool(moves_in_turns)
        self._fractions = np.linspace(0.0, 1.0, in_motion_samples)[:, None]
        if not (np.isfinite(real_time_factor) and real_time_factor >= 0):
            raise ValueError(f"real_time_factor={real_time_factor!r}: expected a number ≥ 0")
        self.real_time_factor = float(real_time_factor)
        self.trace_noise = float(trace_noise)
        self.trace_bow = float(trace_bow)
        if read_from_trace and not isinstance(coupling, CavityCoupling):
            raise ValueError("read_from_trace needs a cavity's coupling (testbed.model = 'cavity')")
        self.read_from_trace = bool(read_from_trace)
        self._closed = False
        self._stop_event = threading.Event()
        self.restart(rng if rng is not None else np.random.default_rng())

    # -- state -------------------------------------------------------------------------------------------------
    def restart(self, rng: np.random.Generator) -> None:
        """Back to the start positions, time 0 and the initial misalignment, with a new random source."""
        self.rng = rng
        self._counter = self._start.copy()
        self._true = self._start.astype(np.float64)
        self._offset = self._initial_offset.copy()
        self._time_s = 0.0
        self.actuators.restart(rng)

    def state_dict(self) -> dict[str, Any]:
        """Counters, true positions, clock, misalignment, actuator state, random state and the episode's draw."""
        return {
            "counter_steps": self._counter.tolist(),
            "true_steps": self._true.tolist(),
            "offset_steps": self._offset.tolist(),
            "time_s": self._time_s,
            "rng": self.rng.bit_generator.state,
            "actuators": self.actuators.state_dict(),
            "variation": None
            if self.randomizer is None
            else {
                "rng": self._variation_rng.bit_generator.state,
                "draw": self.draw,
                "episodes_on_draw": self.episodes_on_draw,
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        self._counter = np.asarray(state["counter_steps"], dtype=np.int64)
        self._true = np.asarray(state["true_steps"], dtype=np.float64)
        self._offset = np.asarray(state["offset_steps"], dtype=np.float64)
        self._time_s = float(state["time_s"])
        self.rng.bit_generator.state = state["rng"]
        variation = state.get("variation")  # none in a checkpoint of a bench that did not vary
        if variation is not None and self.randomizer is not None:
            self._variation_rng.bit_generator.state = variation["rng"]
            self.draw = variation["draw"]
            self.episodes_on_draw = int(variation.get("episodes_on_draw", 1))
            if self.draw is not None:
                self.randomizer.apply(self, self.draw, misalign=False)  # the saved offset has drifted since
                self.rng.bit_generator.state = state["rng"]  # (a mount drawn anew drew its play from it)
        # After the draw, which may have changed the actuator model: the state saved is of the one drawn.
        self.actuators.load_state_dict(state["actuators"])

    # -- a testbed per episode (domain randomisation) -----------------------------------------------------------
    @property
    def varies(self) -> bool:
        """Whether each episode runs on a testbed drawn anew (``testbed.randomize``)."""
        return self.randomizer is not None

    def seed_variation(self, rng: np.random.Generator) -> None:
        """The random source of the testbed draws; the next episode begins on a new draw."""
        self._variation_rng = rng
        self.draw = None

    def new_episode(self) -> dict[str, Any] | None:
        """An episode begins: with a randomiser, the testbed it runs on; returns the draw (None without).

        A new testbed is drawn (and the bench becomes it) every ``episodes_per_table`` episodes; in between, the
        episodes go on on the last one, where the drift and the mechanism left it. ``episode_on_table`` in the
        returned draw counts from 0, the episode of the draw.
        """
        if self.randomizer is None:
            return None
        if self.draw is None or self.episodes_on_draw >= self.randomizer.cfg.episodes_per_table:
            self.draw = self.randomizer.draw(self._variation_rng)
            self.randomizer.apply(self, self.draw)
            self.episodes_on_draw = 0
        self.episodes_on_draw += 1
        info = {**self.draw.as_info(), "episode_on_table": self.episodes_on_draw - 1}
        play = getattr(self.actuators, "play_steps", None)
        if callable(play):
            info["play_steps"] = play()  # the mounts' play, what a lab that measured it would tell its aligner
        return info

    # -- the Bench protocol --------------------------------------------------------------------------------------
    @property
    def axis_names(self) -> tuple[str, ...]:
        """The axis names, in the order of every step vector."""
        return self._axis_names

    @property
    def n_axes(self) -> int:
        """The number of axes."""
        return len(self._axis_names)

    def positions_steps(self) -> NDArray[np.int64]:
        """The controller counters (steps); they differ from the true positions under backlash."""
        return self._counter.copy()

    def true_positions_steps(self) -> NDArray[np.float64]:
        """Where the mechanism really is (steps); unknown on a real table."""
        return self._true.copy()

    def time_s(self) -> float:
        """The simulated clock (s)."""
        return self._time_s

    def misalign(self, offset_steps: ArrayLike) -> None:
        """Shift the optimum to ``offset_steps`` from its calibrated centre (misalignment, shifted-means test)."""
        offset = np.asarray(offset_steps, dtype=np.float64)
        if offset.shape != self._offset.shape:
            raise ValueError(f"offset_steps needs {self.n_axes} entries, got shape {offset.shape}")
        self._offset = offset.copy()

    def rehome(self) -> None:
        """The mechanism where the counters say it is: a table drawn anew, with other actuators, starts agreeing."""
        self._true = self._counter.astype(np.float64)

    def optimum_steps(self) -> NDArray[np.float64]:
        """Where the peak currently is (true positions, steps)."""
        return self.coupling.optimum_steps(self._offset)

    def _measure(self, efficiency: NDArray[np.float64] | float) -> NDArray[np.float64]:
        value = np.asarray(efficiency, dtype=np.float64)
        if self.meter_noise_relative > 0:
            value = value * (1.0 + self.meter_noise_relative * self.rng.standard_normal(value.shape))
        return value

    def _axis_fractions(self, magnitude: NDArray[np.int64]) -> NDArray[np.float64]:
        """How far each axis is along its move at each in-motion sample: together, or one axis after another."""
        if not self.moves_in_turns or magnitude.sum() == 0:
            return self._fractions
        total = float(magnitude.sum())
        ends = np.cumsum(magnitude) / total
        starts = ends - magnitude / total
        spans = np.where(magnitude > 0, ends - starts, 1.0)
        return np.clip((self._fractions - starts) / spans, 0.0, 1.0)

    def trace(self, samples: int = TRACE_SAMPLES) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A cavity's scanned transmission where the mechanisms are: (detuning from HG00 in FSR, signal).

        :raises TypeError: the coupling is not a cavity's (only ``testbed.model = "cavity"`` has a trace).
        """
        if not isinstance(self.coupling, CavityCoupling):
            raise TypeError("only a cavity's coupling (testbed.model = 'cavity') has a scanned trace")
        return self._trace_at(self._true, self._offset, samples)

    def _trace_at(
        self, true_steps: NDArray[np.float64], offset_steps: NDArray[np.float64], samples: int = TRACE_SAMPLES
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        assert isinstance(self.coupling, CavityCoupling)
        share = np.arange(samples) / samples
        detuning = SCAN_START_FSR + share  # where a straight ramp would be: what the trace is read against
        signal = self.coupling.transmission_at(true_steps, SCAN_START_FSR + bowed(share, self.trace_bow), offset_steps)
        if self.trace_noise > 0:
            signal = signal + self.rng.normal(0.0, self.trace_noise, samples)
        return detuning, signal

    def _read(self, true_steps: NDArray[np.float64], offset_steps: NDArray[np.float64]) -> NDArray[np.float64]:
        """The efficiency readings at ``true_steps`` (one row per reading): the meter's, or read off the trace."""
        if not self.read_from_trace:
            return self._measure(self.coupling.efficiency(true_steps, offset_steps))
        assert isinstance(self.coupling, CavityCoupling)
        finesse = self.coupling.optics.cavity.finesse
        rows = np.atleast_2d(true_steps)
        offsets = np.broadcast_to(offset_steps, rows.shape)
        shares = [
            matching_from_trace(*self._trace_at(x, o), finesse, self._trace_floor, TRACE_TOLERANCE_FSR)
            for x, o in zip(rows, offsets, strict=True)
        ]
        return np.asarray(shares, dtype=np.float64).reshape(np.shape(true_steps)[:-1])

    @property
    def _trace_floor(self) -> float:
        """Peaks below five times the detector's σ are its noise."""
        return max(5 * self.trace_noise, 1e-3)

    def trace_observation(self, bins: int) -> NDArray[np.float32]:
        """A fresh trace in ``bins`` bins over the sum of its peaks (``fibercouple.optics.cavity.reduce_trace``).

        Peaks below five times the detector's σ are its noise.
        """
        assert isinstance(self.coupling, CavityCoupling)
        detuning, signal = self.trace()
        return reduce_trace(detuning, signal, bins, self.coupling.optics.cavity.finesse, self._trace_floor)

    def read_power(self) -> float:
        """One settled efficiency reading (with the meter noise)."""
        self._check_open()
        return float(self._read(self._true, self._offset))

    def move(self, steps: NDArray[np.int64]) -> MoveResult:
        """Move every axis by ``steps`` (simulated: the clock advances by the move's duration)."""
        self._check_open()
        if self._stop_event.is_set():
            raise EmergencyStopError("the virtual bench is stopped: no move is made until clear_stop() is called")
        command = np.asarray(steps, dtype=np.int64)
        if command.shape != self._counter.shape:
            raise ValueError(f"a move needs {self.n_axes} integer steps, got shape {command.shape}")
        magnitude = np.abs(command)
        travel = float(magnitude.sum() if self.moves_in_turns else magnitude.max(initial=0))
        duration = self.move_overhead_s + travel * self.move_time_per_step_s
        if self.real_time_factor > 0 and self._stop_event.wait(self.real_time_factor * duration):
            raise EmergencyStopError("the virtual bench was stopped during a move; the move was not made")
        lost = self.actuators.lost_steps(command, self.rng)
        # The lost steps are taken up first (dead zone, play), then the mechanism follows the counter, short of the
        # steps it misses at random (step loss, spread along the move).
        moved = np.maximum(self._axis_fractions(magnitude) * magnitude - lost, 0.0)
        gain = self.actuators.step_gain(command, self.rng)
        if gain is not None:  # steps longer or shorter than nominal (piezo-inertia, Picomotor)
            moved = moved * gain
        if self.step_loss is not None:
            moved = moved * (1.0 - self.step_loss.fractions(self.rng))
        path = self._true + np.sign(command) * moved
        times = self._fractions[:, 0] * duration
        offsets = self._drifted_offsets(times)
        in_motion = self._read(path, offsets)
        self._true = path[-1]
        self._offset = np.array(offsets[-1], dtype=np.float64)
        if self.actuators.counter_follows_mechanism:
            # The counter follows what the actuator model passed on (the paper's action noise), not the steps
            # missed at random: those the controller never learns of.
            self._counter = self._counter + np.sign(command) * np.rint(np.maximum(magnitude - lost, 0.0)).astype(
                np.int64
            )
        else:
            self._counter = self._counter + command
        self._time_s += duration
        settled = float(self._read(self._true, self._offset))
        return MoveResult(
            in_motion=in_motion,
            settled=settled,
            duration_s=duration,
            positions_steps=self._counter.copy(),
            sample_times_s=times,
        )

    def wait(self, duration_s: float) -> float:
        """Let ``duration_s`` seconds of simulated time pass without a move (the optimum drifts); returns the clock."""
        self._check_open()
        if not (np.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s={duration_s!r}: expected a finite number of seconds ≥ 0")
        self._offset = np.array(self._drifted_offsets(np.array([0.0, float(duration_s)]))[-1], dtype=np.float64)
        self._time_s += float(duration_s)
        return self._time_s

    def _drifted_offsets(self, times: NDArray[np.float64]) -> NDArray[np.float64]:
        """The optimum's offset at ``times`` (s from now, increasing from 0): linear drift plus the random walk.

        Without drift this is the current offset itself (one row), so a move draws no random numbers for it.
        """
        if self.drift_steps_per_s is None and self.drift_random_walk_steps is None:
            return self._offset[None, :]
        offsets = np.repeat(self._offset[None, :], times.size, axis=0)
        if self.drift_steps_per_s is not None:
            offsets = offsets + times[:, None] * self.drift_steps_per_s
        if self.drift_random_walk_steps is not None:
            dt = np.diff(times, prepend=times[0])
            kicks = np.sqrt(dt)[:, None] * self.drift_random_walk_steps * self.rng.standard_normal(offsets.shape)
            offsets = offsets + np.cumsum(kicks, axis=0)
        return offsets

    def stop(self) -> None:
        """Refuse every move until :meth:`clear_stop`, like the table; a real-time move in flight ends at once."""
        self._stop_event.set()

    @property
    def stopped(self) -> bool:
        """Whether :meth:`stop` was called and not cleared."""
        return self._stop_event.is_set()

    def clear_stop(self) -> None:
        """Accept moves again after :meth:`stop`."""
        self._stop_event.clear()

    def close(self) -> None:
        """Refuse every further use."""
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise BenchClosedError("the virtual bench is closed")
