"""The converter interface and the one rule for errors and warnings.

A converter lists its input items cheaply and turns items into Episodes. It only translates the source
format; selection, sharding, resume, validation of shapes, targets, the store writer and parallelism are
shared (``e2data.pipeline``, ``e2data.parallel``).

The rule (applied by ``e2data.pipeline.run_conversion``; converters never decide what stops a run):

* a problem with one episode: raise (or yield) :class:`~e2data.errors.EpisodeError` naming the episode,
  the field and the expectation. The run reports it and skips the episode; ``--strict`` stops the run.
* an episode deliberately not kept by the source's own rule: yield :class:`~e2data.errors.Dropped`
  (reported with its reason, never a failure, not even under ``--strict``).
* a mistake that concerns every episode (bad options, a wrong spec or calibration file): raise any other
  :class:`~e2data.errors.E2DataError`; the run stops with that one line.
* any other exception while converting one item is that item's failure, reported with its type.
* a non-fatal problem: ``episode.add_warning(message)``. Warnings are stored in the episode's
  ``metadata["warnings"]`` and leave through the pipeline's report (``on_warning``), once; converters never
  log or print them.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..episode import Episode
from ..errors import E2DataError, EpisodeError


def as_text(value: Any) -> str | None:
    """A ``str`` from what HDF5 attributes and tf.data give for text: ``bytes``/``np.bytes_`` (UTF-8,
    undecodable bytes replaced), a 0-d array holding either, or anything else through ``str``; None stays None."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value.item()
    if value is None:
        return None
    if isinstance(value, (bytes, np.bytes_)):
        return bytes(value).decode("utf-8", errors="replace")
    return str(value)


@dataclass(frozen=True)
class Item:
    """One unit of input: ``key`` is stable across runs (used to resume and skip), ``ordinal`` is its
    position in the full listing (orders the store). ``group`` (optional) names the input file that holds
    the item: ``--shard i/n`` then deals out whole groups, so each shard reads only its own files."""

    key: str
    ordinal: int
    payload: Any = None
    group: int | None = None


def stops_the_run(exc: BaseException) -> bool:
    """True for errors that concern the whole run (not one episode): any E2DataError but an EpisodeError."""
    return isinstance(exc, E2DataError) and not isinstance(exc, EpisodeError)


class Converter:
    """Base class. Subclasses set ``name``, implement ``items`` and ``convert`` (or ``episodes`` when
    reading sequentially is cheaper than random access), and describe their input and options.

    A converter takes its source's options as keywords (the fields of its options dataclass, declared once in
    ``converters/<source>_options.py``; ``Options.of`` reads them) and passes what changes its output, in a
    normalised form, to ``Converter.__init__``: ``self.options``, the run key's part (``run_options``)."""

    name: ClassVar[str] = ""

    def __init__(self, **options: Any):
        self.options = options

    def input_description(self) -> str:
        """Text that identifies the input (paths, task names); part of the run key."""
        return str(self.options.get("input", ""))

    def run_options(self) -> dict[str, Any]:
        """Options that change the output (part of the run key); excludes selection and sharding."""
        return {k: v for k, v in self.options.items() if k != "input"}

    def items(self) -> list[Item]:
        raise NotImplementedError

    def convert(self, item: Item) -> Episode:
        raise NotImplementedError

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        """Yield (item, episode) or (item, error) for each item, following the module's rule."""
        for item in items:
            try:
                yield item, self.convert(item)
            except Exception as exc:
                if stops_the_run(exc):
                    raise
                yield item, exc

    def summary(self) -> str:
        """One line about the whole run (throughput, what the source's rules dropped); '' for none."""
        return ""

    def close(self) -> None:
        pass
