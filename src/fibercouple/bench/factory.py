"""Build benches and their guard from a config."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import cast

import numpy as np

from fibercouple.bench.protocol import Bench
from fibercouple.bench.randomize import TestbedRandomizer
from fibercouple.bench.safety import SafetyGuard
from fibercouple.bench.virtual import VirtualBench
from fibercouple.config import Config
from fibercouple.config.cavity import CavityConfig
from fibercouple.optics.actuators import (
    StepLoss,
    load_dead_zone_csv,
    make_actuators,
)
from fibercouple.optics.beam import BeamCoupling
from fibercouple.optics.coupling import GaussianCoupling


def make_virtual_bench(cfg: Config, rng: np.random.Generator | None = None) -> VirtualBench:
    """The virtual testbed described by ``cfg.testbed``, starting at ``cfg.reset.neutral_steps``."""
    tb = cfg.testbed
    coupling = tb.coupling()
    dead_zones = None if tb.dead_zone_files is None else [load_dead_zone_csv(p) for p in tb.dead_zone_files]
    actuators = make_actuators(
        tb.actuator_model,
        cfg.n_axes,
        tb.noise_factor,
        dead_zones,
        tb.step_size_figures(),
        None if tb.new_mount_each_reset else tb.mount_seed,
    )
    step_loss = tb.step_loss_fractions(cfg.n_axes)
    randomizer = None
    if tb.randomize is not None:
        offset = np.zeros(cfg.n_axes) if tb.optimum_offset_steps is None else np.asarray(tb.optimum_offset_steps)
        assert isinstance(coupling, GaussianCoupling | BeamCoupling)
        randomizer = TestbedRandomizer(tb.randomize, coupling, offset)
    return VirtualBench(
        coupling,
        start_steps=np.rint(cfg.reset.neutral_steps).astype(np.int64),
        axis_names=tb.axis_names,
        actuators=actuators,
        in_motion_samples=tb.in_motion_samples,
        meter_noise_relative=tb.meter_noise_relative,
        optimum_offset_steps=tb.optimum_offset_steps,
        drift_steps_per_s=tb.drift_steps_per_s,
        drift_random_walk_steps=tb.drift_random_walk_steps,
        step_loss=StepLoss(step_loss) if any(step_loss) else None,
        move_overhead_s=tb.move_overhead_s,
        move_time_per_step_s=tb.move_time_per_step_s,
        moves_in_turns=tb.moves_in_turns,
        rng=rng,
        real_time_factor=tb.real_time_factor,
        randomizer=randomizer,
        trace_noise=(tb.cavity or CavityConfig()).detector_noise if tb.model == "cavity" else 0.0,
        trace_bow=(tb.cavity or CavityConfig()).scan_nonlinearity if tb.model == "cavity" else 0.0,
        read_from_trace=tb.model == "cavity" and (tb.cavity or CavityConfig()).read_from_trace,
    )


#: Benches other than the virtual testbed, by ``bench.kind``: "module:function" entry points (as gymnasium names its
#: envs), so that the core never imports the lab side, and importing the env loads no driver library.
BENCH_ENTRY_POINTS = {"lab": "fibercouple.bench.lab.bench:open_lab_bench"}

#: Receives (kind, sentence) for the bench's pauses, retries and stops; the trainer logs them.
EventSink = Callable[[str, str], None]


def make_bench(cfg: Config, on_event: EventSink | None = None) -> Bench:
    """The bench that ``cfg.bench.kind`` names: the virtual testbed or the real (or emulated) table.

    The virtual testbed's random source is the env's to give: ``reset(seed=...)`` restarts it from the env's seed.

    :param on_event: where the table reports its pauses, retries and stops (the virtual testbed has none).
    """
    if cfg.bench.kind == "virtual":
        return make_virtual_bench(cfg)
    module_name, _, function = BENCH_ENTRY_POINTS[cfg.bench.kind].partition(":")
    open_bench = getattr(importlib.import_module(module_name), function)
    return cast(Bench, open_bench(cfg.lab, on_event))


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
