"""How long a move of the table may take before it is stopped as hung, from the controllers' own step rates."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


def move_time_limit_s(command: NDArray[np.int64], step_rates: Sequence[float], move_timeout_s: float) -> float:
    """``move_timeout_s``, or twice the travel the step rates give and a second, whichever is later (s).

    Each axis travels ``|steps| / rate``; axes that take turns on one controller (a KIM101, an 8742) add up, so the
    sum over all axes bounds any table. A KIM101 set to 500 steps/s moving four axes by 10 000 steps each travels
    80 s: it is stopped after 161 s, not as hung after the 30 s default. A rate that is not a positive number
    (a controller that reports none) adds nothing.
    """
    travel_s = sum(
        abs(int(n)) / rate if np.isfinite(rate) and rate > 0 else 0.0
        for n, rate in zip(command, step_rates, strict=True)
    )
    return max(move_timeout_s, 2.0 * travel_s + 1.0)
