"""`e2data convert <source>`: the sub-app (one command per declared source), the options every source
shares, and the shared runner.

Each source's command is generated from its declaration (``e2data.converters.sources()``, a
``converters.options.Source``): its flags, defaults and help from the fields of its options dataclass, then the
shared options of ``Common`` that the source does not declare itself, the hidden refusals of its retired
spellings (``commands/flags.py``), its help text and its example. The command converts with ``run_common``; a
source whose command does more (``rlds --inspect``, robosuite's replay or ``--generate``, libero's
``--no-sim``, metaworld's ``--count``/``--start``) has a module ``commands/convert_<source>.py`` whose
``run(options, common)`` is called instead.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import typing
from dataclasses import asdict, dataclass, fields
from typing import Annotated, Any

import typer

from ..converters.options import Source, flag_of
from . import flags
from .common import JsonOpt, console, out, print_json, progress_bar, progress_callback, tagged, user_errors

MAX_WARNINGS_SHOWN = 20  # per run; the rest are counted (every warning stays in its episode's metadata)

HELP = "Convert a source dataset into an e2data store (one sub-command per source)."

OutOpt = Annotated[str, typer.Option("--out", "-o", help="Store to write or append to (created if missing).")]
ItemsOpt = Annotated[
    str | None,
    typer.Option(
        "--items",
        help="Convert only the input items at these positions (the source's listing order), e.g. 0:100.",
        show_default=False,
    ),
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
FormatOpt = Annotated[
    str,
    typer.Option(
        "--image-format",
        help="jpeg (lossy, one image per frame), png (lossless), or video: av1 or h264 (closed GOPs of --gop "
        "frames, exact random access by step; docs/store.md).",
    ),
]
QualityOpt = Annotated[int, typer.Option("--jpeg-quality", min=1, max=100, help="JPEG quality when encoding frames.")]
CrfOpt = Annotated[
    int | None,
    typer.Option(
        "--crf", min=0, help="Video rate factor, lower = better (default 30 for av1, 20 for h264).", show_default=False
    ),
]
GopOpt = Annotated[
    int | None,
    typer.Option(
        "--gop",
        min=1,
        help="Video frames per GOP: a random frame costs up to GOP decodes (default 8 for av1, 2 for h264).",
        show_default=False,
    ),
]
HorizonOpt = Annotated[int, typer.Option("--horizon", min=1, help="Target chunk length H (steps k = 1..H).")]
StrideOpt = Annotated[int, typer.Option("--stride", min=1, help="Steps between consecutive targets.")]
NoFsyncOpt = Annotated[
    bool, typer.Option("--no-fsync", help="Do not flush commits to disk (scratch stores: faster, not power-safe).")
]


@dataclass
class Common:
    """The options every conversion shares (added to each convert command, and to `curate`, by ``_with_common``)."""

    out: OutOpt = "store.zarr"
    items: ItemsOpt = None
    shard: ShardOpt = None
    workers: WorkersOpt = 1
    scheduler: SchedulerOpt = None
    strict: StrictOpt = False
    success_only: SuccessOnlyOpt = False
    image_format: FormatOpt = "jpeg"
    jpeg_quality: QualityOpt = 95
    crf: CrfOpt = None
    gop: GopOpt = None
    horizon: HorizonOpt = 32
    stride: StrideOpt = 1
    no_fsync: NoFsyncOpt = False
    as_json: JsonOpt = False


def _with_common(own: list[inspect.Parameter], call, exclude=()):
    """A callback with the parameters ``own`` followed by the shared ones (``Common``'s fields but ``exclude``
    and those ``own`` declares itself) that calls ``call(common, **own_values)``."""
    hints = typing.get_type_hints(Common, include_extras=True)
    own_names = {p.name for p in own}
    shared = [
        inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=hints[f.name])
        for f in fields(Common)
        if f.name not in exclude and f.name not in own_names
    ]
    shared_names = [p.name for p in shared]

    def callback(**kw):
        common = Common(**{n: kw.pop(n) for n in shared_names})
        return call(common, **kw)

    params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own] + shared
    callback.__signature__ = inspect.Signature(params)
    callback.__annotations__ = {p.name: p.annotation for p in params}
    return callback


def command(name: str, example: str, target: typer.Typer, exclude=()):
    """Register ``fn(common: Common, **own_options)`` on ``target`` as a command whose options are its own
    followed by the shared ones (minus ``exclude``), its docstring the help (``e2data curate`` is one)."""

    def deco(fn):
        own = [p for p in inspect.signature(fn, eval_str=True).parameters.values() if p.name != "common"]
        callback = _with_common(own, fn, exclude)
        callback.__name__, callback.__doc__ = fn.__name__, fn.__doc__
        target.command(name, epilog=f"Example: {example}")(user_errors(callback))
        return fn

    return deco


def _parameter(field: dataclasses.Field, hint: Any) -> inspect.Parameter:
    """The command-line parameter of one field of a source's options dataclass (its ``converters.options.Flag``):
    a value parsed by the flag's ``parse`` is given as text (``str``, or ``str | None`` with no default)."""
    flag = flag_of(field)
    name = flag.name(field.name)
    names = [f"{name}/--no-{name[2:]}" if flag.negatable else name, *([flag.short] if flag.short else [])]
    default = flag.default(field)
    if flag.parse is not None:
        hint = str | None if default is None else str
    spec = typer.Option(*names, help=flag.help, show_default=flag.show_default, min=flag.min, max=flag.max)
    required = flag.required or default is dataclasses.MISSING
    return inspect.Parameter(
        field.name,
        inspect.Parameter.KEYWORD_ONLY,
        default=inspect.Parameter.empty if required else default,
        annotation=Annotated[hint, spec],
    )


