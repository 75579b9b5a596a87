"""The real table behind the :class:`~fibercouple.bench.protocol.Bench` protocol.

A move starts every axis at once, samples the fiber meter in a background thread while any axis moves (with
timestamps), waits until all report stopped, then takes one settled reading — so P_ave, P_max and x_max are real
(the paper's lab code never observed them: SPEC §2.3). Efficiency is fiber power over the input power, which the
reference meter measures through the calibration ``P_input = a·P_ref + b``. Every reading first passes the laser
check (:mod:`fibercouple.bench.lab.laser`). A query that fails is retried with a doubling back-off; a controller that
stays silent, or a move that does not finish in time, stops every axis and raises :class:`DeviceError`.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, wait
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.lab.devices.base import Actuator, PowerMeter
from fibercouple.bench.lab.devices.errors import DeviceError, IdentityError
from fibercouple.bench.lab.devices.powermeter import is_power
from fibercouple.bench.lab.kinds import check_actuators, controller_groups, open_controller
from fibercouple.bench.lab.laser import LaserSuspender
from fibercouple.bench.lab.timing import move_time_limit_s
from fibercouple.bench.protocol import MoveResult
from fibercouple.config import LabConfig, MeterConfig
from fibercouple.errors import BenchClosedError, EmergencyStopError
from fibercouple.locks import ProcessLock, lock_dir
from fibercouple.optics.cavity import reduce_trace

T = TypeVar("T")
#: The longest wait between two retries (s): the doubling stops there, so that retries end in bounded time.
RETRY_WAIT_MAX_S = 5.0


class LabBench:
    """The table: actuators (one per axis, in order), the fiber and the reference meter.

    :param on_event: receives (kind, sentence) for pauses, retries and stops (the trainer logs them).
    """

    def __init__(
        self,
        actuators: Sequence[Actuator],
        fiber: PowerMeter,
        reference: PowerMeter,
        cfg: LabConfig,
        on_event: Callable[[str, str], None] | None = None,
        locks: Sequence[ProcessLock] = (),
    ) -> None:
        """See the class docstring; ``locks`` are the table's locks, released by :meth:`close`."""
        self.actuators = list(actuators)
        self._locks = list(locks)
        self.fiber = fiber
        # A cavity's scope reads the mode-matching itself (a ratio of its trace's peaks): no input power divides it.
        self._fiber_is_efficiency = bool(getattr(fiber, "gives_efficiency", False))
        self.reference = reference
        self.cfg = cfg
        self.on_event = on_event or (lambda kind, message: None)
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._closed = False
        self._unreachable: set[str] = set()  # controllers whose stop failed since they last answered (reported once)
        # The first failure decided (an instrument failed all its retries): the queries in flight beside it end at
        # their next failure with this same error instead of retrying on, so that it is the last thing said and the
        # one the user reads. Cleared by clear_stop.
        self._decided: DeviceError | None = None
        self._in_move = False
        # Counters read back after the last move. Nothing else moves the axes between moves, so the guard's check
        # before the next move can use them instead of four more queries; any doubt (a stop, an error) clears them.
        self._positions: NDArray[np.int64] | None = None
        self._step_rates: list[float] | None = None  # each axis's step rate (steps/s), read at the first move
        self.laser = LaserSuspender(
            lambda: self._retry(self.reference.label, "reading", self.reference.read_w),
            cfg.laser_min_reference_w,
            cfg.laser_resume_reference_w,
            cfg.laser_settle_s,
            cfg.laser_poll_s,
            cfg.laser_timeout_s,
            report=lambda kind, message: self.on_event(kind, message),
        )
        self.sample_rate_hz: list[float] = []  # in-motion readings per second, per move (for benchmarks)
        # Each instrument has its own connection (and pylablib's 3 ms write cool-down): query them side by side.
        self._pool = ThreadPoolExecutor(max_workers=len(self.actuators) + 1, thread_name_prefix="instrument")

    # -- the Bench protocol ------------------------------------------------------------------------------------
    @property
    def axis_names(self) -> tuple[str, ...]:
        """The axes, in the order of ``lab.actuators``."""
        return tuple(a.name for a in self.actuators)

    def time_s(self) -> float:
        """Seconds since the bench was opened (wall time)."""
        return time.monotonic() - self._t0

    def positions_steps(self) -> NDArray[np.int64]:
        """The controller counters (steps), read back after the last move."""
        self._check_open()
        if self._positions is None:
            self._positions = self._read_positions()
        return self._positions.copy()

    def poll_positions(self) -> NDArray[np.int64]:
        """Ask every controller for its counter now (steps): a frozen one fails here, after its retries."""
        self._check_open()
        self._positions = self._read_positions()
        return self._positions.copy()

    def _read_positions(self) -> NDArray[np.int64]:
        return self._collect_positions(self._submit_positions())

    def _submit_positions(self) -> list[Future[int]]:
        return self._submit_each(self.actuators, "position query", lambda a: a.position())

    @staticmethod
    def _collect_positions(futures: list[Future[int]]) -> NDArray[np.int64]:
        return np.array([f.result() for f in futures], dtype=np.int64)

    def _submit_each(self, actuators: Sequence[Actuator], what: str, fn: Callable[[Actuator], T]) -> list[Future[T]]:
        return [self._pool.submit(self._retry, a.label, what, lambda a=a: fn(a)) for a in actuators]

    def _each(self, actuators: Sequence[Actuator], what: str, fn: Callable[[Actuator], T]) -> list[T]:
        """``fn`` on every actuator at once (each with its retries); the first failure is raised."""
        return [f.result() for f in self._submit_each(actuators, what, fn)]

    def input_power_w(self, reference_w: float) -> float:
        """The laser power at the fiber (W) for a reference reading, by the calibration P_input = a·P_ref + b."""
        return self.cfg.calibration_slope * reference_w + self.cfg.calibration_offset_w

    def _norm_w(self, reference_w: float) -> float:
        """What a fiber reading is divided by: the input power, or 1 for a signal that is an efficiency already."""
        return 1.0 if self._fiber_is_efficiency else self.input_power_w(reference_w)

    def efficiency_of(self, fiber_w: float, reference_w: float) -> float:
        """The efficiency of a fiber reading beside a reference reading (a cavity's scope: its reading itself)."""
        return fiber_w / self._norm_w(reference_w)

    @property
    def unit(self) -> str:
        """What a fiber reading is, for messages: `` W``, or nothing for a scope's mode-matching."""
        return "" if self._fiber_is_efficiency else " W"

    def trace_observation(self, bins: int) -> NDArray[np.float32]:
        """A cavity's last trace (the scope's, from the last reading) in ``bins`` bins over the sum of its peaks.

        :raises TypeError: the table has no scope (``[lab.scope]``).
        """
        last = getattr(self.fiber, "last_trace", None)
        scope = getattr(self.fiber, "cfg", None)
        if last is None or scope is None:
            raise TypeError("env.obs_trace_bins needs a cavity's scope on the table ([lab.scope]), which has a trace")
        return reduce_trace(scope.detuning_fsr(last.times_s), last.volts, bins, scope.finesse, scope.floor_v)

    def read_power(self) -> float:
        """One settled efficiency reading: fiber power over the calibrated input power (after the laser check)."""
        self._check_open()
        reference = self.laser.check()
        return self.efficiency_of(self.read_fiber_w(), reference)

    def move(self, steps: NDArray[np.int64]) -> MoveResult:
        """Move every axis by ``steps`` at once, sampling the fiber meter until all have stopped.

        Then one settled reading follows; a stop during the move raises :class:`EmergencyStopError`. If the laser
        failed during the move (the reference meter is sampled alongside), the run pauses until it is back, the
        in-motion samples are dropped and the settled reading is taken again: the step's observation is then the
        power before and after the move, both with the laser on.
        """
        command = np.asarray(steps, dtype=np.int64)
        if command.shape != (len(self.actuators),):
            raise ValueError(f"a move needs {len(self.actuators)} integer steps, got shape {command.shape}")
        self._check_open()
        if self._stop.is_set():
            raise EmergencyStopError("the table is stopped: no move is sent until clear_stop() is called")
        time_limit_s = self.move_time_limit_s(command)
        before, norm = self._reading_with_the_laser_on()
        fiber_samples: list[tuple[float, float]] = []
        laser_off_during_move = threading.Event()
        sampling = threading.Event()
        sampling.set()

        def sample_fiber() -> None:
            while sampling.is_set():
                with contextlib.suppress(DeviceError):  # a missed reading during a move is not fatal
                    watts = self.fiber.read_w()
                    if is_power(watts):  # NaN and over-range are not powers: dropped
                        fiber_samples.append((time.monotonic(), watts))
                if self.cfg.sample_period_s:
                    time.sleep(self.cfg.sample_period_s)

        def watch_laser() -> None:
            while sampling.is_set():
                with contextlib.suppress(DeviceError):  # a missed reply is not a laser failure
                    if not self.laser.is_on(self.reference.read_w()):
                        laser_off_during_move.set()
                time.sleep(max(self.cfg.sample_period_s, 0.002))

        start = time.monotonic()
        self._in_move = True
        self._positions = None
        samplers = [
            threading.Thread(target=sample_fiber, name="fiber-sampler", daemon=True),
            threading.Thread(target=watch_laser, name="laser-watch", daemon=True),
        ]
        try:
            for thread in samplers:
                thread.start()
            moving = [(a, int(n)) for a, n in zip(self.actuators, command, strict=True) if n != 0]
            # A write only: never retried, a repeat would move twice.
            for future in [self._pool.submit(a.move_by, n) for a, n in moving]:
                future.result()
            self._wait_until_stopped(command, start, time_limit_s)
        except BaseException:
            self.stop_all()
            raise
        finally:
            sampling.clear()
            for thread in samplers:
                if thread.ident is not None:  # a stop can land while the threads start: only started ones end
                    thread.join(timeout=5)
            self._in_move = False
        duration = time.monotonic() - start
        if self.cfg.settle_s:
            time.sleep(self.cfg.settle_s)
        # The counters are read back while the settled reading is taken.
        position_futures = self._submit_positions()
        pauses = self.laser.pauses
        settled_w, settled_norm = self._reading_with_the_laser_on()
        settled = settled_w / settled_norm
        settled_at = time.monotonic() - start
        self._positions = self._collect_positions(position_futures)
        self.sample_rate_hz.append(len(fiber_samples) / duration if duration > 0 else 0.0)
        if laser_off_during_move.is_set() or self.laser.pauses != pauses:
            self.on_event(
                "laser_during_move",
                "the laser failed during a move: its in-motion samples were dropped and the power after the move "
                "was read again with the laser on",
            )
            fiber_samples.clear()
        times = np.array([0.0] + [t - start for t, _ in fiber_samples] + [settled_at])
        in_motion = np.array([before / norm] + [w / norm for _, w in fiber_samples] + [settled])
        return MoveResult(
            in_motion=in_motion,
            settled=float(settled),
            duration_s=duration,
            positions_steps=self._positions.copy(),
            sample_times_s=times,
        )

    def _reading_with_the_laser_on(self) -> tuple[float, float]:
        """A fiber reading (W) and the input power (W), taken side by side while the laser is on.

        A pause is not a step: after one, the fiber reading taken while the laser was off is taken again.
        """
        pauses = self.laser.pauses
        fiber_future = self._pool.submit(self.read_fiber_w)
        reference = self.laser.check()
        fiber_w = fiber_future.result()
        if self.laser.pauses != pauses:
            fiber_w = self.read_fiber_w()
        return fiber_w, self._norm_w(reference)

    def read_efficiency(self) -> tuple[float, float, float]:
        """One reading of each meter: the fiber's (W), the reference's (W) and the efficiency they give."""
        fiber_w = self.read_fiber_w()
        reference_w = self.reference.read_w()
        return fiber_w, reference_w, self.efficiency_of(fiber_w, reference_w)

    def read_fiber_w(self) -> float:
        """One fiber reading (W), retried like a failed query when the meter answers NaN or over-range."""

        def read() -> float:
            watts = self.fiber.read_w()
            if not is_power(watts):
                raise DeviceError(self.fiber.label, f"read {watts!r}, which is not a power (NaN or over range)")
            return watts

        return self._retry(self.fiber.label, "reading", read)

    def move_time_limit_s(self, command: NDArray[np.int64]) -> float:
        """How long ``command`` may take before it is stopped (:func:`~.timing.move_time_limit_s`)."""
        if self._step_rates is None:  # the controllers' own step rates, read once
            self._step_rates = [s.max_velocity_steps_per_s for s in self._each(self.actuators, "speed query",
                                                                                 lambda a: a.settings())]  # fmt: skip
        return move_time_limit_s(command, self._step_rates, self.cfg.move_timeout_s)

    def _wait_until_stopped(self, command: NDArray[np.int64], start: float, time_limit_s: float) -> None:
        pending = [a for a, n in zip(self.actuators, command, strict=True) if n != 0]
        while pending:
            if self._stop.is_set():
                self.stop_all()
                raise EmergencyStopError(
                    "stopped during a move: every axis was told to stop, and the move did not complete"
                )
            if time.monotonic() - start > time_limit_s:
                self.stop_all()
                limit = f"{time_limit_s:g} s (lab.move_timeout_s={self.cfg.move_timeout_s:g} s, or twice the travel)"
                raise DeviceError(", ".join(a.label for a in pending),
                                  f"the move did not finish within {limit}; every axis was told to stop")  # fmt: skip
            still = self._each(pending, "status query", lambda a: a.is_moving())
            pending = [a for a, m in zip(pending, still, strict=True) if m]
            if pending:
                time.sleep(self.cfg.poll_period_s)

    def stop(self) -> None:
        """Stop every axis now. Safe from a signal handler: during a move the move loop sends the stops."""
        self._stop.set()
        if not self._in_move:
            self.stop_all()

    def clear_stop(self) -> None:
        """Accept moves again after :meth:`stop` (and retry failed queries again after a decided failure)."""
        self._stop.clear()
        self._decided = None

    def stop_all(self) -> None:
        """Send a stop to every axis now; a failure is reported once per axis, and the others are still stopped.

        A table that has gone (unplugged, powered off) fails every stop of every retry: one line per controller
        says so, not one per attempt.
        """
        self._positions = None
        for actuator in self.actuators:
            try:
                actuator.stop()
            except DeviceError as err:  # keep stopping the others
                if actuator.label not in self._unreachable:
                    self._unreachable.add(actuator.label)
                    self.on_event("stop_failed", f"{err}; the other axes are still told to stop")

    def close(self) -> None:
        """Stop every axis and release every instrument (a second call does nothing)."""
        if self._closed:
            return
        self._closed = True
        self.stop_all()
        # Closing a KST101 takes a few hundred ms: close them side by side.
        wait([self._pool.submit(actuator.close) for actuator in self.actuators])
        self.fiber.close()
        self.reference.close()
        self._pool.shutdown(wait=False)
        for lock in self._locks:
            lock.release()

    # -- helpers -----------------------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise BenchClosedError("the table's connections are closed; nothing can move any more")

    def _retry(self, label: str, what: str, fn: Callable[[], T]) -> T:
        delay = self.cfg.retry_backoff_s
        for attempt in range(self.cfg.retries + 1):
            try:
                result = fn()
            except DeviceError as err:
                decided = self._decided
                if decided is not None:  # decided elsewhere: no retries, nothing more said, the same error
                    raise decided from None
                if attempt == self.cfg.retries:
                    self._decided = DeviceError(
                        label, f"{what} failed {attempt + 1} times (last: {_detail(err)}); every axis was told to stop"
                    )
                    self.stop_all()  # whatever failed, nothing moves on without it
                    raise self._decided from None
                self.on_event("retry", f"{label}: {what} failed ({_detail(err)}); retrying in {delay:g} s")
                time.sleep(delay)
                delay = min(2 * delay, RETRY_WAIT_MAX_S)
            else:
                # An answer proves the device is there (a stop is a write only and proves nothing): a later failed
                # stop of it is news again.
                self._unreachable.discard(label)
                return result
        raise AssertionError("unreachable")


