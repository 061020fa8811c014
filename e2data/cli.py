"""The `e2data` command line (Typer). Each command lives in its own module under ``e2data/commands``."""

from __future__ import annotations

import importlib
import importlib.util

import typer

from ._version import __version__

app = typer.Typer(
    name="e2data",
    help="Turn robot-manipulation datasets into one calibrated store for embodiment-equivariant VLA policies.\n\n"
    "Example: e2data convert metaworld --tasks pick-place-v3 --episodes 5 --out store.zarr && e2data info --store store.zarr",
    no_args_is_help=True,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
)

# Modules that register commands on `app` (or on the convert sub-app). Missing ones are skipped.
COMMAND_MODULES = [
    "convert_metaworld", "convert_droid", "convert_maniskill", "convert_libero", "convert_robosuite", "convert_custom", "convert_rlds", "convert_lerobot",
    "info", "validate", "view", "train", "evaluate", "evaluate_robosuite", "calibrate", "curate", "episodes", "split", "stats", "export", "delete", "merge",
]


def _version(value: bool):
    if value:
        typer.echo(f"e2data {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version.")):
    pass


def _register() -> None:
    from .commands import convert

    app.add_typer(convert.app, name="convert")
    for name in COMMAND_MODULES:
        mod = f"e2data.commands.{name}"
        if importlib.util.find_spec(mod) is None:
            continue
        m = importlib.import_module(mod)
        if hasattr(m, "register"):
            m.register(app)


_register()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
