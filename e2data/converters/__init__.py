"""Source converters: one module per source, each translating its format into ``e2data.episode.Episode``.

The sources are listed once, in ``SOURCE_MODULES``: each of those modules declares its source as ``SOURCE``
(a ``converters.options.Source``: name, converter, options dataclass, pip extra, command help and example).
The registry here, ``e2data convert <source>`` and the converter's options are all derived from it
(docs/architecture.md, "A new source").

Importing this package is cheap (no numpy): the declarations import only the standard library, and a
converter's module, with its heavy dependencies (tensorflow, mujoco, ...), is imported by name when it is built.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING

from ..errors import E2DataError
from .options import Source

if TYPE_CHECKING:
    from .base import Converter, Item

# The modules declaring the sources that have an `e2data convert <source>` command, in the order of its help.
SOURCE_MODULES = [
    "e2data.converters.metaworld_options",
    "e2data.converters.droid_options",
    "e2data.converters.maniskill_options",
    "e2data.converters.libero_options",
    "e2data.converters.robosuite_options",
    "e2data.converters.custom_options",
    "e2data.converters.rlds_options",
    "e2data.converters.lerobot_options",
]

# A store as a source (no convert command: `e2data curate` and `e2data merge` build it with their own options).
STORE = Source("store", "e2data.converters.store:StoreConverter")


def sources() -> dict[str, Source]:
    """Every source by name: those of ``SOURCE_MODULES`` in their order, then the store."""
    found: dict[str, Source] = {}
    for module in SOURCE_MODULES:
        declared = importlib.import_module(module).SOURCE
        if declared.name in found:
            raise E2DataError(f"source {declared.name!r} is declared twice ({module})")
        found[declared.name] = declared
    found[STORE.name] = STORE
    return found


def source(name: str) -> Source:
    """The declaration of source ``name``."""
    known = sources()
    if name not in known:
        raise E2DataError(f"unknown source {name!r}; expected one of: {', '.join(sorted(known))}")
    return known[name]


def converter_factory(name: str) -> Callable[..., Converter]:
    """The class (or factory function) that builds the converter of source ``name``."""
    module, attribute = source(name).factory()
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise _missing(name, exc) from None
    return getattr(mod, attribute)


def _missing(name: str, exc: ModuleNotFoundError) -> E2DataError:
    if exc.name and exc.name.startswith("e2data"):
        return E2DataError(f"the {name} converter is not available in this version of e2data")
    return E2DataError(
        f"the {name} converter needs the package {exc.name!r}: pip install 'e2data[{source(name).extra}]'"
    )


def make_converter(name: str, **options) -> Converter:
    factory = converter_factory(name)
    try:
        return factory(**options)
    except ModuleNotFoundError as exc:  # a factory that imports its reader lazily (ManiSkill's RLDS form)
        raise _missing(name, exc) from None


def __getattr__(name: str):
    if name in ("Converter", "Item"):  # the interface, imported on first use (it imports numpy)
        from . import base

        return getattr(base, name)
    if name == "REGISTRY":  # source name -> (module, converter class or factory, pip extra)
        return {s.name: (*s.factory(), s.extra) for s in sources().values()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Converter",
    "Item",
    "REGISTRY",
    "SOURCE_MODULES",
    "Source",
    "converter_factory",
    "make_converter",
    "sources",
]
