"""Shared CLI pieces: the consoles, the --store and --json options, and the one-line error handling.

Everything e2data prints goes through the two consoles here, and both have rich markup **off**: paths,
episode keys and messages come from users and data, and ``[/]`` or ``[bold]`` in them must print as written
(and never raise ``MarkupError``). e2data's own colours are added with ``tagged`` (a styled ``Text`` label),
never by markup in a string; table cells that need a colour are ``Text`` objects.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import re
from typing import Annotated

import typer
from rich.console import Console
from rich.text import Text

from ..errors import E2DataError
from ..selection import split_list  # noqa: F401  (the commands' comma lists, re-exported)
from ..sim import MAX_RENDER_SIZE  # noqa: F401  (the --size bound of every renderer, re-exported)

console = Console(stderr=True, markup=False, highlight=False)  # progress, warnings, errors
# Results are never hard-wrapped (soft_wrap): a result line stays one line in a pipe or a file whatever its
# length, and a terminal folds it; tables are laid out to the width all the same.
out = Console(markup=False, highlight=False, soft_wrap=True)  # results (stdout)


VERBOSE_ENVIRONMENT = {"SVT_LOG": "3", "TF_CPP_MIN_LOG_LEVEL": "0"}  # the libraries' info levels


def show_library_messages() -> None:
    """``e2data --verbose``: the libraries' own messages on stderr, which e2data keeps to errors by default:
    the SVT-AV1 encoder's banner and settings (``export lerobot --video av1``; ``formats/video.py``),
    TensorFlow's C++ log (``converters/rlds_reader.py``) and Python logging at INFO (absl and tensorflow-
    datasets, Dask). Set through the environment where the user has not set it, so worker processes inherit
    it; call before the libraries load."""
    import logging
    import os
    import sys

    for key, value in VERBOSE_ENVIRONMENT.items():
        os.environ.setdefault(key, value)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")


_ROW = re.compile(r"^(?:[-*] |\d+\. )")  # a list item starts a line of its own


def reflow(text: str | None) -> str | None:
    """A help text with the line breaks inside each paragraph joined, so it wraps at the terminal's width and
    not where the docstring was broken (rich keeps single line breaks). Paragraphs are separated by blank
    lines; a list item (``- ``, ``* ``, ``1. ``) starts a new line, its continuation lines are joined to it; a
    paragraph that opens with ``\\b`` is kept as written."""
    if not text:
        return text
    paragraphs = []
    for p in inspect.cleandoc(text).split("\n\n"):
        if p.startswith("\b"):
            paragraphs.append(p)
            continue
        rows: list[str] = []
        for line in p.splitlines():
            if rows and not _ROW.match(line.strip()):
                rows[-1] += " " + line.strip()
            else:
                rows.append(line.strip())
        paragraphs.append("\n".join(rows))
    return "\n\n".join(paragraphs)


def reflow_help(app: typer.Typer) -> None:
    """``reflow`` the help of every command of ``app`` and of its sub-apps (their docstrings or ``help=``)."""
    for info in app.registered_commands:
        info.help = reflow(info.help if info.help is not None else inspect.getdoc(info.callback))
    for group in app.registered_groups:
        if group.typer_instance is not None:
            reflow_help(group.typer_instance)


def json_option(help: str = "Print the summary as JSON on stdout (messages stay on stderr)."):
    """The ``--json`` flag of a command (a bool, default False: what it prints there is ``help``'s to say).
    Every command's ``--json`` is this one; with it the command prints its summary with ``print_json``."""
    return Annotated[bool, typer.Option("--json", help=help)]


JsonOpt = json_option()
StoreOpt = Annotated[
    str | None,
    typer.Option(
        "--store", "-s", help="Store path or URL \\[default: $E2DATA_STORE, then ./store.zarr].", show_default=False
    ),
]


def print_json(data) -> None:
    """The machine-readable summary of a command (``--json``): plain JSON on stdout, nothing else there."""
    import json

    print(json.dumps(data, indent=2, default=str))


def tagged(label: str, style: str, message: str, to: Console = console) -> None:
    """One line: a styled ``label`` (ours) followed by ``message`` printed verbatim (never parsed as markup)."""
    to.print(Text.assemble((label, style), " ", str(message)), soft_wrap=True)


def fail(message: str, code: int = 1) -> None:
    tagged("error:", "bold red", message)
    raise typer.Exit(code)


def user_errors(fn):
    """Turn E2DataError (user mistakes, bad input) into one line on stderr and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except E2DataError as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            console.print("interrupted")
            raise typer.Exit(130) from None

    return wrapper


def progress_bar():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}", markup=False),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


@contextlib.contextmanager
def progress_callback(description: str):
    """A ``progress(advance, description, total=None)`` callback (what ``run_conversion``, ``train`` and
    ``evaluate_metaworld`` take) drawing a bar on stderr. The bar appears at the first call, so an error
    raised before the work starts stays one line."""
    bar = progress_bar()
    task = None

    def progress(advance, text, total=None):
        nonlocal task
        if task is None:
            bar.start()
            task = bar.add_task(description, total=None)
        bar.update(task, advance=advance, description=text, **({"total": total} if total is not None else {}))

    try:
        yield progress
    finally:
        bar.stop()
