"""The testbed stage: what the table measured, written as a virtual testbed and as the table's own configuration.

``testbed.toml`` is a virtual testbed of this table (pre-train on it, compare on it); ``my-table.toml`` is the lab
configuration every later command uses as it is: the same connections and window, neutral at the optimum, the
calibrated testbed (which ``lab emulate`` runs, and the aligner takes its widths from).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import tomli_w

from fibercouple.commission.context import StageContext, mount_model
from fibercouple.config import config_to_dict, load_config

TESTBED_FILE = "testbed.toml"
TABLE_FILE = "my-table.toml"


def testbed_sections(ctx: StageContext) -> dict[str, dict[str, Any]]:
    """The ``[testbed]`` and ``[reset]`` sections of this table from the scans, the play and the couple stage."""
    scans = ctx.folder.results("scans")
    play = ctx.folder.results("play").get("axes", {})
    coupled = ctx.folder.results("couple")
    names = list(ctx.axis_names)
    precision = np.asarray(coupled["precision"])
    testbed: dict[str, Any] = {
        "axis_names": names,
        "amplitude": round(float(coupled["fitted_peak"]), 4),
        "centre_steps": [float(x) for x in coupled["optimum_steps"]],
        "width_steps": [float(w) for w in scans["width_steps"]],
        "precision": np.round(precision, 4).tolist(),
        "meter_noise_relative": round(float(coupled["noise_relative"]), 6),
    }
    model = mount_model(ctx.cfg)
    testbed["actuator_model"] = model
    sections: dict[str, dict[str, Any]] = {"testbed": testbed}
    if model == "backlash" and play:
        testbed["noise_factor"] = 1.0
        # Relative to the folder, where both TOML files are: the folder moves whole (to the office PC, a colleague).
        testbed["dead_zone_files"] = [str(play[a]["play_file"]) for a in names]
    # The play stage's medians (my-table.toml has them from the configuration): the virtual testbed's aligner too.
    if ctx.cfg.aligner.play_steps is not None:
        sections["aligner"] = {"play_steps": list(ctx.cfg.aligner.play_steps)}
    sections["reset"] = {"neutral_steps": [int(x) for x in coupled["optimum_steps"]]}
    return sections


def write_testbed(ctx: StageContext) -> dict[str, Any]:
    """Write ``testbed.toml`` and ``my-table.toml``; both are loaded back (a file that does not load is a bug)."""
    sections = testbed_sections(ctx)
    table = config_to_dict(ctx.cfg)
    table["testbed"] = sections["testbed"]
    table["reset"] = {**table.get("reset", {}), **sections["reset"]}
    table.get("aligner", {}).pop("width_steps", None)  # the calibrated testbed's widths are the aligner's
    for section in ("agent", "train"):  # how to learn is not the table's: a fine-tune takes its agent's own
        table.pop(section, None)
    virtual = {"bench": {"kind": "virtual"}, "env": {"p_goal": ctx.cfg.env.p_goal}, **sections}
    testbed_path = ctx.path(TESTBED_FILE)
    testbed_path.write_text(_HEADER_TESTBED + tomli_w.dumps(virtual))
    table_path = ctx.path(TABLE_FILE)
    table_path.write_text(_HEADER_TABLE + tomli_w.dumps(table))
    for path in (testbed_path, table_path):
        load_config(path)  # as every later command reads it: a file that does not load is a bug
    ctx.echo(f"  written: {testbed_path} (the virtual testbed) and {table_path} (this table's configuration)")
    tb = sections["testbed"]
    return {
        "testbed_file": TESTBED_FILE,
        "table_file": TABLE_FILE,
        "amplitude": tb["amplitude"],
        "width_steps": tb["width_steps"],
        "precision": tb["precision"],
        "actuator_model": tb["actuator_model"],
        "aligner_play_steps": sections.get("aligner", {}).get("play_steps"),
        "meter_noise_relative": tb["meter_noise_relative"],
    }


_HEADER_TESTBED = (
    "# The virtual testbed of this table, as fibercouple commission measured it: pre-train or compare on it with\n"
    "#     fibercouple train --config testbed.toml\n\n"
)
_HEADER_TABLE = (
    "# This table's configuration, written by fibercouple commission: use it with every command, e.g.\n"
    "#     fibercouple align --config my-table.toml --state aligner.json\n"
    "#     fibercouple hold --aligner quadratic --config my-table.toml\n\n"
)
