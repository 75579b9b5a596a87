"""Reset procedures, written once for any bench; every move goes through the safety guard.

``paper`` (the paper's §3, method A), as the paper *describes* it, in three cases that may hand over to each other:

1. P ≥ P_min: draw a target power U(P_min + margin, P_goal) and take random steps until P ≤ target.
2. P_neutral < P < P_min: reverse the last action, then hill-climb: move the axes one after the other, in random
   order, in the direction in which the power rises; an axis whose power drops reverses direction. Repeat until
   P ≥ P_min.
3. P < P_neutral (0.09), or every ``neutral_every_episodes`` episodes (and on the first reset): move to the neutral
   positions, take random steps until P ≥ P_neutral, then continue with case 1 or 2.

Finally, random steps of a few hundred steps per axis randomise the start (and the hill climb runs again if they
drop the power below P_min).

Neutral is where the procedure goes back to. With ``reset.neutral = "fixed"`` it is ``reset.neutral_steps``; with
``"follow"`` (the default on the table and on a testbed that drifts or loses steps) it is the median, per axis, of
the counters at the last ``reset.follow_goals`` goal states of the env (before any, ``neutral_steps``), so it moves
with a drifting optimum and with counters that lost steps. When neutral gives no light, the paper's random moves
around it come first, then a **first-light search** (:mod:`fibercouple.env.first_light`): an expanding square over
every axis, out to ``reset.search_radius_steps``, that stops at the first reading above ``reset.search_threshold``
and climbs from there, one axis after the other, to ``reset.neutral_below_power``. With ``follow``, where it found
light becomes neutral. Unlike the authors' code (SPEC §1.5, §5) the procedure uses the previous episode's end
state, reverses the real last action, applies the 0.92 amplitude consistently, and has an iteration cap: a reset
that needs more than ``max_moves`` moves (the first-light search brings its own allowance), or that finds no light
anywhere in the search, raises :class:`ResetError` saying what it tried.

``neutral`` (method B) goes to neutral on every reset. ``random_box`` (method C, virtual testbed only) moves to a
uniform random position in a box of ±``box_half_width_steps`` around neutral; its start power is not bounded below.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.safety import SafetyGuard
from fibercouple.config import ResetConfig
from fibercouple.env.first_light import SearchGrid
from fibercouple.errors import ResetError

#: ``authors``: the amplitude the authors' reset helpers leave out of their fit, and their "no light" level (SPEC §1.5).
AUTHORS_FIT_AMPLITUDE = 0.92
AUTHORS_DARK_POWER = 0.04


@dataclass(frozen=True)
class ResetReport:
    """What a reset did.

    :param phases: the phases in order (``neutral``, ``search``, ``first_light``, ``climb``, ``reverse``,
        ``walk_down``, ``hill_climb``, ``final_random``, ``random_box``).
    :param moves: the number of moves sent through the guard.
    :param start_power: the efficiency before the reset.
    :param power: the efficiency after it (P_0 of the episode).
    :param target_power: case 1's drawn target, if case 1 ran.
    :param duration_s: time the reset took on the bench's clock (s).
    :param episode_index: 0 for the first reset after a restart.
    """

    method: str
    phases: tuple[str, ...]
    moves: int
    neutral_visits: int
    start_power: float
    power: float
    target_power: float | None
    duration_s: float
    episode_index: int

    def as_info(self) -> dict[str, Any]:
        """The report as plain data, for the env's ``info``."""
        return {
            "method": self.method,
            "phases": self.phases,
            "moves": self.moves,
            "neutral_visits": self.neutral_visits,
            "start_power": self.start_power,
            "power": self.power,
            "target_power": self.target_power,
            "duration_s": self.duration_s,
            "episode_index": self.episode_index,
        }


class _BudgetExhaustedError(Exception):
    """Internal: the move cap was reached."""


