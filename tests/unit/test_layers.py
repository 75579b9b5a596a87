"""The layers of the design: a module never imports a layer above its own.

From the top: cli → agents → env → bench → config → optics. The optics are pure numpy; the config takes the paper's
figures from them as defaults and is read by every layer above.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "fibercouple"
#: Each layer and the layers it may import.
ALLOWED = {
    "optics": {"optics"},
    "config": {"config", "optics"},
    "bench": {"bench", "optics", "config"},
    "env": {"env", "bench", "optics", "config"},
    "store": {"store", "config", "optics"},
    "plots": {"plots", "config", "optics"},
    "agents": {"agents", "env", "bench", "optics", "store", "plots", "config"},
}


def _imported_layers(path: Path) -> set[str]:
    layers = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = (
            [alias.name for alias in node.names]
            if isinstance(node, ast.Import)
            else [node.module or ""]
            if isinstance(node, ast.ImportFrom) and node.level == 0
            else []
        )
        for name in names:
            parts = name.split(".")
            if parts[0] == "fibercouple" and len(parts) > 1:
                layers.add(parts[1])
    return layers


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_no_layer_imports_one_above_it(layer: str) -> None:
    root = PACKAGE / layer
    files = sorted(root.rglob("*.py")) if root.is_dir() else [root.with_suffix(".py")]
    assert files and all(f.exists() for f in files), f"layer {layer} not found under {PACKAGE}"
    upward = {
        str(f.relative_to(PACKAGE)): sorted(_imported_layers(f) - ALLOWED[layer])
        for f in files
        if _imported_layers(f) - ALLOWED[layer]
    }
    assert not upward, f"imports above the {layer} layer: {upward}"
