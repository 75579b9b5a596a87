"""Build benches and their guard from a config."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fibercouple.bench.protocol import Bench
from fibercouple.bench.safety import SafetyGuard
from fibercouple.bench.virtual import VirtualBench
from fibercouple.config import Config
from fibercouple.optics.actuators import load_dead_zone_csv, make_actuators
from fibercouple.optics.coupling import GaussianCoupling


def make_virtual_bench(cfg: Config, rng: np.random.Generator | None = None) -> VirtualBench:
    """The virtual testbed described by ``cfg.testbed``, starting at ``cfg.reset.neutral_steps``."""
    tb = cfg.testbed
    coupling = GaussianCoupling(
        amplitude=tb.amplitude,
        centre_steps=np.asarray(tb.centre_steps),
        width_steps=np.asarray(tb.width_steps),
        precision=None if tb.precision is None else np.asarray(tb.precision),
    )
    dead_zones = None if tb.dead_zone_files is None else [load_dead_zone_csv(p) for p in tb.dead_zone_files]
    actuators = make_actuators(tb.actuator_model, cfg.n_axes, tb.noise_factor, dead_zones)
    return VirtualBench(
        coupling,
        start_steps=np.rint(cfg.reset.neutral_steps).astype(np.int64),
        axis_names=tb.axis_names,
        actuators=actuators,
        in_motion_samples=tb.in_motion_samples,
        meter_noise_relative=tb.meter_noise_relative,
        optimum_offset_steps=tb.optimum_offset_steps,
        drift_steps_per_s=tb.drift_steps_per_s,
        move_overhead_s=tb.move_overhead_s,
        move_time_per_step_s=tb.move_time_per_step_s,
        rng=rng,
    )


def make_bench(
    cfg: Config, rng: np.random.Generator | None = None, on_event: Callable[[str, str], None] | None = None
) -> Bench:
    """The bench that ``cfg.bench.kind`` names: the virtual testbed or the real (or emulated) table."""
    if cfg.bench.kind == "lab":
        from fibercouple.bench.lab import open_lab_bench

        return open_lab_bench(cfg.lab, on_event)
    return make_virtual_bench(cfg, rng)


def make_guard(cfg: Config, bench: Bench) -> SafetyGuard:
    """The safety guard of ``cfg.safety`` around ``bench``."""
    lo, hi = cfg.window_steps()
    return SafetyGuard(
        bench,
        window_min_steps=lo,
        window_max_steps=hi,
        max_agent_step_steps=cfg.safety.max_agent_step_steps,
        max_reset_step_steps=cfg.safety.max_reset_step_steps,
    )