class _Run:
    """The bookkeeping of one reset: moves through the guard, the current power, the phases."""

    def __init__(
        self, guard: SafetyGuard, power: float, max_moves: int, echo: Callable[[str], None] | None = None
    ) -> None:
        self.guard = guard
        self.echo = echo
        self.start_time_s = guard.time_s()
        self.start_power = power
        self.power = power
        self.max_moves = max_moves
        self.moves = 0
        self.phases: list[str] = []
        self.neutral_visits = 0

    def report(self, method: str, episode_index: int, target_power: float | None = None) -> ResetReport:
        """What this run of the procedure did, from its start to now."""
        return ResetReport(
            method=method,
            phases=tuple(self.phases),
            moves=self.moves,
            neutral_visits=self.neutral_visits,
            start_power=self.start_power,
            power=self.power,
            target_power=target_power,
            duration_s=self.guard.time_s() - self.start_time_s,
            episode_index=episode_index,
        )

    def allow(self, moves: int) -> None:
        """Raise the move cap by ``moves`` (a phase with a bound of its own, such as the first-light search)."""
        self.max_moves += moves

    def enter(self, phase: str) -> None:
        if not self.phases or self.phases[-1] != phase:
            self.phases.append(phase)

    def move(self, steps: NDArray[np.int64]) -> float:
        if self.moves >= self.max_moves:
            raise _BudgetExhaustedError
        self.moves += 1
        self.power = self.guard.move(steps).settled
        return self.power

    def move_to(self, target: NDArray[np.int64]) -> float:
        if self.moves >= self.max_moves:
            raise _BudgetExhaustedError
        results = self.guard.move_to(target)
        self.moves += len(results)
        self.power = results[-1].settled
        return self.power


