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

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.safety import SafetyGuard
from fibercouple.env.resets.authors import AUTHORS_DARK_POWER, AUTHORS_FIT_AMPLITUDE, AuthorsReset
from fibercouple.env.resets.box import RandomBoxReset
from fibercouple.env.resets.paper import PaperReset
from fibercouple.env.resets.run import BudgetExhaustedError, ResetReport, ResetRun
from fibercouple.errors import ResetError


class ResetProcedure(PaperReset, AuthorsReset, RandomBoxReset):
    """The reset procedure of ``cfg.method`` for a bench of ``n_axes`` axes (built as :class:`.base.ResetBase`).

    Each method's moves live in a module of its own (``paper``, ``authors``, ``box``); :meth:`run` picks one.
    """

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
        run = ResetRun(guard, power, self.cfg.max_moves)
        target: float | None = None
        try:
            if self.cfg.method == "random_box":
                self._random_box(run)
            elif self.cfg.method == "authors":
                target = self._authors(run, goal)
            else:
                target = self._paper(run, goal, last_action_steps)
        except BudgetExhaustedError:
            raise ResetError(
                f"reset {self.episode_index} stopped after reset.max_moves={self.cfg.max_moves} moves without "
                f"reaching P_min={self.p_min}: phases {run.phases}, {run.neutral_visits} visits to neutral, "
                f"last power {run.power:.4f}, counters {guard.positions_steps().tolist()}. Check the laser and "
                "the fiber, or raise reset.max_moves"
            ) from None
        report = run.report(self.cfg.method, self.episode_index, target)
        self.episode_index += 1
        return report


__all__ = [
    "AUTHORS_DARK_POWER",
    "AUTHORS_FIT_AMPLITUDE",
    "ResetError",
    "ResetProcedure",
    "ResetReport",
]
