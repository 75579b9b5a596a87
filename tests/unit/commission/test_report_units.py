"""The commissioning report's units: the steps of each kind of controller in µm and mm, the input power in mW."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from fibercouple.commission import report
from fibercouple.config import load_config


def _ctx(kinds: list[str], input_w: float | None) -> Any:
    axes = ", ".join(
        f"{{name='{n}', kind='{k}', serial='S{i}'" + (", channel=1, connection='h'" if k != "kst101" else "") + "}"
        for i, (n, k) in enumerate(zip(("m1x", "m1y", "m2x", "m2y"), kinds, strict=True))
    )
    cfg = load_config(None, [f"lab.actuators=[{axes}]"])
    results = {"check": {"input_power_w": input_w}}
    folder = SimpleNamespace(results=lambda stage: results.get(stage, {}))
    return SimpleNamespace(cfg=cfg, folder=folder, axis_names=("m1x", "m1y", "m2x", "m2y"))


def test_steps_are_given_in_um_and_mm_by_each_axis_kind_and_the_power_in_mw() -> None:
    ctx = _ctx(["kst101", "kst101", "kim101", "kim101"], input_w=0.0125)
    step_nm = report._step_nm(ctx)
    assert step_nm[0] == pytest.approx(0.4578, abs=1e-4) and step_nm[2] == 20.0
    text = report._units_text(ctx, step_nm)
    assert "m1x, m1y (kst101): 0.458 nm" in text and "m2x, m2y (kim101): 20 nm" in text
    assert "m1x 1.37 mm–3.2 mm" in text and "m2x 60 mm–140 mm" in text  # 3e6 and 7e6 piezo steps of 20 nm
    assert "12.5 mW" in text
    assert report._um(12_000, step_nm[0]) == "5.49" and report._um(12_000, None) == "–"
    assert report._mw(ctx, 0.8) == " (10 mW of 12.5 mW)"
    assert report._mw(_ctx(["kst101"] * 4, None), 0.9) == ""  # no input measured: the efficiency alone
    assert report._pm(11_993.4, 2.6) == "11993 ± 3" and report._pm(11_993.4, None) == "11993"


def test_with_the_optics_described_a_step_is_also_a_tilt() -> None:
    ctx = _ctx(["kst101"] * 4, input_w=None)
    ctx.cfg = load_config(
        None, ["testbed.model='beam'", "testbed.beam={tilt_per_step_nrad=[8.271, 5.181, 7.785, 5.558]}"]
    )
    text = report._units_text(ctx, [0.458] * 4)
    assert "one step tilts its mirror by m1x 8.271 nrad, m1y 5.181 nrad, m2x 7.785 nrad, m2y 5.558 nrad" in text
    assert "tilts" not in report._units_text(_ctx(["kst101"] * 4, None), [0.458] * 4)
