"""A kind of controller registered from outside (the ``fibercouple.actuators`` entry points) drives the table."""

from __future__ import annotations

import numpy as np
import pytest

from fibercouple.bench import SafetyLimitError, make_guard
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.lab import kinds
from fibercouple.bench.lab.bench import open_lab_bench
from fibercouple.config import Config
from tests.integration import plugin_actuators
from tests.integration.conftest import lab_config

pytestmark = pytest.mark.slow
PLUGIN = {"fake": kinds.ControllerKind("fake", "", "tests.integration.plugin_actuators:open_axes", channels=4)}


def test_a_registered_kind_is_opened_by_its_entry_point_and_moves_through_the_guard(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(kinds, "registered_kinds", lambda: PLUGIN)
    with EmulatedLab(Config(), velocity_steps_per_s=200_000.0) as lab:
        plugin_actuators.TABLE["table"] = lab.table
        data = lab_config(lab).lab.model_dump()
        data["actuators"] = [
            {"name": n, "kind": "fake", "serial": "F1", "channel": i + 1, "model": "FAKE1"}
            for i, n in enumerate(("m1x", "m1y", "m2x", "m2y"))
        ]
        cfg = lab_config(lab).model_copy(update={"lab": type(lab.cfg.lab).model_validate(data)})
        bench = open_lab_bench(cfg.lab)
        try:
            assert [type(a).__name__ for a in bench.actuators] == ["TableAxis"] * 4
            guard = make_guard(cfg, bench)
            start = guard.positions_steps()
            steps = np.array([500, -500, 1000, -1000])
            assert guard.move(steps).positions_steps.tolist() == (start + steps).tolist()
            assert 0 < bench.read_power() < 1
            with pytest.raises(SafetyLimitError, match="safety window"):
                guard.move_to(np.array([9_000_000, 0, 0, 0]))
        finally:
            bench.close()
        assert all(a.stops >= 1 for a in bench.actuators)  # closing the table stops every axis
