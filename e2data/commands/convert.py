"""`e2data convert <source>`: the sub-app, the options every source shares, and the shared runner."""

from __future__ import annotations

import functools
import inspect
import typing
from dataclasses import asdict, dataclass, fields
from typing import Annotated

import typer

from .common import JsonOpt, console, out, print_json, progress_bar, progress_callback, tagged, user_errors

MAX_WARNINGS_SHOWN = 20  # per run; the rest are counted (every warning stays in its episode's metadata)

app = typer.Typer(
    help="Convert a source dataset into an e2data store (one sub-command per source).",
    no_args_is_help=True,
    rich_markup_mode="rich",
)

OutOpt = Annotated[str, typer.Option("--out", "-o", help="Store to write or append to (created if missing).")]
EpisodesOpt = Annotated[
    str | None, typer.Option("--episodes", help="Select input items by position, e.g. 0:100.", show_default=False)
]
ShardOpt = Annotated[
    str | None,
    typer.Option(
        "--shard",
        help="Convert only part i of n (i/n), e.g. 0/4; parts can run anywhere into one store.",
        show_default=False,
    ),
]
WorkersOpt = Annotated[
    int, typer.Option("--workers", min=1, help="Parallel worker processes (Dask); 1 = in this process.")
]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Dask scheduler address (tcp://host:8786) to shard the run across machines.",
        show_default=False,
    ),
]
StrictOpt = Annotated[
    bool, typer.Option("--strict", help="Stop at the first bad episode instead of reporting and skipping it.")
]
SuccessOnlyOpt = Annotated[bool, typer.Option("--success-only", help="Keep only successful episodes.")]
FormatOpt = Annotated[str, typer.Option("--image-format", help="jpeg (lossy, small) or png (lossless).")]
QualityOpt = Annotated[int, typer.Option("--jpeg-quality", min=1, max=100, help="JPEG quality when encoding frames.")]
HorizonOpt = Annotated[int, typer.Option("--horizon", min=1, help="Target chunk length H (steps k = 1..H).")]
StrideOpt = Annotated[int, typer.Option("--stride", min=1, help="Steps between consecutive targets.")]
NoFsyncOpt = Annotated[
    bool, typer.Option("--no-fsync", help="Do not flush commits to disk (scratch stores: faster, not power-safe).")
]


@dataclass
class Common:
    """The options every conversion shares (added to each source's command by ``command``)."""

    out: OutOpt = "store.zarr"
    episodes: EpisodesOpt = None
    shard: ShardOpt = None
    workers: WorkersOpt = 1
    scheduler: SchedulerOpt = None
    strict: StrictOpt = False
    success_only: SuccessOnlyOpt = False
    image_format: FormatOpt = "jpeg"
    jpeg_quality: QualityOpt = 95
    horizon: HorizonOpt = 32
    stride: StrideOpt = 1
    no_fsync: NoFsyncOpt = False
    as_json: JsonOpt = False


def command(name: str, example: str, target: typer.Typer | None = None, exclude=()):
    """Register ``fn(common: Common, **source_options)`` as a command whose options are the source's own
    followed by the shared ones (minus ``exclude``), so flags, defaults and help are the same everywhere."""

    def deco(fn):
        sig = inspect.signature(fn, eval_str=True)
        hints = typing.get_type_hints(Common, include_extras=True)
        own = [p for p in sig.parameters.values() if p.name != "common"]
        shared = [
            inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=hints[f.name])
            for f in fields(Common)
            if f.name not in exclude and f.name not in sig.parameters
        ]
        shared_names = [p.name for p in shared]

        @functools.wraps(fn)
        def wrapper(**kw):
            common = Common(**{n: kw.pop(n) for n in shared_names})
            return fn(common, **kw)

        params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own] + shared
        wrapper.__signature__ = sig.replace(parameters=params)
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        (target or app).command(name, epilog=f"Example: {example}")(user_errors(wrapper))
        return fn

    return deco


