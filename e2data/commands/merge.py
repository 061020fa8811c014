"""`e2data merge`: one store from several, by reference (no copy) or byte copy."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import console, json_option, out, progress_bar, user_errors


def register(app: typer.Typer) -> None:
    app.command(
        "merge",
        epilog="Example: e2data merge --out mix.zarr droid.zarr maniskill.zarr metaworld.zarr | e2data merge --copy "
        "--out mix.zarr droid.zarr metaworld.zarr  (a self-contained store: frames and video GOPs copied as stored)",
    )(merge)


@user_errors
def merge(
    inputs: Annotated[list[str], typer.Argument(metavar="STORES...", help="Input stores (paths or URLs).")],
    out_path: Annotated[str, typer.Option("--out", "-o", help="The merged store to create.")],
    copy: Annotated[
        bool,
        typer.Option(
            "--copy",
            help="Copy the episodes (JPEG frames and video GOPs byte for byte, never re-encoded) instead of "
            "referencing the inputs' segments.",
        ),
    ] = False,
    reencode: Annotated[
        bool,
        typer.Option(
            "--reencode",
            help="With --copy: decode and encode a video store's frames (their codec, crf and gop) instead of "
            "copying its GOPs; the copies are new episodes (their own ids).",
        ),
    ] = False,
    as_json: json_option("Print the summary as JSON.") = False,
):
    """Create a store holding the episodes of the inputs. By default nothing is copied: the new store
    references the inputs' segments (recorded with a content fingerprint, so a changed input is detected)
    and is read like any store by `info`, `validate`, `view`, `stats`, the loader. Episodes present in two
    inputs (same source, source id and content) are reported and kept once. Mixture weights stay the
    loader's job (`e2data train --store a --store b --weights ...`).
    """
    import json

    from ..errors import E2DataError
    from ..store.merge import merge as run

    if reencode and not copy:
        raise E2DataError("--reencode applies to --copy: a merge by reference copies no frame")

    with progress_bar() as bar:
        task = bar.add_task("merge", total=None)
        report = run(out_path, inputs, copy=copy, progress=lambda n: bar.advance(task, n))
        if copy:
            copy_episodes(out_path, report.chosen, progress=lambda n: bar.advance(task, n), reencode=reencode)
    if as_json:
        print(
            json.dumps(
                {
                    "out": out_path,
                    "copy": copy,
                    "episodes": report.episodes,
                    "per_input": report.per_input,
                    "duplicates": [{"input": i, "episode": e, "kept_from": k} for i, e, k in report.duplicates],
                },
                indent=2,
            )
        )
        return
    for path, ep, kept in report.duplicates:
        console.print(
            f"duplicate: {ep} in {path} is already in {kept}; kept once", highlight=False, markup=False, soft_wrap=True
        )
    out.print(
        f"{out_path}: {report.summary()}{' (copied)' if copy else ' (referenced, nothing copied)'}",
        highlight=False,
        markup=False,
        soft_wrap=True,
    )


def copy_episodes(out_path: str, chosen: list[tuple[str, list[int]]], progress=None, reencode: bool = False) -> None:
    """Byte copies through the conversion pipeline: one run per input and target spec / encoding, so both
    stay as stored (JPEG frames copied, never re-encoded; video frames copied as their packets and GOP
    positions, the writer set to their segment's codec, crf and gop). ``reencode``: video frames decoded and
    encoded again with those settings."""
    from ..converters.store import StoreConverter
    from ..curation.select import format_indices
    from ..pipeline import run_conversion
    from ..store.reader import open_store
    from ..targets import TargetSpec

    for path, indices in chosen:
        s = open_store(path)
        groups: dict = {}
        for i in indices:
            e = s.index[i]
            seg = e.segment
            cam = seg.cameras[next(iter(e.cameras))] if e.cameras else None
            key = (
                seg.horizon or 32,
                int(seg.targets.get("stride", 1)),
                cam.encoding if cam else "jpeg",
                (cam.quality if cam else None) or 95,
                cam.crf if cam else None,
                cam.gop if cam else None,
            )
            groups.setdefault(key, []).append(i)
        for (horizon, stride, encoding, quality, crf, gop), group in groups.items():
            run_conversion(
                StoreConverter(path, select=format_indices(group), reencode=reencode),
                out_path,
                encoding=encoding,
                quality=quality,
                crf=crf,
                gop=gop,
                targets=TargetSpec(horizon, stride),
            )
            if progress:
                progress(len(group))
