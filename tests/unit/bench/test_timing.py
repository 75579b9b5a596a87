"""How long a move may take: the configured timeout, or twice the travel at the controllers' own step rates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fibercouple.bench.lab.timing import move_time_limit_s


def test_a_slow_controller_s_long_move_gets_twice_its_travel_and_a_second() -> None:
    # A KIM101 at 500 steps/s, its four axes taking turns: 4 × 10 000 steps is 80 s of travel.
    assert move_time_limit_s(np.array([10_000, -10_000, 10_000, 10_000]), [500.0] * 4, 30.0) == pytest.approx(161.0)
    # A KST101 table's move of 6000 steps an axis at 10 000 steps/s travels 2.4 s: the configured 30 s stands.
    assert move_time_limit_s(np.array([6000] * 4), [10_000.0] * 4, 30.0) == 30.0


def test_a_rate_that_is_not_a_positive_number_adds_nothing() -> None:
    assert move_time_limit_s(np.array([100_000, 100_000, 5]), [0.0, float("nan"), 1.0], 2.0) == pytest.approx(11.0)


def test_a_command_and_rates_of_different_lengths_are_refused() -> None:
    with pytest.raises(ValueError):
        move_time_limit_s(np.array([1, 2]), [1.0], 30.0)


@given(
    st.lists(st.integers(-1_000_000, 1_000_000), min_size=1, max_size=8),
    st.floats(1.0, 1e6),
    st.floats(0.01, 3600.0),
)
def test_the_limit_is_never_below_the_timeout_nor_the_travel(steps: list[int], rate: float, timeout_s: float) -> None:
    command = np.array(steps)
    limit = move_time_limit_s(command, [rate] * len(steps), timeout_s)
    assert limit >= timeout_s
    assert limit > sum(abs(n) for n in steps) / rate
