"""The emulated table: the real drivers (pylablib, pyvisa-py) talk to wire-level emulators on loopback."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

pytest.importorskip("pylablib", reason="the lab tests need fibercouple[lab]")
pytest.importorskip("pyvisa_py", reason="the lab tests need fibercouple[lab]")

from fibercouple.bench.emulators import EmulatedLab
from fibercouple.config import Config, config_from_dict, config_to_dict

#: Fast laser checks so the pause tests take seconds.
LAB_TIMING = {
    "laser_poll_s": 0.05,
    "laser_settle_s": 0.1,
    "laser_timeout_s": 30.0,
    "io_timeout_s": 0.5,
    "retries": 2,
    "retry_backoff_s": 0.05,
    "move_timeout_s": 10.0,
}


def lab_config(lab: EmulatedLab, base: Config | None = None, **lab_overrides: object) -> Config:
    data = config_to_dict(base or lab.cfg)
    data["bench"] = {"kind": "lab"}
    data["lab"] = {**lab.lab_config().model_dump(mode="json", exclude_none=True), **LAB_TIMING, **lab_overrides}
    return config_from_dict(data)


@pytest.fixture
def emulated() -> Iterator[EmulatedLab]:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    yield lab
    lab.close()