def _detail(err: DeviceError) -> str:
    """What went wrong, without the device's name (the sentence around it names the device already)."""
    detail = err.detail
    prefix = "failed: "
    return detail.split(prefix, 1)[1] if prefix in detail else detail


def open_lab_bench(cfg: LabConfig, on_event: Callable[[str, str], None] | None = None) -> LabBench:
    """Connect every device of ``cfg``; on any failure close what was opened and raise."""
    from fibercouple.bench.lab.devices.powermeter import VisaPowerMeter
    from fibercouple.bench.lab.devices.scope import VisaScope

    check_actuators(cfg)
    locks = lock_table(cfg)
    assert (cfg.fiber_meter is not None or cfg.scope is not None) and cfg.reference_meter is not None
    meters = [("fiber", cfg.fiber_meter), ("reference", cfg.reference_meter)]
    scope = cfg.scope

    def open_meter(name: str, m: MeterConfig | None) -> PowerMeter:
        if m is None:  # the signal is a cavity's trace
            assert scope is not None
            return VisaScope(scope, cfg.wavelength_nm, cfg.io_timeout_s)
        return VisaPowerMeter(
            name,
            m.resource,
            m.serial,
            m.expected_model,
            cfg.wavelength_nm,
            cfg.io_timeout_s,
            kind=m.kind,
            query=m.query,
            setup=tuple(m.setup),
            scale=m.scale,
            offset=m.offset,
            valid_range=(m.valid_min, m.valid_max),
        )

    controllers = controller_groups(cfg)
    # Each controller has its own connection, and a Kinesis cube takes a few hundred ms to open: open them side by
    # side. A reply lost while connecting is retried like any other (a connection that cannot be made at all, too).
    with ThreadPoolExecutor(max_workers=len(controllers) + 2, thread_name_prefix="open") as pool:
        futures: list[Future[Any]] = [
            pool.submit(
                _open_with_retries,
                cfg,
                on_event,
                lambda axes=axes: open_controller(axes, cfg.io_timeout_s, cfg.retries),
            )
            for axes in controllers
        ] + [
            pool.submit(_open_with_retries, cfg, on_event, lambda name=name, m=m: open_meter(name, m))
            for name, m in meters
        ]
        wait(futures)
    failures = [f.exception() for f in futures if f.exception() is not None]
    if failures:
        for future in futures:
            if future.exception() is None:
                for device in future.result() if isinstance(future.result(), list) else [future.result()]:
                    device.close()
        for lock in locks:
            lock.release()
        raise failures[0]  # type: ignore[misc]
    results = [f.result() for f in futures]
    by_name = {axis.name: axis for axes in results[: len(controllers)] for axis in axes}
    fiber, reference = results[len(controllers) :]
    return LabBench([by_name[a.name] for a in cfg.actuators], fiber, reference, cfg, on_event, locks)


