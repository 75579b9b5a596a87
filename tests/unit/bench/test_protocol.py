"""The Bench protocol, run on every implementation (the virtual testbed and the guard around it)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from fibercouple.bench import Bench, MoveResult, SafetyGuard, VirtualBench, make_guard, make_virtual_bench
from fibercouple.config import Config


def _virtual() -> VirtualBench:
    return make_virtual_bench(Config(), np.random.default_rng(0))


def _guarded() -> SafetyGuard:
    return make_guard(Config(), _virtual())


@pytest.fixture(params=[_virtual, _guarded], ids=["virtual", "guarded"])
def bench(request: pytest.FixtureRequest) -> Bench:
    factory: Callable[[], Bench] = request.param
    return factory()


def test_satisfies_the_protocol(bench: Bench) -> None:
    assert isinstance(bench, Bench)
    assert bench.axis_names == ("m1x", "m1y", "m2x", "m2y")


def test_move_reports_samples_settled_reading_and_counters(bench: Bench) -> None:
    before = bench.positions_steps()
    result = bench.move(np.array([1000, -2000, 0, 500]))
    assert isinstance(result, MoveResult)
    assert result.in_motion.shape == (10,)
    assert np.array_equal(result.positions_steps, before + [1000, -2000, 0, 500])
    assert np.array_equal(bench.positions_steps(), result.positions_steps)
    assert result.settled == pytest.approx(bench.read_power())


def test_clock_follows_the_largest_move(bench: Bench) -> None:
    t0 = bench.time_s()
    result = bench.move(np.array([6000, 10, -3000, 0]))
    # The default timing: a 6000-step move costs 1.3 s, the paper lab's median step time.
    assert result.duration_s == pytest.approx(1.3)
    assert bench.time_s() - t0 == pytest.approx(1.3)
    bench.move(np.array([0, 0, 0, 0]))
    assert bench.time_s() - t0 == pytest.approx(1.6)


def test_stop_and_close(bench: Bench) -> None:
    bench.stop()
    bench.close()
    with pytest.raises(Exception, match=r"closed|stopped"):
        bench.move(np.zeros(4, dtype=np.int64))
