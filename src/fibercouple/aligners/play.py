"""The mounts' play, as an aligner can know it: where it is engaged, where the mirrors are, what a move must add.

An encoder-less stepper's counter is not the mirror's position: after a reversal the motor turns through the play
(backlash) before the mirror moves, so the mirror lags the counter by up to the play, on the side of the last
movement. A model that takes the counters for positions fits readings at the wrong places, and on coupled mirrors,
whose landscape is a narrow valley, a small error of position becomes a large error of the estimated optimum along
the valley.

Given each axis' play w (``aligner.play_steps``: what ``fibercouple lab dead-zone`` or commissioning's play stage
measures), :class:`PlayTracker` follows the lag ``o = counter − mirror`` in [−w/2, w/2] the way the play behaves: a
move of +a first raises o to +w/2, a move of −a first lowers it to −w/2, and only the rest moves the mirror. The
aligner then works in the mirrors' coordinates (counters − o) and commands what its move needs plus the play a
reversal takes up first. The lag is not observed: it starts engaged in + (as after a positive approach), and what a
reset did between two episodes is taken from the counters' net change, the best an aligner can see.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.errors import ConfigError


class PlayTracker:
    """The play of each axis and where it is engaged (see the module docstring).

    :param play_steps: w per axis (steps, ≥ 0); 0 is an axis without play.
    """

    def __init__(self, play_steps: list[float] | NDArray[np.float64], n_axes: int) -> None:
        """See the class docstring."""
        play = np.asarray(play_steps, dtype=np.float64)
        if play.shape != (n_axes,) or not np.all(np.isfinite(play)) or np.any(play < 0):
            raise ConfigError(
                f"aligner.play_steps={list(play_steps)}: expected {n_axes} plays (steps, ≥ 0), one per axis"
            )
        self.play_steps = play
        self.half = play / 2
        self.lag_steps = self.half.copy()  # engaged in +, as after a positive approach
        self.last_counters: NDArray[np.float64] | None = None

    def _follow(self, counters: NDArray[np.float64]) -> NDArray[np.float64]:
        """Advance the lag by the counters' change since the last ones seen; the play taken up (steps, ≥ 0)."""
        counters = np.asarray(counters, dtype=np.float64)
        before = self.lag_steps
        if self.last_counters is not None:
            self.lag_steps = np.clip(before + (counters - self.last_counters), -self.half, self.half)
        self.last_counters = counters.copy()
        return np.abs(self.lag_steps - before)

    def after_reset(self, counters: NDArray[np.float64]) -> NDArray[np.float64]:
        """The mirrors' positions (steps) after a reset that left the counters at ``counters``."""
        self._follow(counters)
        return self.mirrors(counters)

    def after_move(self, counters: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The mirrors' positions after a move that left the counters at ``counters``, and the play it took up."""
        taken = self._follow(counters)
        return self.mirrors(counters), taken

    def mirrors(self, counters: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where the mirrors are for ``counters``: counters − lag (steps)."""
        return np.asarray(counters, dtype=np.float64) - self.lag_steps

    def command_for(self, mirror_steps: NDArray[np.float64]) -> NDArray[np.float64]:
        """The counter steps that move the mirrors by ``mirror_steps``: the move plus the play it must take up."""
        m = np.asarray(mirror_steps, dtype=np.float64)
        up = m + (self.half - self.lag_steps)  # forward: first raise the lag to +w/2
        down = m - (self.lag_steps + self.half)  # backward: first lower it to −w/2
        return np.where(m > 0, up, np.where(m < 0, down, 0.0))

    def mirror_steps(self, command_steps: NDArray[np.float64]) -> NDArray[np.float64]:
        """How far the mirrors would move for the counter command ``command_steps`` (steps): less the play taken up."""
        command = np.asarray(command_steps, dtype=np.float64)
        lag = np.clip(self.lag_steps + command, -self.half, self.half)
        return command - (lag - self.lag_steps)

    def state_dict(self) -> dict[str, Any]:
        """The lag and the last counters seen, for a checkpoint."""
        return {
            "lag_steps": self.lag_steps.copy(),
            "last_counters": None if self.last_counters is None else self.last_counters.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        self.lag_steps = np.asarray(state["lag_steps"], dtype=np.float64)
        last = state["last_counters"]
        self.last_counters = None if last is None else np.asarray(last, dtype=np.float64)