class ResetProcedure:
    """The reset procedure of ``cfg.method`` for a bench of ``n_axes`` axes.

    :param cfg: the reset settings.
    :param p_min: P_min (the reset ends at or above it).
    :param n_axes: number of axes.
    :param rng: the random source (random steps, targets, the hill climb's axis order and step sizes).
    :param follow: neutral follows the goal states (``reset.neutral = "follow"``) instead of staying fixed.
    """

    def __init__(
        self, cfg: ResetConfig, p_min: float, n_axes: int, rng: np.random.Generator, follow: bool = False
    ) -> None:
        self.cfg = cfg
        self.p_min = p_min
        self.n_axes = n_axes
        self.follow = follow
        self.configured_neutral_steps = np.rint(cfg.neutral_steps).astype(np.int64)
        self._goal_positions: deque[NDArray[np.int64]] = deque(maxlen=cfg.follow_goals)
        self.restart(rng)

    @property
    def neutral_steps(self) -> NDArray[np.int64]:
        """Where the procedure goes back to: the configured neutral, or with ``follow`` the recent goal states."""
        if not self.follow or not self._goal_positions:
            return self.configured_neutral_steps.copy()
        return np.rint(np.median(np.array(self._goal_positions), axis=0)).astype(np.int64)

    def note_goal(self, positions_steps: NDArray[np.int64]) -> None:
        """The env reached the goal at these counters (steps): with ``follow``, neutral moves towards them."""
        if self.follow:
            self._goal_positions.append(np.asarray(positions_steps, dtype=np.int64).copy())

    def restart(self, rng: np.random.Generator) -> None:
        """Start a fresh sequence of episodes: the next reset is the first (and goes to neutral)."""
        self.rng = rng
        self.episode_index = 0
        self._goal_positions.clear()

    def state_dict(self) -> dict[str, Any]:
        """The procedure's counters, the goal states neutral follows and the random state, for a checkpoint."""
        return {
            "episode_index": self.episode_index,
            "rng": self.rng.bit_generator.state,
            "goal_positions_steps": [p.tolist() for p in self._goal_positions],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict` (a checkpoint written before ``follow`` existed has no goal states)."""
        self.episode_index = int(state["episode_index"])
        self.rng.bit_generator.state = state["rng"]
        self._goal_positions.clear()
        for positions in state.get("goal_positions_steps", []):
            self._goal_positions.append(np.asarray(positions, dtype=np.int64))

    # ----------------------------------------------------------------------------------------------------------
    def run(
        self,
        guard: SafetyGuard,
        goal: float,
        last_power: float | None = None,
        last_action_steps: NDArray[np.int64] | None = None,
    ) -> ResetReport:
        """Reset the bench behind ``guard`` for an episode with goal ``goal``.

        :param last_power: the efficiency at the end of the previous episode (read from the bench if None).
        :param last_action_steps: the previous episode's last command (for case 2's reversal).
        """
        power = guard.read_power() if last_power is None else float(last_power)
        run = _Run(guard, power, self.cfg.max_moves)
        target: float | None = None
        try:
            if self.cfg.method == "random_box":
                self._random_box(run)
            elif self.cfg.method == "authors":
                target = self._authors(run, goal)
            else:
                target = self._paper(run, goal, last_action_steps)
        except _BudgetExhaustedError:
            raise ResetError(
                f"reset {self.episode_index} stopped after reset.max_moves={self.cfg.max_moves} moves without "
                f"reaching P_min={self.p_min}: phases {run.phases}, {run.neutral_visits} visits to neutral, "
                f"last power {run.power:.4f}, counters {guard.positions_steps().tolist()}. Check the laser and "
                "the fiber, or raise reset.max_moves"
            ) from None
        report = run.report(self.cfg.method, self.episode_index, target)
        self.episode_index += 1
        return report

    # -- method A / B --------------------------------------------------------------------------------------------
    def _paper(self, run: _Run, goal: float, last_action: NDArray[np.int64] | None) -> float | None:
        cfg = self.cfg
        every = 1 if cfg.method == "neutral" else cfg.neutral_every_episodes
        target: float | None = None
        walk_pending = False
        directions = self._initial_directions(last_action)
        if self.episode_index % every == 0 or run.power < cfg.neutral_below_power:
            self._neutral(run)
            walk_pending = True
        elif run.power >= self.p_min:
            walk_pending = True
        elif last_action is not None and np.any(last_action != 0):
            run.enter("reverse")
            run.move(-np.asarray(last_action, dtype=np.int64))

        jittered = False
        while True:
            if run.power < cfg.neutral_below_power:
                self._neutral(run)  # case 3, from wherever the procedure is
                walk_pending = True
            elif run.power < self.p_min:
                self._hill_climb_pass(run, directions)  # case 2
            elif walk_pending:
                target = self._walk_down(run, goal)  # case 1
                walk_pending = False
            elif not jittered:
                self._final_random(run)
                jittered = True
            else:
                return target

    def _initial_directions(self, last_action: NDArray[np.int64] | None) -> NDArray[np.int64]:
        # Climb back the way the last action came; a random direction where it did not move.
        random_dirs = self.rng.choice(np.array([-1, 1]), size=self.n_axes)
        if last_action is None:
            return random_dirs
        back = -np.sign(np.asarray(last_action, dtype=np.int64))
        return np.where(back == 0, random_dirs, back)

    def _neutral(self, run: _Run) -> None:
        cfg = self.cfg
        run.enter("neutral")
        run.neutral_visits += 1
        neutral = self.neutral_steps
        run.move_to(neutral)
        if run.power >= cfg.neutral_below_power:
            return
        run.enter("search")
        for _ in range(cfg.neutral_search_moves):
            step = self._random_steps(run, cfg.neutral_search_step_steps)
            if run.move(step) >= cfg.neutral_below_power:
                return
        grid = self._search_grid(run.guard, neutral)
        if self._first_light(run, grid):
            return
        searched = grid.describe() if grid.shells else "no first-light search (reset.search_radius_steps=0)"
        raise ResetError(
            f"reset {self.episode_index}: no light around the neutral positions {neutral.tolist()}: power "
            f"{run.power:.4f} < reset.neutral_below_power={cfg.neutral_below_power} after {cfg.neutral_search_moves} "
            f"random moves of up to ±{cfg.neutral_search_step_steps} steps, then {searched}, no reading above "
            f"reset.search_threshold={cfg.search_threshold}. Check the laser, the fiber and the reference meter; after "
            "a knock on the table, widen reset.search_radius_steps"
        )

    def back_to_neutral(self, guard: SafetyGuard) -> ResetReport:
        """Go to neutral (and search for light there if it is dark): case 3 of a reset, and nothing else.

        For re-coupling from a lost state without the walk down of case 1 (``fibercouple guard``).
        """
        run = _Run(guard, guard.read_power(), self.cfg.max_moves)
        self._neutral(run)
        return run.report("back_to_neutral", self.episode_index)

    # -- first light ---------------------------------------------------------------------------------------------
    def find_light(
        self,
        guard: SafetyGuard,
        centre_steps: NDArray[np.int64] | None = None,
        echo: Callable[[str], None] | None = None,
    ) -> ResetReport:
        """Search for light around ``centre_steps`` (default: neutral) and climb to ``reset.neutral_below_power``.

        This is ``fibercouple lab find-light``: the first-light search of a reset, on its own. It starts with a
        reading where the bench is; if that is light enough, nothing moves.

        :param echo: receives a line per point of the search and one when the climb ends.

        :raises ResetError: the whole search found no light (the message says where it looked).
        """
        run = _Run(guard, guard.read_power(), 0, echo)
        centre = self.neutral_steps if centre_steps is None else np.asarray(centre_steps, dtype=np.int64)
        grid = self._search_grid(guard, centre)
        if run.power < self.cfg.neutral_below_power and not self._first_light(run, grid):
            raise ResetError(
                f"no light: {grid.describe()} gave no reading above reset.search_threshold={self.cfg.search_threshold} "
                f"(last power {run.power:.4f}). Check the laser, the fiber and the reference meter, or widen "
                "reset.search_radius_steps"
            )
        return run.report("find_light", self.episode_index)

    def _search_grid(self, guard: SafetyGuard, centre: NDArray[np.int64]) -> SearchGrid:
        cfg = self.cfg
        return SearchGrid(
            centre_steps=np.asarray(centre, dtype=np.int64),
            spacing_steps=cfg.search_spacing_steps,
            radius_steps=cfg.search_radius_steps,
            window_min_steps=guard.window_min_steps,
            window_max_steps=guard.window_max_steps,
        )

    def _first_light(self, run: _Run, grid: SearchGrid) -> bool:
        """Walk the grid until a reading above the threshold, then climb; True once at ``neutral_below_power``.

        A climb that stalls below it (a side lobe, a noisy reading) goes back to the search at the next point.
        """
        cfg = self.cfg
        # The search's bound is its grid; each climb's is its step halvings: neither eats the reset's move cap.
        climb_allowance = 8 * self.n_axes * int(np.log2(max(2, cfg.search_spacing_steps // cfg.hill_step_steps)) + 2)
        total = grid.size() if run.echo is not None else 0
        for index, point in enumerate(grid.points(), start=1):
            run.enter("first_light")
            distance = int(np.abs(point - run.guard.positions_steps()).max())
            run.allow(max(1, -(-distance // run.guard.max_reset_step_steps)))
            run.move_to(point)
            if run.echo is not None:
                run.echo(f"  point {index}/{total}: P {run.power:.4f} at {point.tolist()}")
            if run.power <= cfg.search_threshold:
                continue
            run.enter("climb")
            run.allow(climb_allowance)
            climbed = self._climb_to(run, cfg.neutral_below_power, cfg.search_spacing_steps // 4)
            if run.echo is not None:
                outcome = "reached" if climbed else "stalled below"
                run.echo(f"  climb from light: P {run.power:.4f}, {outcome} {cfg.neutral_below_power}")
            if climbed:
                if self.follow:
                    # Neutral had no light: where light was found is the best guess of where the table is now.
                    self._goal_positions.clear()
                    self._goal_positions.append(run.guard.positions_steps())
                return True
        return False

    def _climb_to(self, run: _Run, level: float, first_step_steps: int) -> bool:
        """Coordinate ascent from weak light; True once the power reaches ``level``.

        Each axis in turn, both ways, while the power rises; the step halves when a whole pass gains nothing, down
        to ``reset.hill_step_steps``.
        """
        step_size = max(first_step_steps, self.cfg.hill_step_steps)
        while True:
            improved = False
            for axis in self.rng.permutation(self.n_axes):
                for direction in (1, -1):
                    while run.power < level and self._try_fixed_step(run, axis, direction, step_size):
                        improved = True
                    if run.power >= level:
                        return True
            if not improved:
                if step_size <= self.cfg.hill_step_steps:
                    return False
                step_size = max(self.cfg.hill_step_steps, step_size // 2)

    def _try_fixed_step(self, run: _Run, axis: int, direction: int, size_steps: int) -> bool:
        step = np.zeros(self.n_axes, dtype=np.int64)
        step[axis] = direction * min(size_steps, run.guard.max_reset_step_steps)
        step = self._within_window(run, step)
        if not step.any():
            return False
        before = run.power
        if run.move(step) <= before:
            run.move(-step)
            return False
        return True

    def _walk_down(self, run: _Run, goal: float) -> float:
        cfg = self.cfg
        low = self.p_min + cfg.target_margin
        target = float(self.rng.uniform(low, max(low, goal)))
        run.enter("walk_down")
        while run.power > target and run.power >= cfg.neutral_below_power:
            run.move(self._random_steps(run, cfg.random_step_steps))
        return target

    def _hill_climb_pass(self, run: _Run, directions: NDArray[np.int64]) -> None:
        cfg = self.cfg
        run.enter("hill_climb")
        for axis in self.rng.permutation(self.n_axes):
            if run.power >= self.p_min or run.power < cfg.neutral_below_power:
                return
            if not self._try_step(run, axis, directions[axis], cfg.hill_drop_tolerance):
                directions[axis] = -directions[axis]  # try the other way
                if not self._try_step(run, axis, directions[axis]):
                    continue
            while run.power < self.p_min and self._try_step(run, axis, directions[axis]):
                pass  # keep going while the power rises

    def _try_step(self, run: _Run, axis: int, direction: int, tolerance: float = 0.0) -> bool:
        """One climb step on ``axis``, kept if the power drops by no more than ``tolerance``, else undone.

        An axis against the window's edge has no room in ``direction`` (the step is clipped to zero): that counts as
        a failed step, or the climb would stand still, sending empty moves until the move cap ends the reset.
        """
        before = run.power
        step = self._axis_step(run, axis, direction)
        if not step.any():
            return False
        if run.move(step) < before - tolerance:
            run.move(-step)
            return False
        return True

    def _final_random(self, run: _Run) -> None:
        if self.cfg.final_random_step_steps == 0:
            return
        run.enter("final_random")
        run.move(self._random_steps(run, self.cfg.final_random_step_steps))

    def _axis_step(self, run: _Run, axis: int, direction: int) -> NDArray[np.int64]:
        cfg = self.cfg
        size = cfg.hill_step_steps * self.rng.uniform(cfg.hill_step_scale_min, cfg.hill_step_scale_max)
        step = np.zeros(self.n_axes, dtype=np.int64)
        step[axis] = int(direction * max(1, round(size)))
        return self._within_window(run, step)

    def _random_steps(self, run: _Run, half_width: int) -> NDArray[np.int64]:
        return self._within_window(run, self.rng.integers(-half_width, half_width, size=self.n_axes, endpoint=True))

    @staticmethod
    def _within_window(run: _Run, step: NDArray[np.int64]) -> NDArray[np.int64]:
        # Random and hill-climb steps are the procedure's own choice: keep them inside the guard's window rather
        # than have the guard refuse them (a refusal would end the run).
        down, up = run.guard.room_steps()
        return np.clip(step, down, up)

    # -- the authors' code ----------------------------------------------------------------------------------------
    def _authors(self, run: _Run, goal: float) -> float | None:
        """SPEC §1.5 step by step: a fresh random start, case 3, case 1, then the authors' climb; no final steps."""
        cfg = self.cfg
        run.enter("random_start")
        radius = cfg.authors_radius_steps
        run.move_to(self.neutral_steps + self.rng.integers(-radius, radius, size=self.n_axes, endpoint=True))
        if self.episode_index % cfg.neutral_every_episodes == 0 or run.power < cfg.neutral_below_power:
            self._authors_neutral(run)
        target: float | None = None
        if run.power > self.p_min:
            target = float(self.rng.uniform(self.p_min + cfg.target_margin, goal))
            run.enter("walk_down")
            while run.power > target:
                run.move(self._random_steps(run, cfg.random_step_steps))
        self._authors_climb(run)
        return target

    def _authors_neutral(self, run: _Run) -> None:
        """The authors' "to neutral": with ``authors_neutral = "random"`` a fresh draw within ±r of neutral.

        Their testbed's helper (``to_neutral_positions_random_steps(startvalues_mean, initial_radius, …)``) is not
        published; only a fresh random position reproduces their reset samples (docs/studies.md). Each draw
        restarts the move count, as their code had no cap; ``authors_max_draws`` bounds the draws instead.
        """
        cfg = self.cfg
        run.enter("neutral")
        run.neutral_visits += 1
        if run.neutral_visits > cfg.authors_max_draws:
            raise ResetError(
                f"reset {self.episode_index}: {cfg.authors_max_draws} fresh draws within "
                f"±reset.authors_radius_steps={cfg.authors_radius_steps} of neutral found no reading above "
                f"P/{AUTHORS_FIT_AMPLITUDE} = {AUTHORS_DARK_POWER} (reset.method='authors'): lower "
                "reset.authors_radius_steps or raise reset.authors_max_draws"
            )
        run.max_moves = run.moves + cfg.max_moves
        target = self.neutral_steps
        if cfg.authors_neutral == "random":
            radius = cfg.authors_radius_steps
            target = target + self.rng.integers(-radius, radius, size=self.n_axes, endpoint=True)
        run.move_to(target)
        # Published: up to neutral_search_moves cumulative random steps while P/0.92 ≤ 0.04.
        for _ in range(cfg.neutral_search_moves):
            if run.power / AUTHORS_FIT_AMPLITUDE > AUTHORS_DARK_POWER:
                return
            run.move(self._random_steps(run, cfg.neutral_search_step_steps))

    def _authors_climb(self, run: _Run) -> None:
        """``move_power_up``: per axis in random order, undo and flip after a drop, then keep going while it rises."""
        cfg = self.cfg
        directions = self.rng.choice(np.array([-1, 1]), size=self.n_axes)
        while run.power / AUTHORS_FIT_AMPLITUDE < self.p_min:
            if run.power / AUTHORS_FIT_AMPLITUDE < AUTHORS_DARK_POWER:
                self._authors_neutral(run)
                continue
            run.enter("hill_climb")
            for axis in self.rng.permutation(self.n_axes):
                if not self._try_step(run, axis, directions[axis], cfg.hill_drop_tolerance):
                    directions[axis] = -directions[axis]
                while run.power / AUTHORS_FIT_AMPLITUDE < self.p_min and self._try_step(run, axis, directions[axis]):
                    pass  # keep going while the power rises
                if run.power / AUTHORS_FIT_AMPLITUDE >= self.p_min:
                    return
            directions = -directions

    # -- method C ----------------------------------------------------------------------------------------------
    def _random_box(self, run: _Run) -> None:
        run.enter("random_box")
        half = self.cfg.box_half_width_steps
        target = self.neutral_steps + self.rng.integers(-half, half, size=self.n_axes, endpoint=True)
        run.move_to(target)
