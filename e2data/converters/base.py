"""The converter interface. A converter lists its input items cheaply and turns items into Episodes.

It only translates the source format; selection, sharding, resume, validation of shapes, targets, the
store writer and parallelism are shared (``e2data.pipeline``, ``e2data.parallel``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Iterable, Iterator

from ..episode import Episode


@dataclass(frozen=True)
class Item:
    """One unit of input: ``key`` is stable across runs (used to resume and skip), ``ordinal`` is its
    position in the full listing (orders the store). ``group`` (optional) names the input file that holds
    the item: ``--shard i/n`` then deals out whole groups, so each shard reads only its own files."""

    key: str
    ordinal: int
    payload: Any = None
    group: int | None = None


class Converter:
    """Base class. Subclasses set ``name``, implement ``items`` and ``convert`` (or ``episodes`` when
    reading sequentially is cheaper than random access), and describe their input and options."""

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
        """Yield (item, episode) or (item, error) for each item; errors are reported by the pipeline."""
        for item in items:
            try:
                yield item, self.convert(item)
            except Exception as exc:  # reported per episode, never silently dropped
                yield item, exc

    def summary(self) -> str:
        """One line about the whole run (throughput, what the source's rules dropped); '' for none."""
        return ""

    def close(self) -> None:
        pass
