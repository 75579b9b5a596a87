"""Figures of the paper's bench, embedded as defaults.

Source: Richtmann, Schmiesing et al., "Model-free reinforcement learning with noisy actions for automated
experimental control in optics", TMLR 2025, https://openreview.net/forum?id=DAYsM4zDNg, and the calibration
data published with its code (GitHub ``ViktoriaSchmiesing/RL_Fiber_Coupling``, CC BY 4.0). Only derived
figures are embedded here (fit parameters, quantiles); the measurements themselves stay with the authors.
"""

from __future__ import annotations

#: Axis order of the paper: tilt x / y of mirror 1, then of mirror 2.
AXIS_NAMES: tuple[str, ...] = ("m1x", "m1y", "m2x", "m2y")

#: The virtual testbed of the paper's appendix C: amplitude (efficiency), centres and widths in motor steps.
AMPLITUDE = 0.92
CENTRE_STEPS: tuple[float, ...] = (5470785.0, 5573194.0, 5461786.0, 5178016.0)
WIDTH_STEPS: tuple[float, ...] = (11994.0, 19145.0, 12769.0, 17885.0)

#: Dead-zone distribution per axis (appendix B, Figure 1c): the 0, 5, ..., 100 % quantiles of the 101
#: measurements per axis, in motor steps (resolution 10 steps). Sampling interpolates this quantile function.
DEAD_ZONE_QUANTILE_LEVELS: tuple[float, ...] = tuple(i / 20 for i in range(21))
DEAD_ZONE_QUANTILES_STEPS: dict[str, tuple[float, ...]] = {
    "m1x": (140, 140, 150, 170, 170, 180, 180, 190, 200, 210, 230, 240, 260, 300, 310, 330, 340, 350, 360, 420, 1270),
    "m1y": (10, 10, 10, 10, 10, 10, 10, 10, 10, 10, 10, 10, 10, 20, 20, 20, 20, 20, 20, 20, 30),
    "m2x": (10, 10, 20, 20, 130, 150, 170, 180, 190, 200, 220, 220, 230, 240, 260, 270, 280, 290, 310, 360, 400),
    "m2y": (
        10,
        10,
        20,
        120,
        210,
        320,
        350,
        450,
        530,
        590,
        600,
        670,
        3520,
        3520,
        3520,
        3520,
        3520,
        3520,
        3520,
        3520,
        3620,
    ),
}
#: Sample means of the measurements (steps), for reference and tests.
DEAD_ZONE_MEAN_STEPS: dict[str, float] = {"m1x": 261.78, "m1y": 14.06, "m2x": 196.93, "m2y": 1669.11}

#: The reference-meter calibration of the paper's lab, P_input = a·P_ref + b (a, b in W), March 2024 (SPEC §2.1).
REFERENCE_CALIBRATION_SLOPE = 2.363
REFERENCE_CALIBRATION_OFFSET_W = -5.653e-6
