from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fibercouple.bench import EmergencyStopError, SafetyGuard, SafetyLimitError, VirtualBench, make_virtual_bench
from fibercouple.config import Config


def _guard(window: int = 20000, max_agent: int = 6000, max_reset: int = 10000) -> tuple[SafetyGuard, VirtualBench]:
    bench = make_virtual_bench(Config(), np.random.default_rng(0))
    start = bench.positions_steps()
    return SafetyGuard(bench, start - window, start + window, max_agent, max_reset), bench


def test_agent_moves_are_clipped_to_the_max_step_and_counted() -> None:
    guard, _ = _guard(max_agent=5000)
    move = guard.move_agent(np.array([6000, -6000, 100, 0]))
    assert move.sent_steps.tolist() == [5000, -5000, 100, 0]
    assert move.clipped_axes == 2 and guard.clipped_axes_total == 2


def test_agent_moves_are_clipped_to_the_window() -> None:
    guard, bench = _guard(window=3000)
    start = bench.positions_steps()
    move = guard.move_agent(np.array([5000, -5000, 0, 0]))
    assert move.sent_steps.tolist() == [3000, -3000, 0, 0]
    assert np.array_equal(bench.positions_steps(), start + [3000, -3000, 0, 0])


def test_strict_moves_outside_the_window_are_refused_before_moving() -> None:
    guard, bench = _guard(window=3000)
    start, t0 = bench.positions_steps(), bench.time_s()
    with pytest.raises(SafetyLimitError, match=r"m1x at \d+, window"):
        guard.move(np.array([4000, 0, 0, 0]))
    assert np.array_equal(bench.positions_steps(), start) and bench.time_s() == t0
    assert guard.refused_total == 1


def test_strict_moves_above_the_reset_limit_are_refused() -> None:
    guard, bench = _guard(window=50000, max_reset=2000)
    start = bench.positions_steps()
    with pytest.raises(SafetyLimitError, match="max_reset_step_steps=2000"):
        guard.move(np.array([0, 2001, 0, 0]))
    assert np.array_equal(bench.positions_steps(), start)


def test_move_to_goes_in_bounded_chunks_and_checks_the_target_first() -> None:
    guard, bench = _guard(window=50000, max_reset=10000)
    start = bench.positions_steps()
    results = guard.move_to(start + [35000, -12000, 0, 7])
    assert len(results) == 4
    assert np.array_equal(bench.positions_steps(), start + [35000, -12000, 0, 7])
    with pytest.raises(SafetyLimitError, match="target is outside"):
        guard.move_to(start + [60000, 0, 0, 0])
    assert np.array_equal(bench.positions_steps(), start + [35000, -12000, 0, 7])


def test_non_integer_or_nan_moves_are_refused() -> None:
    guard, _ = _guard()
    with pytest.raises(ValueError, match="integers"):
        guard.move(np.array([0.5, 0, 0, 0]))
    with pytest.raises(ValueError, match="finite"):
        guard.move_agent(np.array([np.nan, 0, 0, 0]))


def test_emergency_stop_refuses_every_move_until_cleared() -> None:
    guard, _ = _guard()
    guard.stop()
    for command in (guard.move, guard.move_agent):
        with pytest.raises(EmergencyStopError):
            command(np.array([10, 0, 0, 0]))
    guard.clear_stop()
    guard.move(np.array([10, 0, 0, 0]))


def test_a_bench_outside_the_window_is_refused_at_start() -> None:
    bench = make_virtual_bench(Config())
    with pytest.raises(SafetyLimitError, match="starts outside"):
        SafetyGuard(bench, 0, 1000, 6000, 10000)


@given(st.lists(st.lists(st.integers(-9000, 9000), min_size=4, max_size=4), min_size=1, max_size=80))
@settings(max_examples=60, deadline=None)
def test_agent_moves_never_leave_the_window(moves: list[list[int]]) -> None:
    guard, bench = _guard(window=8000)
    lo, hi = guard.window_min_steps, guard.window_max_steps
    for m in moves:
        guard.move_agent(np.array(m))
        assert np.all(bench.positions_steps() >= lo) and np.all(bench.positions_steps() <= hi)
