"""Method C (virtual testbed only): a uniform random position in a box around neutral."""

from __future__ import annotations

from fibercouple.env.resets.base import ResetBase
from fibercouple.env.resets.run import ResetRun


class RandomBoxReset(ResetBase):
    """``reset.method = "random_box"``: its start power is not bounded below."""

    def _random_box(self, run: ResetRun) -> None:
        run.enter("random_box")
        half = self.cfg.box_half_width_steps
        target = self.neutral_steps + self.rng.integers(-half, half, size=self.n_axes, endpoint=True)
        run.move_to(target)
