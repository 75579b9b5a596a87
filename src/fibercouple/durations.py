"""Times as people write them on a command line: ``24h``, ``90m`` (or ``90min``), ``30s``, ``2d``, or seconds.

One grammar for every option that takes a time (``hold --period/--duration``, ``--alert-after lost=…``); like
:mod:`fibercouple.stops`, it imports nothing but the errors, so every layer may read it.
"""

from __future__ import annotations

import math

from fibercouple.errors import ConfigError

#: Each unit's seconds (the longest suffix is matched first: ``min`` before ``m``).
UNITS_S = {"s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0, "d": 86400.0}


def parse_duration(text: str, label: str) -> float:
    """``text`` in seconds, above zero.

    :param label: the option and value as the message names them (``--duration '5x'``).
    :raises ConfigError: not a duration, or not above zero.
    """
    raw = text.strip().lower()
    unit = next((u for u in sorted(UNITS_S, key=len, reverse=True) if raw.endswith(u)), "")
    number = raw[: len(raw) - len(unit)].strip() if unit else raw
    try:
        value = float(number) * UNITS_S.get(unit, 1.0)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{label}: expected a time above zero such as 24h, 90m, 30s, 2d or a number of seconds")
    return value