def _open_with_retries(cfg: LabConfig, on_event: Callable[[str, str], None] | None, open_device: Callable[[], T]) -> T:
    """``open_device()``, retried on a device error (``lab.retries``, doubling ``lab.retry_backoff_s`` up to 5 s).

    A wrong identity (another serial number or model) is not retried: the answer came, and it will not change.
    """
    delay = cfg.retry_backoff_s
    for attempt in range(cfg.retries + 1):
        try:
            return open_device()
        except IdentityError:
            raise
        except DeviceError as err:
            if attempt == cfg.retries:
                raise DeviceError(err.device, f"connecting failed {attempt + 1} times (last: {_detail(err)})") from None
            if on_event is not None:
                on_event("retry", f"{err.device}: connecting failed ({_detail(err)}); retrying in {delay:g} s")
            time.sleep(delay)
            delay = min(2 * delay, RETRY_WAIT_MAX_S)
    raise AssertionError("unreachable")


def lock_table(cfg: LabConfig) -> list[ProcessLock]:
    """Lock every instrument of ``cfg`` for this process, before anything is opened.

    A second process that would drive the same controllers or read the same meters (a rollout while a training runs)
    is refused with :class:`~fibercouple.errors.InUseError`, naming the holder's PID and command. The locks live in
    :func:`~fibercouple.locks.lock_dir`, one file per serial number.
    """
    assert cfg.reference_meter is not None
    instruments = [
        (
            f"{axes[0].kind.removesuffix('101')}-{axes[0].serial}",
            f"the controller {axes[0].serial} of axis {', '.join(a.name for a in axes)}",
        )
        for axes in controller_groups(cfg)
    ]
    instruments += [
        (f"meter-{m.serial}", f"the {name} meter {m.serial}")
        for name, m in (("fiber", cfg.fiber_meter), ("reference", cfg.reference_meter))
        if m is not None
    ]
    if cfg.scope is not None:
        instruments.append((f"scope-{cfg.scope.serial}", f"the scope {cfg.scope.serial}"))
    taken: list[ProcessLock] = []
    try:
        for stem, what in instruments:
            taken.append(ProcessLock(lock_dir() / f"{stem}.lock", what))
    except BaseException:
        for lock in taken:
            lock.release()
        raise
    return taken
