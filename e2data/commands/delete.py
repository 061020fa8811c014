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
        bool,
        typer.Option(
            "--undo",
            help="Restore deleted episodes instead (all of them, those matching --where, or the ids in --episodes).",
        ),
    ] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only say what would be deleted.")] = False,
    as_json: JsonOpt = False,
):
    """Delete the selected episodes: one atomic commit of tombstones; no data is rewritten, so it takes
    milliseconds. Readers, `info`, the loader and `view` stop seeing them at once, and the episodes after
    them move up: indices are positions, renumbered by every delete, while ids never change (select by id,
    e.g. --episodes 6198378d6cf6, to name the same episodes again). Prints the ids it deleted; `--undo`
    restores them until `e2data compact` reclaims their space.
    """
    import json

    from ..curation.select import select_episodes
    from ..errors import E2DataError
    from ..selection import format_ids
    from ..store import tombstones
    from ..store.reader import open_store

    s = open_store(store)
    if undo:
        if split:
            raise E2DataError(
                "--undo takes --where (over the deleted episodes), --episodes IDS or nothing (restore all)"
            )
        deleted = _undo_selection(s, where, episodes)
        ids = [tombstones.tombstone_id(e.segment.name, e.key) for e in deleted]
        by = " ".join(x for x in (where and f"--where {where}", episodes and f"--episodes {episodes}") if x)
        n = 0 if dry_run else tombstones.remove(s.path, ids, by=by or "all")
        summary = {
            "store": s.path,
            "restored": len(ids) if dry_run else n,
            "ids": [e.id for e in deleted],
            "dry_run": dry_run,
        }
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
            "episodes": chosen,  # their indices before the delete
            "ids": [s.index[i].id for i in chosen],
            "duplicates": len(s.index.duplicates) if duplicates else 0,  # hidden copies: the id of a kept episode
            "dry_run": dry_run,
            "remaining": len(s) - (0 if dry_run else len(chosen)),
        }
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    verb = "would " if dry_run else ""
    if undo:
        line = f"{s.path}: {verb}restore {summary['restored']} episodes"
        if summary["ids"]:
            line += f": {format_ids(summary['ids'])}"
    else:
        left = summary["remaining"]
        line = f"{s.path}: {verb}delete {summary['deleted']} episodes ({left} remain)"
        if summary["ids"]:
            line += f"; ids {format_ids(summary['ids'])}"
        if summary["duplicates"]:
            line += f"; {summary['duplicates']} hidden duplicate copies"
        if chosen and left:
            line += f"; the rest are renumbered 0..{left - 1} (indices are positions, ids never change)"
        line += "; undo with e2data delete --undo, reclaim space with e2data compact"
    out.print(line, highlight=False, markup=False, soft_wrap=True)


def _undo_selection(s, where: str | None, episodes: str | None) -> list:
    """The tombstoned episodes of ``s`` that ``delete --undo`` restores: all, those matching ``where`` (over
    the deleted episodes' table rows), or those whose ids ``episodes`` lists (deleted episodes have no index;
    an id that names no deleted episode is one line)."""
    from ..errors import E2DataError
    from ..selection import is_episode_id, split_list

    deleted = list(s.index.deleted)
    if episodes:
        wanted = [x.lower() for x in split_list(episodes)]
        not_ids = [x for x in wanted if not is_episode_id(x)]
        if not_ids:
            raise E2DataError(
                f"--undo --episodes {not_ids[0]}: deleted episodes have no index; name them by the ids "
                "e2data delete printed"
            )
        have = {e.id for e in deleted}
        missing = [x for x in wanted if x not in have]
        if missing:
            live = " (it is not deleted)" if any(e.id == missing[0] for e in s.index) else ""
            raise E2DataError(f"--undo --episodes: no deleted episode with id {missing[0]!r} in {s.path}{live}")
        deleted = [e for e in deleted if e.id in set(wanted)]
    if where:
        from ..curation import sql

        rows = sql.tables.episode_columns(
            s, deleted, deleted={f"{e.run}/{e.key}" for e in deleted}, columns=sql.tables.optional_columns(where)
        )
        rows["index"] = [f"{e.segment.name}/{e.key}" for e in deleted]  # deleted episodes have no index: name them
        con = sql.EpisodeSQL(s, episode_table=rows, needed=sql.referenced_tables(where) - {"cameras", "geometry"})
        keep = set(con.where(where))
        deleted = [e for e in deleted if f"{e.segment.name}/{e.key}" in keep]
    return deleted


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
