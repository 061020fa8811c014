"""Source converters: one module per source, each translating its format into ``e2data.episode.Episode``.

Modules are imported lazily by name so that heavy dependencies (tensorflow, mujoco, ...) load only when used.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from ..errors import E2DataError
from .base import Converter, Item

# source name -> (module, converter class or factory function, pip extra that provides its dependencies)
REGISTRY: dict[str, tuple[str, str, str]] = {
    "metaworld": ("e2data.converters.metaworld", "MetaworldConverter", "metaworld"),
    "droid": ("e2data.converters.droid", "DroidConverter", "droid"),
    "maniskill": ("e2data.converters.maniskill", "maniskill_converter", "maniskill"),
    "libero": ("e2data.converters.libero", "LiberoConverter", "libero"),
    "robosuite": ("e2data.converters.robosuite", "RobosuiteConverter", "robosuite"),
    "custom": ("e2data.converters.custom", "CustomConverter", "custom"),
    "rlds": ("e2data.converters.rlds", "RldsConverter", "rlds"),
    "lerobot": ("e2data.converters.lerobot", "LerobotConverter", "lerobot"),
    "store": ("e2data.converters.store", "StoreConverter", ""),
}


def converter_factory(name: str) -> Callable[..., Converter]:
    """The class (or factory function) that builds the converter of source ``name``."""
    if name not in REGISTRY:
        raise E2DataError(f"unknown source {name!r}; expected one of: {', '.join(sorted(REGISTRY))}")
    module, attribute = REGISTRY[name][:2]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise _missing(name, exc) from None
    return getattr(mod, attribute)


def _missing(name: str, exc: ModuleNotFoundError) -> E2DataError:
    if exc.name and exc.name.startswith("e2data"):
        return E2DataError(f"the {name} converter is not available in this version of e2data")
    return E2DataError(
        f"the {name} converter needs the package {exc.name!r}: pip install 'e2data[{REGISTRY[name][2]}]'"
    )


def make_converter(name: str, **options) -> Converter:
    factory = converter_factory(name)
    try:
        return factory(**options)
    except ModuleNotFoundError as exc:  # a factory that imports its reader lazily (ManiSkill's RLDS form)
        raise _missing(name, exc) from None


__all__ = ["Converter", "Item", "REGISTRY", "converter_factory", "make_converter"]
