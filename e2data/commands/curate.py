"""`e2data curate`: copy a filtered subset of a store into another store."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from . import convert
from .common import StoreOpt, split_list


def register(app: typer.Typer) -> None:
    convert.command("curate", "e2data curate --store store.zarr --out picks.zarr --tasks pick-place-v3 --success-only --min-steps 20",
              target=app)(curate)


def curate(
    common: convert.Common,
    out: Annotated[str, typer.Option("--out", "-o", help="Store to write the subset into (created if missing).")],
    store: StoreOpt = None,
    sources: Annotated[Optional[str], typer.Option("--sources", help="Keep these sources (comma-separated).", show_default=False)] = None,
    tasks: Annotated[Optional[str], typer.Option("--tasks", help="Keep these tasks (comma-separated).", show_default=False)] = None,
    robots: Annotated[Optional[str], typer.Option("--robots", help="Keep these robots (comma-separated).", show_default=False)] = None,
    cameras: Annotated[Optional[str], typer.Option("--cameras", help="Keep only these cameras; episodes lacking one are dropped.", show_default=False)] = None,
    min_steps: Annotated[int, typer.Option("--min-steps", min=1, help="Drop episodes shorter than this.")] = 1,
    calibrated_only: Annotated[bool, typer.Option("--calibrated-only", help="Drop episodes with an uncalibrated camera.")] = False,
):
    """Copy the episodes of a store that pass the filters into another store.

    JPEG frames are copied byte for byte, poses and calibration as stored; targets are recomputed, so
    --horizon/--stride re-target a copy. Resumable and shardable like every conversion.
    """
    from ..store.reader import default_store_path

    options = dict(input=default_store_path(store), sources=split_list(sources), tasks=split_list(tasks),
                   robots=split_list(robots), cameras=split_list(cameras), min_steps=min_steps,
                   calibrated_only=calibrated_only)
    common.out = out
    convert.run_common("store", options, common)
