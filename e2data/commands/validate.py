"""`e2data validate`."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import JsonOpt, StoreOpt, fail, out, print_json, progress_bar, user_errors
from .selection import EpisodeListOpt, SplitOpt, WhereOpt, selected


def register(app: typer.Typer) -> None:
    app.command(
        "validate", epilog="Example: e2data validate --store store.zarr --episodes 0:10 --where \"source = 'droid'\""
    )(validate)


@user_errors
def validate(
    store: StoreOpt = None,
    episodes: EpisodeListOpt = None,
    where: WhereOpt = None,
    split: SplitOpt = None,
    min_visible: Annotated[
        float,
        typer.Option(
            "--min-visible",
            min=0,
            max=1,
            help="Fraction of steps where the end-effector must project inside each fixed, calibrated camera.",
        ),
    ] = 0.5,
    decode_frames: Annotated[
        str,
        typer.Option(
            "--decode-frames",
            help="Decode 'ends' (first and last frame), 'all' or 'none'; 'all' also verifies checksums.",
        ),
    ] = "ends",
    checksums: Annotated[
        bool,
        typer.Option(
            "--checksums",
            help="Verify every frame's crc32 and each episode's content digest (reads every frame's bytes).",
        ),
    ] = False,
    as_json: JsonOpt = False,
):
    """Check a store: its index (damaged metadata, overlapping rows, duplicate episodes), every array against
    the schema, missing chunks, frame index and (--checksums) frame crc32s, finite values, rigid rotations
    (det +1), sane K, stored targets equal to targets recomputed from the poses, and the end-effector
    projecting in front of and inside the fixed cameras.

    Prints one line per failing episode and check, naming the segment; exits 1 if anything fails.
    """
    from ..errors import E2DataError
    from ..store.calibrations import camera_counts
    from ..store.reader import open_store
    from ..validate import validate_store

    if decode_frames not in ("ends", "all", "none"):
        raise E2DataError(f"--decode-frames {decode_frames!r}: expected ends, all or none")
    s = open_store(store)
    idx = selected(s, where, episodes, split)
    with progress_bar() as bar:
        task = bar.add_task("validating", total=len(idx))
        fails = validate_store(
            s, idx, min_visible, decode_frames, progress=lambda n: bar.advance(task, n), checksums=checksums
        )
    bad = len({f.episode for f in fails if f.episode is not None})
    hidden = sum(f.episode is None for f in fails)  # duplicate records: hidden, so without an index
    # uncalibrated cameras are not failures (their targets are masked): counted, per camera, in episodes
    uncalibrated = {c: n["uncalibrated"] for c, n in camera_counts(s, idx).items() if n["uncalibrated"]}
    if as_json:
        from dataclasses import asdict

        print_json(
            {
                "store": s.path,
                "episodes": len(idx),
                "episodes_failed": bad,
                "failures": [asdict(f) for f in fails],
                "uncalibrated": uncalibrated,
            }
        )
    else:
        for f in fails:
            out.print(str(f), highlight=False, soft_wrap=True)
        if uncalibrated:
            out.print(
                "uncalibrated (targets masked until `e2data calibrate run ... --write`): "
                + ", ".join(f"{c} in {n} episodes" for c, n in uncalibrated.items()),
                highlight=False,
                soft_wrap=True,
            )
    if fails:
        extra = f", {hidden} duplicate record(s)" if hidden else ""
        fail(f"{bad} of {len(idx)} episodes failed validation{extra} ({len(fails)} failures)")
    if not as_json:
        out.print(f"{s.path}: {len(idx)} episodes valid", highlight=False, soft_wrap=True)