def run_common(source: str, options: dict, c: Common) -> None:
    run(
        source,
        options,
        c.out,
        c.episodes,
        c.shard,
        c.workers,
        c.scheduler,
        c.strict,
        c.success_only,
        c.image_format,
        c.jpeg_quality,
        c.horizon,
        c.stride,
        as_json=c.as_json,
        no_fsync=c.no_fsync,
    )


def run(
    source: str,
    options: dict,
    out_path: str,
    episodes,
    shard,
    workers,
    scheduler,
    strict,
    success_only,
    image_format,
    jpeg_quality,
    horizon,
    stride,
    as_json: bool = False,
    no_fsync: bool = False,
) -> None:
    """Run one conversion from the CLI: build the converter, run (locally or on Dask), print the report
    (with ``as_json`` the report as JSON on stdout; the per-episode lines stay on stderr)."""
    from ..converters import make_converter
    from ..errors import E2DataError
    from ..pipeline import run_conversion
    from ..selection import parse_range, parse_shard
    from ..targets import TargetSpec

    if image_format not in ("jpeg", "png"):
        raise E2DataError(f"--image-format {image_format!r}: expected jpeg or png")
    if workers < 1:
        raise E2DataError(f"--workers {workers}: expected 1 (this process) or more worker processes")
    sel, shard_t = parse_range(episodes), parse_shard(shard)
    kwargs = dict(
        episodes=sel,
        strict=strict,
        success_only=success_only,
        encoding=image_format,
        quality=jpeg_quality,
        targets=TargetSpec(horizon=horizon, stride=stride),
        durable=not no_fsync,
    )
    warnings_shown = 0

    def on_error(key, msg):
        tagged("skipped", "yellow", msg)

    def on_warning(key, msg):
        nonlocal warnings_shown
        warnings_shown += 1
        if warnings_shown <= MAX_WARNINGS_SHOWN:
            tagged("warning", "yellow", f"episode {key}: {msg}")
        elif warnings_shown == MAX_WARNINGS_SHOWN + 1:
            tagged(
                "warning",
                "yellow",
                "more warnings follow; they are recorded in each episode's metadata (metadata.warnings)",
            )

    def on_drop(key, reason):
        tagged("dropped", "cyan", reason)

    if workers > 1 or scheduler:
        from ..parallel import run_distributed

        if shard:
            raise E2DataError("--shard and --workers/--scheduler are exclusive: the parallel run makes its own shards")
        with progress_callback(source) as progress:  # fed by the workers' Dask events, in the client's thread
            report = run_distributed(
                source, options, out_path, workers=workers, scheduler=scheduler, progress=progress, **kwargs
            )
        for key, msg in report.failed:  # the parallel run reports when its shards are done
            on_error(key, msg)
        for key, msg in report.warnings:
            on_warning(key, msg)
        for key, reason in report.dropped:
            on_drop(key, reason)
    else:
        from ..store.layout import create_or_open

        converter = make_converter(source, **options)  # bad options fail here, before anything is written
        create_or_open(out_path)
        with progress_bar() as bar:
            task = bar.add_task(source, total=None)

            def progress(advance, description, total=None):
                bar.update(
                    task, advance=advance, description=description, **({"total": total} if total is not None else {})
                )

            report = run_conversion(
                converter,
                out_path,
                shard=shard_t,
                progress=progress,
                on_error=on_error,
                on_warning=on_warning,
                on_drop=on_drop,
                **kwargs,
            )
    for note in report.notes:
        console.print(note, highlight=False, soft_wrap=True)
    if warnings_shown > MAX_WARNINGS_SHOWN:
        console.print(f"{warnings_shown} warnings in all", highlight=False)
    if as_json:
        print_json({"store": out_path, **asdict(report)})
    else:
        out.print(f"{out_path}: {report.summary()}", highlight=False)
    if report.failed:
        console.print(f"{len(report.failed)} episode(s) could not be converted (listed above); the rest were written.")
        raise typer.Exit(3)
