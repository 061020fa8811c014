"""`e2data delete` (tombstones, undoable until compaction) and `e2data compact` (reclaim space)."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, json_option, out, user_errors
from .selection import EpisodeListOpt, SplitOpt, WhereOpt

JsonOpt = json_option("Print the summary as JSON.")


def register(app: typer.Typer) -> None:
    app.command("delete", epilog='Example: e2data delete --store s.zarr --where "NOT calibrated OR NOT success"')(
        delete
    )
    app.command("compact", epilog="Example: e2data compact --store s.zarr")(compact)


@user_errors
def delete(
    store: StoreOpt = None,
    where: WhereOpt = None,
    episodes: EpisodeListOpt = None,
    split: SplitOpt = None,
    duplicates: Annotated[
        bool,
        typer.Option(
            "--duplicates",
            help="Delete the hidden duplicate copies that `e2data validate` reports "
            "(same identity as an earlier episode).",
        ),
    ] = False,
    undo: Annotated[
        bool, typer.Option("--undo", help="Restore deleted episodes instead (all of them, or those matching --where).")
    ] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only say what would be deleted.")] = False,
    as_json: JsonOpt = False,
):
    """Delete the selected episodes: one atomic commit of tombstones; no data is rewritten, so it takes
    milliseconds. Readers, `info`, the loader and `view` stop seeing them at once. `--undo` restores them
    until `e2data compact` reclaims their space.
    """
    import json

    from ..curation.select import select_episodes
    from ..errors import E2DataError
    from ..store import tombstones
    from ..store.reader import open_store

    s = open_store(store)
    if undo:
        if episodes or split:
            raise E2DataError(
                "--undo takes --where (over the deleted episodes) or nothing (restore all); "
                "deleted episodes have no index"
            )
        deleted = list(s.index.deleted)
        if where:
            from ..curation import sql

            rows = sql.tables.episode_columns(
                s, deleted, deleted={f"{e.run}/{e.key}" for e in deleted}, columns=sql.tables.optional_columns(where)
            )
            rows["index"] = [f"{e.segment.name}/{e.key}" for e in deleted]  # deleted episodes have no index: name them
            con = sql.EpisodeSQL(s, episode_table=rows, needed=sql.referenced_tables(where) - {"cameras", "geometry"})
            keep = set(con.where(where))
            deleted = [e for e in deleted if f"{e.segment.name}/{e.key}" in keep]
        ids = [tombstones.tombstone_id(e.segment.name, e.key) for e in deleted]
        n = 0 if dry_run else tombstones.remove(s.path, ids, by=f"--where {where}" if where else "all")
        summary = {"store": s.path, "restored": len(ids) if dry_run else n, "dry_run": dry_run}
    else:
        if not (where or episodes or split or duplicates):
            raise E2DataError(
                "say what to delete: --where, --episodes, --split or --duplicates (--where true deletes everything)"
            )
        chosen = select_episodes(s, where=where, episodes=episodes, split=split) if (where or episodes or split) else []
        ids = [tombstones.tombstone_id(s.index[i].segment.name, s.index[i].key) for i in chosen]
        if duplicates:  # hidden copies have no index: named by segment and key (store/index.py)
            ids += [tombstones.tombstone_id(d.hidden.segment.name, d.hidden.key) for d in s.index.duplicates]
        by = " ".join(
            x
            for x in (
                where and f"--where {where}",
                episodes and f"--episodes {episodes}",
                split and f"--split {split}",
                duplicates and "--duplicates",
            )
            if x
        )
        n = 0 if dry_run or not ids else tombstones.add(s.path, ids, by=by)
        summary = {
            "store": s.path,
            "deleted": len(ids) if dry_run else n,
            "episodes": chosen,
            "dry_run": dry_run,
            "remaining": len(s) - (0 if dry_run else len(chosen)),
        }
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    verb = "would " if dry_run else ""
    if undo:
        out.print(
            f"{s.path}: {verb}restore {summary['restored']} episodes", highlight=False, markup=False, soft_wrap=True
        )
    else:
        out.print(
            f"{s.path}: {verb}delete {summary['deleted']} episodes ({summary['remaining']} remain); "
            f"undo with e2data delete --undo, reclaim space with e2data compact",
            highlight=False,
            markup=False,
            soft_wrap=True,
        )


@user_errors
def compact(
    store: StoreOpt = None,
    min_age: Annotated[
        float,
        typer.Option(
            "--min-age",
            min=0,
            help="Leave segments written in the last N seconds alone (a writer may still be appending); "
            "0 compacts right after a delete.",
        ),
    ] = 600.0,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only say what would be rewritten.")] = False,
    as_json: JsonOpt = False,
):
    """Rewrite only the segments that hold deleted episodes or the uncommitted tails of killed writers,
    publish each rewrite atomically, then remove the old files. Live episodes, their order and indices are
    unchanged; deleted episodes can no longer be restored. Safe to kill at any point (run it again).
    """
    import json
    from dataclasses import asdict

    from ..store.compact import compact as run
    from ..store.reader import default_store_path

    report = run(default_store_path(store), min_age=min_age, dry_run=dry_run)
    if as_json:
        print(json.dumps({"store": default_store_path(store), **asdict(report), "dry_run": dry_run}, indent=2))
        return
    out.print(
        f"{default_store_path(store)}: {report.summary()}",
        highlight=False,
        markup=False,
        soft_wrap=True,
    )
