"""Travel left on every axis, and when it runs out: the drift of the optimum the re-couplings find, fitted robustly.

A table's optimum walks (temperature, creep): each re-coupling that reaches the goal ends at a point of that walk.
A straight line through the last hours of those points, per axis, gives the drift rate; the room between the counters
and the edge of the safety window it drifts towards, over that rate, is the time left. The fit is Theil–Sen (the
median of the pairwise slopes), so a re-coupling that ended on a side peak or after lost steps does not tilt it, and
its uncertainty is the robust spread of the residuals (1.4826 · MAD) over the spread of the times, as an ordinary
least-squares slope's standard error would be with a Gaussian scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.safety import SafetyGuard
from fibercouple.errors import TravelExhaustedError

#: The scale of a normal distribution's median absolute deviation.
MAD_TO_SD = 1.4826
#: A drift is taken as real when its rate is this many standard errors from zero; slower, no time left is predicted.
SIGNIFICANT_SD = 2.0
#: Points a drift fit needs (below it there is no rate).
MIN_POINTS = 3


@dataclass(frozen=True)
class DriftFit:
    """The drift of the optimum, per axis (steps/s), from ``points`` re-couplings over ``span_s`` seconds."""

    rate_steps_per_s: NDArray[np.float64]
    sd_steps_per_s: NDArray[np.float64]
    points: int
    span_s: float

    def significant(self) -> NDArray[np.bool_]:
        """The axes whose drift is :data:`SIGNIFICANT_SD` standard errors or more from zero."""
        return np.abs(self.rate_steps_per_s) >= SIGNIFICANT_SD * self.sd_steps_per_s


def fit_drift(times_s: NDArray[np.float64], positions_steps: NDArray[np.float64]) -> DriftFit | None:
    """Theil–Sen rate of each axis through (time, counters) points; None with fewer than :data:`MIN_POINTS`.

    :param times_s: the points' times (s), any order.
    :param positions_steps: (points, axes) counters where each re-coupling found the optimum.
    """
    t = np.asarray(times_s, dtype=np.float64)
    x = np.asarray(positions_steps, dtype=np.float64).reshape(len(t), -1)
    if len(t) < MIN_POINTS or float(np.ptp(t)) <= 0:
        return None
    i, j = np.triu_indices(len(t), k=1)
    dt = t[j] - t[i]
    keep = dt > 0
    slopes = (x[j][keep] - x[i][keep]) / dt[keep, None]
    rate = np.median(slopes, axis=0)
    intercept = np.median(x - np.outer(t, rate), axis=0)
    residuals = x - intercept - np.outer(t, rate)
    scale = MAD_TO_SD * np.median(np.abs(residuals - np.median(residuals, axis=0)), axis=0)
    spread = float(np.sqrt(np.sum((t - t.mean()) ** 2)))
    return DriftFit(rate, scale / spread, len(t), float(np.ptp(t)))


@dataclass(frozen=True)
class Travel:
    """Where each axis stands in its safety window, and how long its travel lasts at the drift's rate.

    :param room_down_steps: steps to the window's low edge (≥ 0 inside), per axis.
    :param room_up_steps: steps to its high edge.
    :param share_left: the room towards the edge the axis drifts to (the nearer one when it does not drift), as a
        share of the window's width.
    :param seconds_left: the time until that edge at the drift's rate (inf: no significant drift, or no fit yet).
    """

    axis_names: tuple[str, ...]
    positions_steps: NDArray[np.int64]
    room_down_steps: NDArray[np.int64]
    room_up_steps: NDArray[np.int64]
    share_left: NDArray[np.float64]
    seconds_left: NDArray[np.float64]
    drift: DriftFit | None

    @property
    def seconds_left_fast(self) -> NDArray[np.float64]:
        """The time left if each axis drifted :data:`SIGNIFICANT_SD` standard errors faster than its fitted rate."""
        if self.drift is None:
            return self.seconds_left
        rate = np.abs(self.drift.rate_steps_per_s)
        faster = rate / np.maximum(rate + SIGNIFICANT_SD * self.drift.sd_steps_per_s, 1e-300)
        return np.where(np.isfinite(self.seconds_left), self.seconds_left * faster, np.inf)

    @property
    def tightest(self) -> int:
        """The axis whose travel ends first (by time, then by share left)."""
        return int(np.lexsort((self.share_left, self.seconds_left))[0])

    def as_dict(self) -> dict[str, object]:
        """Plain data for ``status.json`` and the page."""
        axes = []
        for k, name in enumerate(self.axis_names):
            axes.append(
                {
                    "axis": name,
                    "counter_steps": int(self.positions_steps[k]),
                    "room_down_steps": int(self.room_down_steps[k]),
                    "room_up_steps": int(self.room_up_steps[k]),
                    "share_left": float(self.share_left[k]),
                    "hours_left": _finite_or_none(self.seconds_left[k] / 3600.0),
                    "drift_steps_per_h": None if self.drift is None else float(self.drift.rate_steps_per_s[k] * 3600),
                    "drift_sd_steps_per_h": None if self.drift is None else float(self.drift.sd_steps_per_s[k] * 3600),
                }
            )
        return {"axes": axes, "tightest": self.axis_names[self.tightest], "fit_points": self.drift_points}

    @property
    def drift_points(self) -> int:
        """How many re-couplings the drift was fitted from (0: none yet)."""
        return 0 if self.drift is None else self.drift.points


def travel_of(
    axis_names: tuple[str, ...],
    positions_steps: NDArray[np.int64],
    window_min_steps: NDArray[np.int64],
    window_max_steps: NDArray[np.int64],
    drift: DriftFit | None,
) -> Travel:
    """The travel of every axis at ``positions_steps`` in its window, with the time left at ``drift``'s rates."""
    positions = np.asarray(positions_steps, dtype=np.int64)
    down = positions - np.asarray(window_min_steps, dtype=np.int64)
    up = np.asarray(window_max_steps, dtype=np.int64) - positions
    width = (up + down).astype(np.float64)
    seconds = np.full(len(positions), np.inf)
    room = np.minimum(down, up).astype(np.float64)
    if drift is not None:
        rate = drift.rate_steps_per_s
        moving = drift.significant() & (rate != 0)
        toward = np.where(rate > 0, up, down).astype(np.float64)
        room = np.where(moving, toward, room)
        seconds = np.where(moving, np.maximum(toward, 0.0) / np.maximum(np.abs(rate), 1e-300), np.inf)
    return Travel(tuple(axis_names), positions, down, up, np.clip(room / width, 0.0, 1.0), seconds, drift)


