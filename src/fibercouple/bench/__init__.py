"""The hardware abstraction: the Bench protocol, the virtual testbed and the safety guard."""

from fibercouple.bench.factory import make_guard, make_virtual_bench
from fibercouple.bench.protocol import (
    Bench,
    Clocked,
    Closable,
    MoveResult,
    PowerReadable,
    Restartable,
    StepMovable,
    Stoppable,
    Waitable,
)
from fibercouple.bench.safety import AgentMove, EmergencyStopError, SafetyGuard, SafetyLimitError
from fibercouple.bench.virtual import BenchClosedError, VirtualBench

__all__ = [
    "AgentMove",
    "Bench",
    "BenchClosedError",
    "Clocked",
    "Closable",
    "EmergencyStopError",
    "MoveResult",
    "PowerReadable",
    "Restartable",
    "SafetyGuard",
    "SafetyLimitError",
    "StepMovable",
    "Stoppable",
    "VirtualBench",
    "Waitable",
    "make_guard",
    "make_virtual_bench",
]
