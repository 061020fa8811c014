"""`e2data curate`: copy a filtered subset of a store into another store."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert
from .common import StoreOpt, split_list
from .selection import EpisodeListOpt, SplitOpt, WhereOpt


def register(app: typer.Typer) -> None:
    convert.command(
        "curate",
        'e2data curate --store s.zarr --out small.zarr --where "success AND calibrated" '
        "--trim-idle --resize 128 --horizon 16 | e2data curate --store s.zarr --out video.zarr --image-format av1 "
        "--crf 30 --gop 8 --episodes 0:2 (a video copy of two episodes)",
        target=app,
        exclude=("items",),
    )(curate)


def curate(
    common: convert.Common,
    out: Annotated[str, typer.Option("--out", "-o", help="Store to write the subset into (created if missing).")],
    store: StoreOpt = None,
    sources: Annotated[
        str | None, typer.Option("--sources", help="Keep these sources (comma-separated).", show_default=False)
    ] = None,
    tasks: Annotated[
        str | None, typer.Option("--tasks", help="Keep these tasks (comma-separated).", show_default=False)
    ] = None,
    robots: Annotated[
        str | None, typer.Option("--robots", help="Keep these robots (comma-separated).", show_default=False)
    ] = None,
    cameras: Annotated[
        str | None,
        typer.Option(
            "--cameras", help="Keep only these cameras; episodes lacking one are dropped.", show_default=False
        ),
    ] = None,
    min_steps: Annotated[int, typer.Option("--min-steps", min=1, help="Drop episodes shorter than this.")] = 1,
    calibrated_only: Annotated[
        bool, typer.Option("--calibrated-only", help="Drop episodes with an uncalibrated camera.")
    ] = False,
    where: WhereOpt = None,
    episodes: EpisodeListOpt = None,
    split: SplitOpt = None,
    trim_idle: Annotated[
        bool,
        typer.Option(
            "--trim-idle",
            help="Drop idle steps (openpi's DROID rule: velocity change < 1e-3/s; idle runs >= 7 removed, "
            "kept runs >= 16; DROID's own keep ranges win).",
        ),
    ] = False,
    resize: Annotated[
        int | None,
        typer.Option(
            "--resize",
            min=8,
            help="Re-encode frames to fit SxS px (aspect kept, K scaled exactly).",
            show_default=False,
        ),
    ] = None,
    upright: Annotated[
        bool,
        typer.Option(
            "--upright",
            help="Rotate upside-down cameras (image down = world up, e.g. Meta-world corner/corner2) by 180 deg "
            "about the optical axis, K and pose adjusted exactly.",
        ),
    ] = False,
    reencode: Annotated[
        bool,
        typer.Option(
            "--reencode",
            help="Decode and encode a video store's frames even where its GOPs could be copied (the same codec, "
            "--crf and --gop, no change of pixels); the copies are new episodes (their own ids).",
        ),
    ] = False,
):
    """Copy the episodes of a store that pass the filters into another store.

    JPEG frames are copied byte for byte, poses and calibration as stored, unless --resize or --upright
    change them (then they are re-encoded, and the change is recorded per camera); targets are recomputed,
    so --horizon/--stride re-target a copy and --trim-idle's cuts are respected. --image-format transcodes
    the frames (jpeg, png, or video: av1/h264 with --crf and --gop, docs/store.md); a transcoded episode is
    a new copy (its own id, the parent's recorded). A video store's GOPs are copied as they are, never
    decoded, into the same --image-format, --crf and --gop where no option changes their pixels (a
    --trim-idle that cuts a GOP re-encodes that episode); else, or with --reencode, its frames are decoded
    and encoded again. Depth and robot masks are copied losslessly. Resumable and shardable like every
    conversion.
    """
    from ..curation.select import format_indices, select_episodes
    from ..store.reader import default_store_path, open_store

    path = default_store_path(store)
    select = None
    if where or episodes or split:  # the shared selection, resolved here (the converter takes indices)
        select = format_indices(select_episodes(open_store(path), where=where, episodes=episodes, split=split))
        if not select:
            from ..errors import E2DataError

            raise E2DataError(f"no episode of {path} matches the selection")
    options = dict(
        input=path,
        sources=split_list(sources),
        tasks=split_list(tasks),
        robots=split_list(robots),
        cameras=split_list(cameras),
        min_steps=min_steps,
        calibrated_only=calibrated_only,
        where=where,
        split=split,
        episodes=episodes,
        select=select,
        trim_idle=trim_idle,
        resize=resize,
        upright=upright,
        reencode=reencode,
    )
    common.out = out
    convert.run_common("store", options, common)
