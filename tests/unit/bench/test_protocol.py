"""The Bench protocol, run on every implementation: the virtual testbed, the guard around it, and LabBench through
the real drivers (pylablib, pyvisa-py) on the wire-level emulators — as ophyd-async runs its simulated devices
through the protocols they claim."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from fibercouple.bench import Bench, MoveResult, make_guard, make_virtual_bench
from fibercouple.config import Config
from fibercouple.errors import BenchError, EmergencyStopError

HAS_LAB_EXTRA = all(importlib.util.find_spec(m) is not None for m in ("pylablib", "pyvisa_py"))
MOVE = np.array([1000, -2000, 0, 500])


def _virtual() -> Iterator[Bench]:
    yield make_virtual_bench(Config(), np.random.default_rng(0))


def _guarded() -> Iterator[Bench]:
    yield make_guard(Config(), make_virtual_bench(Config(), np.random.default_rng(0)))


def _lab() -> Iterator[Bench]:
    from fibercouple.bench.emulators import EmulatedLab
    from fibercouple.bench.lab import open_lab_bench
    from tests.integration.conftest import lab_config

    emulated = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    emulated.start()
    try:
        bench = open_lab_bench(lab_config(emulated).lab)
        yield bench
        bench.close()
    finally:
        emulated.close()


@pytest.fixture(
    params=[
        _virtual,
        _guarded,
        pytest.param(_lab, marks=pytest.mark.skipif(not HAS_LAB_EXTRA, reason="needs fibercouple[lab]")),
    ],
    ids=["virtual", "guarded", "lab-emulated"],
)
def bench(request: pytest.FixtureRequest) -> Iterator[Bench]:
    factory: Callable[[], Iterator[Bench]] = request.param
    yield from factory()


def test_satisfies_the_protocol(bench: Bench) -> None:
    assert isinstance(bench, Bench)
    assert bench.axis_names == ("m1x", "m1y", "m2x", "m2y")


def test_move_reports_samples_settled_reading_and_counters(bench: Bench) -> None:
    before = bench.positions_steps()
    result = bench.move(MOVE)
    assert isinstance(result, MoveResult)
    assert result.in_motion.ndim == 1 and result.in_motion.size >= 2
    assert result.sample_times_s.shape == result.in_motion.shape
    assert np.all(np.diff(result.sample_times_s) >= 0) and result.sample_times_s[0] == 0.0
    assert result.in_motion[-1] == pytest.approx(result.settled)  # the last sample is the settled reading
    assert np.array_equal(result.positions_steps, before + MOVE)
    assert np.array_equal(bench.positions_steps(), result.positions_steps)
    assert result.settled == pytest.approx(bench.read_power(), rel=1e-6)
    assert 0.0 < result.settled <= 1.0


def test_the_clock_advances_by_at_least_the_move(bench: Bench) -> None:
    t0 = bench.time_s()
    result = bench.move(np.array([6000, 10, -3000, 0]))
    assert result.duration_s > 0
    assert bench.time_s() - t0 >= result.duration_s


def test_after_a_stop_a_move_is_refused_until_the_stop_is_cleared(bench: Bench) -> None:
    before = bench.positions_steps()
    bench.stop()
    with pytest.raises(EmergencyStopError, match="clear_stop"):
        bench.move(MOVE)
    assert np.array_equal(bench.positions_steps(), before)  # nothing moved
    bench.clear_stop()
    result = bench.move(MOVE)  # really made, not stopped at once and reported as done
    assert np.array_equal(result.positions_steps, before + MOVE)
    assert np.array_equal(bench.positions_steps(), before + MOVE)


def test_nothing_moves_after_close(bench: Bench) -> None:
    bench.close()
    with pytest.raises(BenchError):
        bench.move(MOVE)
