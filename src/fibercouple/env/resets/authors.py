"""``reset.method = "authors"``: what the authors' virtual-testbed code does (SPEC §1.5).

For comparisons with the paper's curves point by point; docs/studies.md says which reading of their unpublished
helper this is, and why.
"""

from __future__ import annotations

import numpy as np

from fibercouple.env.resets.base import ResetBase
from fibercouple.env.resets.run import ResetRun
from fibercouple.errors import ResetError

#: The amplitude the authors' reset helpers leave out of their fit, and their "no light" level (SPEC §1.5).
AUTHORS_FIT_AMPLITUDE = 0.92
AUTHORS_DARK_POWER = 0.04


class AuthorsReset(ResetBase):
    """The authors' code, step by step."""

    def _authors(self, run: ResetRun, goal: float) -> float | None:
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

    def _authors_neutral(self, run: ResetRun) -> None:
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

    def _authors_climb(self, run: ResetRun) -> None:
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
