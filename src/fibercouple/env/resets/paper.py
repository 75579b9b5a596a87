"""Methods A and B: the paper's reset as its §3 describes it, in three cases that may hand over to each other."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fibercouple.env.resets.base import ResetBase
from fibercouple.env.resets.run import ResetRun


class PaperReset(ResetBase):
    """``reset.method = "paper"`` (A) and ``"neutral"`` (B, neutral on every reset)."""

    def _paper(self, run: ResetRun, goal: float, last_action: NDArray[np.int64] | None) -> float | None:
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

    def _walk_down(self, run: ResetRun, goal: float) -> float:
        cfg = self.cfg
        low = self.p_min + cfg.target_margin
        target = float(self.rng.uniform(low, max(low, goal)))
        run.enter("walk_down")
        while run.power > target and run.power >= cfg.neutral_below_power:
            run.move(self._random_steps(run, cfg.random_step_steps))
        return target

    def _hill_climb_pass(self, run: ResetRun, directions: NDArray[np.int64]) -> None:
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

    def _final_random(self, run: ResetRun) -> None:
        if self.cfg.final_random_step_steps == 0:
            return
        run.enter("final_random")
        run.move(self._random_steps(run, self.cfg.final_random_step_steps))
