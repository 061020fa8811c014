"""The shared conversion pipeline: select, shard, skip what is done, convert, write, report.

Every source goes through ``run_conversion``; converters never touch the store directly. The pipeline
applies the one error and warning rule of ``e2data.converters.base``: episode errors are reported and
skipped (``--strict`` stops), drops are reported, other user errors stop the run, and each episode's
warnings (``metadata["warnings"]``) are reported once through ``on_warning``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from . import images
from .converters import Converter, Item
from .converters.base import stops_the_run
from .errors import Dropped, E2DataError, EpisodeError
from .store.layout import is_store
from .store.reader import Store
from .store.writer import RunInfo, StoreWriter
from .targets import TargetSpec


@dataclass
class ConversionReport:
    selected: int = 0
    already_done: int = 0
    written: int = 0
    steps: int = 0
    skipped_unsuccessful: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[tuple[str, str]] = field(default_factory=list)  # (key, message) from metadata["warnings"]
    dropped: list[tuple[str, str]] = field(default_factory=list)  # (key, reason): the source's own rules
    notes: list[str] = field(default_factory=list)  # the converters' one-line summaries
    idle_steps_dropped: dict[str, int] = field(default_factory=dict)  # key -> steps trimmed (a trim_idle run)
    seconds: float = 0.0

    def merge(self, other: ConversionReport) -> ConversionReport:
        self.selected += other.selected
        self.already_done += other.already_done
        self.written += other.written
        self.steps += other.steps
        self.skipped_unsuccessful += other.skipped_unsuccessful
        self.failed += other.failed
        self.warnings += other.warnings
        self.dropped += other.dropped
        self.notes += other.notes
        self.idle_steps_dropped.update(other.idle_steps_dropped)
        self.seconds = max(self.seconds, other.seconds)
        return self

    def summary(self) -> str:
        rate = f", {self.steps / self.seconds:.1f} steps/s" if self.seconds > 0 and self.steps else ""
        parts = [f"{self.written} episodes written ({self.steps} steps{rate})"]
        if self.already_done:
            parts.append(f"{self.already_done} already in the store")
        if self.skipped_unsuccessful:
            parts.append(f"{self.skipped_unsuccessful} unsuccessful skipped (--success-only)")
        if self.dropped:
            parts.append(f"{len(self.dropped)} dropped by the source's rules")
        if self.failed:
            parts.append(f"{len(self.failed)} failed")
        if self.warnings:
            parts.append(f"{len(self.warnings)} warnings (kept in the episodes' metadata)")
        if self.idle_steps_dropped:
            removed = self.idle_steps_dropped.values()
            trimmed = sum(1 for n in removed if n)
            parts.append(
                f"{sum(removed)} idle steps dropped by --trim-idle ({trimmed} of {len(removed)} episodes trimmed)"
            )
        return "; ".join(parts)


def select(items: list[Item], episodes: slice = slice(None), shard: tuple[int, int] = (0, 1)) -> list[Item]:
    """Items in the ``episodes`` range (by position in the listing) that belong to shard i of n.

    Items that name a ``group`` (their input file) are sharded by group, so no two shards read the same
    file; others are dealt out by ordinal."""
    chosen = items[episodes]
    i, n = shard
    return [it for it in chosen if (it.group if it.group is not None else it.ordinal) % n == i]


def run_conversion(
    converter: Converter,
    out: str,
    *,
    episodes: slice = slice(None),
    shard: tuple[int, int] = (0, 1),
    strict: bool = False,
    success_only: bool = False,
    encoding: str = "jpeg",
    quality: int = 95,
    crf: int | None = None,
    gop: int | None = None,
    targets: TargetSpec = TargetSpec(),
    progress=None,
    on_error=None,
    on_warning=None,
    on_drop=None,
    session: str | None = None,
    durable: bool = True,
) -> ConversionReport:
    """Convert the selected items of ``converter`` into the store at ``out``; resumable and shard-safe.

    ``progress(advance, description, total=None)``, ``on_error(key, message)``, ``on_warning(key, message)`` and
    ``on_drop(key, reason)`` are optional callbacks; each problem reaches exactly one of them, once.
    ``durable``: each commit is flushed to the disk first (``StoreWriter``; False: ``--no-fsync``).
    Converters report non-fatal problems with ``episode.add_warning`` and deliberate drops by yielding
    ``errors.Dropped`` (see ``e2data.converters.base`` for the whole rule). ``crf``/``gop`` apply to a video
    ``encoding`` (av1, h264; the codec's defaults where None) and are part of its run key.
    """
    t0 = time.perf_counter()
    report = ConversionReport()
    try:
        video = images.video_settings(encoding, crf, gop)
    except ValueError as exc:
        raise E2DataError(str(exc)) from None
    run = RunInfo(
        source=converter.name,
        input=converter.input_description(),
        options={
            **converter.run_options(),
            "encoding": encoding,
            "quality": quality,
            "horizon": targets.horizon,
            "stride": targets.stride,
            "success_only": success_only,
            **({} if video is None else {"crf": video[0], "gop": video[1]}),
        },
        shard=shard,
    )
    if session:  # the shards of one distributed run share it: their episodes are ordered as one run's
        run.session = session
    writer = StoreWriter(
        out, run, encoding=encoding, quality=quality, targets=targets, durable=durable, crf=crf, gop=gop
    )
    done = Store(out).committed_keys(run.key) if is_store(out) else set()
    chosen = select(converter.items(), episodes, shard)
    report.selected = len(chosen)
    todo = [it for it in chosen if it.key not in done]
    report.already_done = len(chosen) - len(todo)
    if progress:
        progress(0, f"{converter.name}: {len(todo)} to convert", total=len(todo))
    try:
        for item, result in converter.episodes(todo):
            if isinstance(result, Dropped):
                report.dropped.append((item.key, str(result)))
                if on_drop:
                    on_drop(item.key, str(result))
            elif isinstance(result, Exception):
                if stops_the_run(result):
                    raise result
                msg = str(result) if isinstance(result, E2DataError) else f"{type(result).__name__}: {result}"
                if not isinstance(result, EpisodeError):
                    msg = f"episode {item.key}: {msg}"
                if strict:
                    raise E2DataError(f"{msg} (stopped: --strict)")
                report.failed.append((item.key, msg))
                if on_error:
                    on_error(item.key, msg)
            elif success_only and result.success is False:
                report.skipped_unsuccessful += 1
            else:
                try:
                    record = writer.write(result, item.key, item.ordinal, wait=False)  # commits overlap the next
                except EpisodeError as exc:
                    if strict:
                        raise E2DataError(f"{exc} (stopped: --strict)") from None
                    report.failed.append((item.key, str(exc)))
                    if on_error:
                        on_error(item.key, str(exc))
                else:
                    if record is None:  # the same episode (identity) is already in the store
                        report.already_done += 1
                    else:
                        report.written += 1
                        report.steps += len(result)
                        if converter.options.get("trim_idle"):  # what the transform just removed (metadata)
                            trim = result.metadata.get("trim_idle") or {}
                            report.idle_steps_dropped[item.key] = int(trim.get("removed", 0))
                        for w in result.metadata.get("warnings", []) or []:
                            report.warnings.append((item.key, str(w)))
                            if on_warning:
                                on_warning(item.key, str(w))
            if progress:
                progress(1, f"{converter.name}: {item.key}")
    finally:
        try:
            writer.wait()  # every episode written is committed, also when the run stops early
        finally:
            converter.close()
    note = converter.summary()
    if note:
        report.notes.append(note)
    report.seconds = time.perf_counter() - t0
    return report
