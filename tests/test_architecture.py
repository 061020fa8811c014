"""The package's layers import only downward (docs/architecture.md is the map this test keeps true).

Every ``import``/``from ... import`` of an e2data module anywhere in a module (lazy imports inside
functions included) is checked: a module may import its own package and the packages of lower layers,
never a sibling package of its own layer nor anything above it.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "e2data"

# Lowest first. A name is a top-level module or subpackage of e2data.
LAYERS = [
    {"errors", "_version", "schemas", "profiling"},  # leaves (profiling: the opt-in observer)
    {"geometry", "images", "selection"},  # conventions, codecs, --episodes/--shard parsing
    {"action_spaces"},  # the paper's action spaces (encoders/decoders of a future pose)
    {"episode", "targets"},  # the common Episode and the learning targets
    {"store", "formats", "sim"},  # the store; foreign on-disk formats; simulators
    {"validate"},  # checks of a stored episode
    {"converters", "calibration", "curation"},  # sources -> Episode; extrinsics; index/stats/splits
    {"learning", "viewer", "export", "pipeline"},  # consumers of a store; the one conversion pipeline
    {"parallel"},  # Dask sharding of the pipeline
    {"commands"},  # one module per command
    {"cli"},  # the Typer app that registers them
]
LAYER_OF = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if node.module is None:  # `from . import x`: x is a module
                found |= {f"{target}.{alias.name}" for alias in node.names}
            else:
                found.add(target)
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return {name for name in found if name == "e2data" or name.startswith("e2data.")}


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "e2data"


def test_every_package_has_a_layer():
    names = {
        p.stem if p.is_file() else p.name
        for p in PACKAGE.iterdir()
        if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())
    }
    assert names - set(LAYER_OF) == set(), "new top-level modules need a layer here and in docs/architecture.md"


def test_imports_go_only_downward():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_name(path)
        source = _top(module)
        if source == "e2data":  # the package root is the public facade
            continue
        for target in sorted(_imports(path)):
            dest = _top(target)
            if dest == source:
                continue
            if dest == "e2data" or LAYER_OF[dest] >= LAYER_OF[source]:
                upward.append(f"{module} imports {target}")
    assert upward == [], "imports that do not go downward:\n" + "\n".join(upward)
