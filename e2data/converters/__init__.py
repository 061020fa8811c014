"""Source converters: one module per source, each translating its format into ``e2data.episode.Episode``.

Modules are imported lazily by name so that heavy dependencies (tensorflow, mujoco, ...) load only when used.
"""

from __future__ import annotations

import importlib

from ..errors import E2DataError
from .base import Converter, Item

# source name -> (module, class name, pip extra that provides its dependencies)
REGISTRY: dict[str, tuple[str, str, str]] = {
    "metaworld": ("e2data.converters.metaworld", "MetaworldConverter", "metaworld"),
    "droid": ("e2data.converters.droid", "DroidConverter", "droid"),
    "maniskill": ("e2data.converters.maniskill", "ManiskillConverter", "maniskill"),
    "libero": ("e2data.converters.libero", "LiberoConverter", "libero"),
    "custom": ("e2data.converters.custom", "CustomConverter", "custom"),
    "lerobot": ("e2data.converters.lerobot", "LerobotConverter", "lerobot"),
    "store": ("e2data.converters.store", "StoreConverter", ""),
}


def get_converter_class(name: str) -> type[Converter]:
    if name not in REGISTRY:
        raise E2DataError(f"unknown source {name!r}; expected one of: {', '.join(sorted(REGISTRY))}")
    module, cls, extra = REGISTRY[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("e2data"):
            raise E2DataError(f"the {name} converter is not available in this version of e2data") from None
        raise E2DataError(f"the {name} converter needs the package {exc.name!r}: pip install 'e2data[{extra}]'") from None
    return getattr(mod, cls)


def make_converter(name: str, **options) -> Converter:
    return get_converter_class(name)(**options)


__all__ = ["Converter", "Item", "REGISTRY", "get_converter_class", "make_converter"]
