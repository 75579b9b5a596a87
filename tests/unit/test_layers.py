"""The layers of the design: a module never imports a layer above its own.

From the top: cli → studies, holding, commission, serve → agents → aligners → episodes → env → bench → config →
optics (agents may use aligners, never the reverse; serve reads the store only). The optics are pure numpy; the config
takes the paper's figures from them as defaults and is read by every layer above. ``errors`` imports nothing,
``locks``, ``alerts`` and ``durations`` only ``errors`` (``alerts`` also ``durations``), ``stops``, ``events`` and
``console`` nothing, and all seven may be imported by all. The bench's core never imports the lab side
(``bench.lab``) or the emulators (``bench.emulators``); the emulators need only the config and the optics, like
ophyd-async's ``sim/``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "fibercouple"
#: Each layer and the layers it may import. The bench is split into its core, the lab side and the emulators.
ALLOWED = {
    "errors": set(),
    "locks": set(),
    "alerts": set(),
    "stops": set(),
    "durations": set(),
    "events": set(),
    "console": set(),
    "optics": {"optics"},
    "config": {"config", "optics"},
    "bench": {"bench", "optics", "config"},
    "bench.lab": {"bench", "bench.lab", "optics", "config"},
    "bench.emulators": {"bench.emulators", "optics", "config"},
    "env": {"env", "bench", "optics", "config"},
    "store": {"store", "config", "optics"},
    "plots": {"plots", "config", "optics"},
    "episodes": {"episodes", "env", "bench", "optics", "config"},
    "aligners": {"aligners", "episodes", "env", "config"},
    "agents": {"agents", "aligners", "episodes", "env", "bench", "optics", "store", "plots", "config"},
    "studies": {"studies", "agents", "aligners", "episodes", "env", "bench", "optics", "store", "plots", "config"},
    "commission": {
        "commission",
        "agents",
        "aligners",
        "episodes",
        "env",
        "bench",
        "bench.lab",
        "optics",
        "store",
        "plots",
        "config",
    },
    # The live page reads the files the others write: it imports none of them but the store's readers.
    "serve": {"serve", "store"},
    "holding": {"holding", "agents", "aligners", "episodes", "env", "bench", "optics", "store", "plots", "config"},
}
SUBLAYERS = ("bench.lab", "bench.emulators")
LEAVES = ("errors", "locks", "alerts", "stops", "durations", "events", "console")


def _layer_of(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "fibercouple" or len(parts) < 2:
        return None
    dotted = ".".join(parts[1:3])
    return dotted if dotted in SUBLAYERS else parts[1]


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
            layer = _layer_of(name)
            if layer is not None and layer not in LEAVES:
                layers.add(layer)
    return layers


def _files(layer: str) -> list[Path]:
    root = PACKAGE.joinpath(*layer.split("."))
    if not root.is_dir():
        return [root.with_suffix(".py")]
    files = sorted(root.rglob("*.py"))
    if layer == "bench":  # the core: everything under bench/ except its sub-layers
        files = [f for f in files if f.relative_to(root).parts[0] not in {"lab", "emulators"}]
    return files


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_no_layer_imports_one_above_it(layer: str) -> None:
    files = _files(layer)
    assert files and all(f.exists() for f in files), f"layer {layer} not found under {PACKAGE}"
    upward = {
        str(f.relative_to(PACKAGE)): sorted(_imported_layers(f) - ALLOWED[layer])
        for f in files
        if _imported_layers(f) - ALLOWED[layer]
    }
    assert not upward, f"imports above the {layer} layer: {upward}"


def test_the_bench_core_does_not_import_the_lab_side() -> None:
    core = {str(f.relative_to(PACKAGE)): _imported_layers(f) & set(SUBLAYERS) for f in _files("bench")}
    assert not {k: v for k, v in core.items() if v}
    assert len(core) >= 5  # protocol, safety, virtual, factory, __init__


def test_the_leaves_import_nothing_of_the_layers() -> None:
    tree = ast.parse((PACKAGE / "errors.py").read_text())
    imported = [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]
    assert all(getattr(n, "module", None) == "__future__" for n in imported)
    locks = {
        node.module
        for node in ast.walk(ast.parse((PACKAGE / "locks.py").read_text()))
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("fibercouple")
    }
    assert locks == {"fibercouple.errors"}


def test_importing_the_env_loads_no_driver_library() -> None:
    code = (
        "import sys, fibercouple.env, fibercouple.bench, fibercouple.episodes.evaluation; "
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in {'pylablib', 'pyvisa', 'pyvisa_py', 'serial'} "
        "or m.startswith(('fibercouple.bench.lab', 'fibercouple.bench.emulators'))); print(loaded)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]"


def _module_graph() -> dict[str, set[str]]:
    """Every module of the package and the modules it imports, wherever the import stands (in a function, or for
    types only): ``from pkg import sub`` is an import of the module ``pkg.sub``, ``from pkg import name`` of ``pkg``."""
    modules = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def known(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            targets |= {t for n in names if n.startswith("fibercouple") and (t := known(n)) and t != module}
        graph[module] = targets
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_import_graph_has_no_cycle_lazy_imports_included() -> None:
    graph = _module_graph()
    assert len(graph) > 100 and "fibercouple.agents.checkpoint" in graph["fibercouple.agents.sources"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the check finds one
    assert _cycles(graph) == []


def test_no_driver_imports_another_vendors() -> None:
    vendors = {"kinesis": "thorlabs", "piezo": "thorlabs", "powermeter": "meters", "picomotor": "newport"}
    graph = _module_graph()
    devices = "fibercouple.bench.lab.devices"
    for name, vendor in vendors.items():
        others = {f"{devices}.{n}" for n, v in vendors.items() if v != vendor}
        assert not graph[f"{devices}.{name}"] & others, name
        assert f"{devices}.base" in graph[f"{devices}.{name}"], name
