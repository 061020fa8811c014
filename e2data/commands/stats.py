"""`e2data stats`: compute (or reuse) and store per-dimension statistics of the selected episodes."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, json_option, out, progress_bar, split_list, user_errors
from .selection import EpisodeListOpt, SplitOpt, WhereOpt

SHOWN = ("targets/pooled", "ee_translation", "gripper", "gripper_cmd", "image")


def register(app: typer.Typer) -> None:
    app.command("stats", epilog="Example: e2data stats --store s.zarr --action-space ours --horizon 16 --split train")(
        stats
    )


def _dim_names(field: str, n: int) -> list[str]:
    """Names of a field's dimensions; the targets' come from their one owner, ``targets.COMPONENTS``."""
    from ..targets import COMPONENTS

    if field == "targets/pooled":
        return list(COMPONENTS)
    if field == "targets/step":  # step k = 1..H, each in the layout of COMPONENTS
        return [f"k{k + 1}.{c}" for k in range(n // len(COMPONENTS)) for c in COMPONENTS]
    if field == "ee_translation":
        return ["x", "y", "z"]
    if field == "image":
        return ["r", "g", "b"]
    return [str(i) for i in range(n)]


@user_errors
def stats(
    store: StoreOpt = None,
    action_space: Annotated[
        str, typer.Option("--action-space", help="Targets of this action space: ours, full, ee, be, ce.")
    ] = "ours",
    horizon: Annotated[
        int, typer.Option("--horizon", min=1, help="Target steps k = 1..H (at the store's stride).")
    ] = 16,
    cameras: Annotated[
        str | None,
        typer.Option(
            "--cameras", help="Targets and images of these cameras only (comma-separated).", show_default=False
        ),
    ] = None,
    image_frames: Annotated[
        int,
        typer.Option(
            "--image-frames",
            min=0,
            help="Frames per episode and camera sampled for the image channel statistics (0: none).",
        ),
    ] = 2,
    where: WhereOpt = None,
    episodes: EpisodeListOpt = None,
    split: SplitOpt = None,
    workers: Annotated[
        int, typer.Option("--workers", min=1, help="Dask worker processes; partial sketches are merged.")
    ] = 1,
    recompute: Annotated[
        bool, typer.Option("--recompute", help="Compute again even when stored statistics match.")
    ] = False,
    as_json: json_option("Print the whole entry (every field, per-step targets included) as JSON.") = False,
):
    """Per-dimension count, mean, std, min, max and q01/q10/q50/q90/q99 of the targets (per horizon step and
    pooled), the end-effector translation, the gripper, the joints and the image channels (on a sample).

    Quantiles are global (KLL sketches merged across shards; the rank error bound is printed). The result
    is stored in the store, keyed to the episode set, the calibration in force, the action space, horizon,
    stride, cameras and split, and reused only while all of these still match; `e2data train` uses it.
    """
    import json

    from ..curation import stats as statistics
    from ..curation.select import select_episodes, selection_key
    from ..errors import E2DataError
    from ..store.reader import open_store

    s = open_store(store)
    indices = select_episodes(s, where=where, episodes=episodes, split=split)
    if not indices:
        raise E2DataError(f"no episode of {s.path} matches the selection")
    cams = split_list(cameras) or None
    where_key = selection_key(where, episodes)
    entry, state = statistics.lookup(s, indices, action_space, horizon, cams, split, where_key, image_frames)
    if entry is None or recompute:
        with progress_bar() as bar:
            task = bar.add_task("statistics", total=len(indices))
            acc = statistics.compute(
                s,
                indices,
                action_space,
                horizon,
                cams,
                image_frames,
                workers=workers,
                progress=lambda n: bar.advance(task, n),
            )
        d = statistics.descriptor(s, indices, action_space, horizon, cams, split, where_key, image_frames)
        entry = statistics.write(s.path, d, acc)
        note = "computed and stored" + (
            " (the stored statistics were stale: other episodes or calibration)" if state == "stale" else ""
        )
    else:
        note = "stored statistics are up to date (reused)"
    if as_json:
        dims = {name: _dim_names(name, len(f["count"])) for name, f in entry["fields"].items()}
        print(json.dumps({**entry, "dims": dims, "note": note}, indent=2))
        return
    from rich.table import Table
    from rich.text import Text

    d = entry["descriptor"]
    title = (
        f"{s.path}: {d['count']} episodes, action space {d['action_space']}, H={d['horizon']}, stride {d['stride']}, "
        f"calibration {d['calibration']}" + (f", split {split}" if split else "")
    )
    t = Table(title=Text(title))
    cols = ("field", "dim", "count", "mean", "std", "min", "q01", "q10", "q50", "q90", "q99", "max")
    for c in cols:
        t.add_column(c, justify="left" if c in ("field", "dim") else "right", overflow="fold")
    fields = entry["fields"]
    for name in [n for n in SHOWN if n in fields] + sorted(n for n in fields if n.startswith("joints/")):
        f = fields[name]
        for i, dim in enumerate(_dim_names(name, len(f["count"]))):
            vals = [f[k][i] for k in cols[2:]]
            t.add_row(
                Text(name),
                Text(dim),
                *(Text("-" if v is None else (str(v) if isinstance(v, int) else f"{v:.4g}")) for v in vals),
            )
    out.print(t)
    out.print(
        f"{note}; quantiles: {entry['sketch']['kind']}, k={entry['sketch']['k']}, rank error <= "
        f"{entry['sketch']['rank_error']:.2%} (99% confidence); per-step target statistics: --json",
        highlight=False,
        markup=False,
        soft_wrap=True,
    )
