"""The `e2data` command line (Typer). Each command lives in its own module under ``e2data/commands``.

``e2data.cli.app`` is the whole command line, every command registered. A new process (``main``) that runs
one command registers only the module of that name where there is one (``e2data info`` imports and
registers ``commands/info.py`` alone; ``e2data convert droid`` the convert sub-app, generated from the
source declarations), so a command pays for building no other command's module and Typer parameters.
``e2data --help`` and any command that is not a module's name
(``e2data query``, ``e2data eval``...) get the whole app.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

import typer

from ._version import __version__

# Modules that register commands on the app, by their ``register(app)``, in this order. Missing ones are
# skipped. ``convert`` adds one command per source of ``e2data.converters`` (a new source needs no entry here).
COMMAND_MODULES = [
    "convert",
    "info",
    "validate",
    "view",
    "train",
    "evaluate",
    "evaluate_robosuite",
    "calibrate",
    "curate",
    "episodes",
    "split",
    "stats",
    "export",
    "delete",
    "merge",
]


def _version(value: bool):
    if value:
        typer.echo(f"e2data {__version__}")
        raise typer.Exit()


def _main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version."),
    verbose: bool = typer.Option(
        False,
        "--verbose",
        help="Also show the libraries' own messages on stderr (encoder banners, TensorFlow and absl logs), "
        "which are kept to errors by default. Before the command: e2data --verbose export lerobot ...",
    ),
):
    if verbose:
        from .commands.common import show_library_messages

        show_library_messages()


def build_app(modules: list[str] | None = None) -> typer.Typer:
    """The Typer app with the commands of ``modules`` (default: all of ``COMMAND_MODULES``)."""
    app = typer.Typer(
        name="e2data",
        help="Turn robot-manipulation datasets into one calibrated store for embodiment-equivariant VLA policies.\n\n"
        "Example: e2data convert metaworld --tasks pick-place-v3 --count 5 --out store.zarr && "
        "e2data info --store store.zarr",
        no_args_is_help=True,
        rich_markup_mode="rich",
        context_settings={"help_option_names": ["-h", "--help"]},
    )
    app.callback()(_main)
    for name in COMMAND_MODULES if modules is None else modules:
        mod = f"e2data.commands.{name}"
        if importlib.util.find_spec(mod) is None:
            continue
        m = importlib.import_module(mod)
        if hasattr(m, "register"):
            m.register(app)
    from .commands.common import reflow_help

    reflow_help(app)  # help paragraphs wrap at the terminal's width, not at the docstrings' line breaks
    return app


def _command(argv: list[str]) -> str | None:
    """The command a command line runs: its first word that is not an option."""
    return next((a for a in argv if not a.startswith("-")), None)


def __getattr__(name: str):
    if name == "app":  # the whole command line, built on first use (tests, docs)
        app = globals()["app"] = build_app()
        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    command = _command(sys.argv[1:])
    build_app([command] if command in COMMAND_MODULES else None)()


if __name__ == "__main__":
    main()