def source_command(target: typer.Typer, source: Source) -> None:
    """Add ``<source.name>`` to ``target`` (the convert sub-app): the options of ``source.options`` (the fields
    with a flag, in their order) followed by the shared ones, ``source.help`` and ``source.example``. It runs
    ``commands/convert_<name>.py``'s ``run(options, common)`` where that module exists, else ``run_common``."""
    cls = source.options
    hints = typing.get_type_hints(cls)
    own = [_parameter(f, hints[f.name]) for f in fields(cls) if flag_of(f).cli]
    own += flags.retired_parameters(f"convert {source.name}")

    def call(common: Common, **values):
        options = cls.from_command_line(values)
        missing = options.missing_input()  # before the source's libraries load (tensorflow: seconds)
        if missing:
            from ..errors import E2DataError

            raise E2DataError(missing)
        module = f"{__package__}.convert_{source.name}"
        if importlib.util.find_spec(module) is not None:
            return importlib.import_module(module).run(options, common)
        return run_common(source.name, options.converter_options(), common)

    callback = _with_common(own, call)
    callback.__name__ = source.name
    target.command(source.name, help=source.help, epilog=f"Example: {source.example}")(user_errors(callback))


def register(app: typer.Typer) -> None:
    """Add ``convert`` with one command per declared source (``e2data.converters.sources()``)."""
    from ..converters import sources

    sub = typer.Typer(help=HELP, no_args_is_help=True, rich_markup_mode="rich")
    for source in sources().values():
        if source.options is not None:
            source_command(sub, source)
    app.add_typer(sub, name="convert")


def run_common(source: str, options: dict, c: Common) -> None:
    run(
        source,
        options,
        c.out,
        c.items,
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
        crf=c.crf,
        gop=c.gop,
    )


def run(
    source: str,
    options: dict,
    out_path: str,
    items,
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
    crf: int | None = None,
    gop: int | None = None,
) -> None:
    """Run one conversion from the CLI: build the converter, run (locally or on Dask), print the report
    (with ``as_json`` the report as JSON on stdout; the per-episode lines stay on stderr)."""
    from ..converters import make_converter
    from ..errors import E2DataError
    from ..images import video_settings
    from ..pipeline import run_conversion
    from ..selection import parse_range, parse_shard
    from ..targets import TargetSpec

    try:
        video_settings(image_format, crf, gop)
    except ValueError as exc:
        raise E2DataError(str(exc)) from None
    if workers < 1:
        raise E2DataError(f"--workers {workers}: expected 1 (this process) or more worker processes")
    sel, shard_t = parse_range(items), parse_shard(shard)
    kwargs = dict(
        episodes=sel,
        strict=strict,
        success_only=success_only,
        encoding=image_format,
        quality=jpeg_quality,
        crf=crf,
        gop=gop,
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