def travel_words(travel: Travel) -> str:
    """The tightest axis for the status line: ``m1x 31% travel, 6.1 d at +8640 steps/h``."""
    k = travel.tightest
    text = f"{travel.axis_names[k]} {travel.share_left[k]:.0%} travel"
    if math.isfinite(travel.seconds_left[k]) and travel.drift is not None:
        text += f", {duration_words(travel.seconds_left[k])} at {travel.drift.rate_steps_per_s[k] * 3600:+.0f} steps/h"
    return text


def duration_words(seconds: float) -> str:
    """``37 min``, ``5.2 h`` or ``6.1 d``."""
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86_400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86_400:.1f} d"


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def rate_words(drift: DriftFit, k: int) -> str:
    """Axis ``k``'s drift as a person reads it: ``+8640 ± 120 steps/h``."""
    rate, sd = drift.rate_steps_per_s[k] * 3600, drift.sd_steps_per_s[k] * 3600
    return f"{rate:+.0f} ± {sd:.0f} steps/h"


@dataclass(frozen=True)
class TravelNotice:
    """A warning of a hold's travel: its sentence, and whether it is also the ``travel-low`` alert."""

    text: str
    alert: bool


class TravelWatch:
    """The travel of a hold's axes: fed where the re-couplings find the optimum, it warns, and ends the session.

    :param guard: the session's safety guard (its counters and window).
    :param warning_s: warn once when the tightest axis' travel runs out within this (s).
    :param low_share: warn once when an axis has less than this share of its window left.
    :param fit_s: the drift is fitted from the optima of this last stretch of time (s).
    :param edge_steps: an axis closer than this to an edge is at it (the largest move an action makes).
    :param alert_s: the ``travel-low`` alert's time (``--alert-after travel=``); None: no alert.
    """

    #: The most optima a fit takes (the newest): the fit is quadratic in them.
    MAX_FIT_POINTS = 300

    def __init__(
        self,
        guard: SafetyGuard,
        warning_s: float,
        low_share: float,
        fit_s: float,
        edge_steps: int,
        alert_s: float | None = None,
    ) -> None:
        self.guard = guard
        self.warning_s, self.low_share, self.fit_s = warning_s, low_share, fit_s
        self.edge_steps = edge_steps
        self.alert_s = alert_s
        self.optima: list[tuple[float, NDArray[np.int64]]] = []
        self.travel: Travel | None = None
        self._said: set[str] = set()

    def found_optimum(self, time_s: float, counters: NDArray[np.int64]) -> None:
        """A point of the optimum's walk: the counters where the coupling was at or above the threshold."""
        self.optima.append((float(time_s), np.asarray(counters, dtype=np.int64).copy()))

    def update(self, now_s: float) -> Travel:
        """The travel of every axis now, with the drift fitted from the optima of the last ``fit_s``."""
        recent = [(t, x) for t, x in self.optima if t >= now_s - self.fit_s][-self.MAX_FIT_POINTS :]
        drift = fit_drift(np.array([t for t, _ in recent]), np.array([x for _, x in recent])) if recent else None
        g = self.guard
        self.travel = travel_of(g.axis_names, g.positions_steps(), g.window_min_steps, g.window_max_steps, drift)
        return self.travel

    def after_recoupling(self, reached: bool, now_s: float) -> list[TravelNotice]:
        """The warnings now due (each said once); raises :class:`TravelExhaustedError` when the travel is used up.

        It is used up when a re-coupling failed with an axis within ``edge_steps`` of an edge of its window: the
        optimum is past what the guard allows, and every further re-coupling would fail the same way.
        """
        travel = self.update(now_s)
        rooms = np.minimum(travel.room_down_steps, travel.room_up_steps)
        at_edge = np.flatnonzero(rooms < self.edge_steps)
        if not reached and len(at_edge):
            raise TravelExhaustedError(self.edge_sentence(int(at_edge[0])))
        k = travel.tightest
        # The warning allows for the rate's uncertainty: at two standard errors faster, the travel ends sooner.
        soon = bool(np.min(travel.seconds_left_fast) < self.warning_s)
        short = bool(travel.share_left[k] < self.low_share)
        alert_due = self.alert_s is not None and (bool(travel.seconds_left[k] < self.alert_s) or short)
        notices = []
        for what, due in (("time", soon), ("share", short), ("alert", alert_due)):
            if due and what not in self._said:
                self._said.add(what)
                notices.append(TravelNotice(self.sentence(k), alert=what == "alert"))
        return notices

    def sentence(self, k: int) -> str:
        """Axis ``k``'s travel left, when it runs out, and what to do."""
        travel = self.travel
        assert travel is not None
        name = travel.axis_names[k]
        up = travel.drift is not None and travel.drift.rate_steps_per_s[k] > 0
        when = ""
        if math.isfinite(travel.seconds_left[k]) and travel.drift is not None:
            when = (
                f", used up in about {duration_words(travel.seconds_left[k])} at the optimum's drift of "
                f"{rate_words(travel.drift, k)}"
            )
        return (
            f"{name} has {travel.share_left[k]:.0%} of its travel left{when}: widen "
            f"safety.{'window_max_steps' if up else 'window_min_steps'} if the mount allows, or realign {name} by "
            "hand (back to the middle of its window) before it runs out"
        )

    def edge_sentence(self, k: int) -> str:
        """Axis ``k`` is at an edge of its window and the coupling was lost there: which, why and what to do."""
        travel = self.travel
        assert travel is not None
        name, position = travel.axis_names[k], int(travel.positions_steps[k])
        high = travel.room_up_steps[k] < travel.room_down_steps[k]
        drift = f" while its optimum drifts at {rate_words(travel.drift, k)}" if travel.drift is not None else ""
        return (
            f"{name} reached the {'high' if high else 'low'} edge of its safety window (counter {position}, window "
            f"[{int(self.guard.window_min_steps[k])}, {int(self.guard.window_max_steps[k])}]) and the coupling could "
            f"not be held there{drift}: widen safety.{'window_max_steps' if high else 'window_min_steps'} if the "
            f"mount allows, or realign {name} by hand (back to the middle of its window), then start the hold again"
        )
