"""JSON files that other programs can read: what is not a number is written as ``null``, never as a bare ``NaN``.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which is not JSON: ``jq``, JavaScript and most other
readers refuse such a file. A figure that does not exist (the median steps of a test that never reached the goal)
is ``null`` instead.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def plain_json(value: Any) -> Any:
    """``value`` with every non-finite float as None and numpy scalars as Python numbers (lists and dicts walked)."""
    if isinstance(value, Mapping):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_json(v) for v in value]
    item = getattr(value, "item", None)  # a numpy scalar
    if callable(item) and not isinstance(value, str | bytes):
        value = item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` to ``path`` as strict JSON (indented, a newline at the end).

    The file is replaced whole (written beside it, then renamed), so a reader never sees half of it.
    """
    text = json.dumps(plain_json(data), indent=2, allow_nan=False) + "\n"
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text)
    os.replace(partial, path)
    return path
