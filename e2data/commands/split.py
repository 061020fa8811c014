"""`e2data split`: store a named, deterministic train/val/test split."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, json_option, out, tagged, user_errors
from .selection import WhereOpt


def register(app: typer.Typer) -> None:
    app.command("split", epilog="Example: e2data split --store s.zarr --val 0.05 --test 0.05 --by task --seed 0")(split)


@user_errors
def split(
    store: StoreOpt = None,
    val: Annotated[float, typer.Option("--val", help="Fraction of episodes (or tasks/scenes) for validation.")] = 0.05,
    test: Annotated[float, typer.Option("--test", help="Fraction for the test part.")] = 0.05,
    by: Annotated[
        str, typer.Option("--by", help="Hash unit: episode (source + source id), task or scene.")
    ] = "episode",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the hash.")] = 0,
    name: Annotated[
        str, typer.Option("--name", help="Name of the split (several can be stored; the last written is the default).")
    ] = "default",
    where: WhereOpt = None,
    replace: Annotated[
        bool, typer.Option("--replace", help="Replace a different split already stored under --name.")
    ] = False,
    as_json: json_option("Print the summary as JSON.") = False,
):
    """Store a train/val/test split: a hash of each episode's identity (or task / scene with --by) decides its
    part, so the split is deterministic and an episode never changes part when the store grows.

    `train`, `stats`, `episodes` and the other selecting commands take --split train|val|test; the `split`
    column of the episode table shows it. With --where only the matching episodes are in the split.

    A part left empty (too few episodes, tasks or scenes for its fraction) or parts far from the asked
    fractions are warned about on stderr, with the fraction that would fill an empty part. A different split
    already stored under --name is kept unless --replace.
    """
    import json

    from ..curation.splits import balance, write_split
    from ..store.reader import open_store

    s = open_store(store)
    if where:  # check the expression before anything is written
        from ..curation.sql import EpisodeSQL

        EpisodeSQL(s, splits={}).where(where)
    d = write_split(s.path, val, test, by=by, seed=seed, name=name, where=where, replace=replace)
    counts, warnings = balance(open_store(s.path), name)
    summary = {
        "store": s.path,
        "split": name,
        **{k: d[k] for k in ("val", "test", "by", "seed", "where")},
        "episodes": counts,
        "warnings": warnings,
    }
    for w in warnings:
        tagged("warning:", "yellow", w)
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    parts = ", ".join(f"{p} {n}" for p, n in summary["episodes"].items())
    out.print(f"{s.path}: split {name!r} by {by} (seed {seed}): {parts}", highlight=False, markup=False, soft_wrap=True)
