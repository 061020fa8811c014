"""`e2data episodes` (list the episodes that match --where) and `e2data query` (one SQL SELECT over the tables)."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, json_option, out, user_errors
from .selection import TABLE_HELP, EpisodeListOpt, SplitOpt, WhereOpt

LIST_COLUMNS = (
    "index",
    "id",
    "source",
    "source_id",
    "task",
    "robot",
    "success",
    "length",
    "cameras",
    "calibrated",
    "split",
)
JsonOpt = json_option("Print the rows as JSON (every column).")
CsvOpt = Annotated[bool, typer.Option("--csv", help="Print the rows as CSV (every column; lists and structs as JSON).")]


def register(app: typer.Typer) -> None:
    app.command(
        "episodes",
        help=f"List the episodes that match the selection.\n\n{TABLE_HELP}",
        epilog="Example: e2data episodes --store s.zarr --where \"success AND length >= 40 AND task LIKE 'pick%'\"",
    )(episodes)
    app.command(
        "query",
        help="Run one read-only SQL SELECT over the store's tables (DuckDB; no file or network access)."
        f"\n\n{TABLE_HELP}",
        epilog="Example: e2data query --store s.zarr "
        '"SELECT robot, task, count(*), avg(length) FROM episodes GROUP BY ALL"',
    )(query)


def _jsonable(v):
    import datetime
    import decimal

    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, decimal.Decimal):
        return float(v)
    if isinstance(v, (datetime.date, datetime.datetime, datetime.time, datetime.timedelta)):
        return str(v)
    return v


def _cell(v) -> str:
    import json

    if v is None:
        return ""
    if isinstance(v, (list, dict)):
        return (
            ", ".join(map(str, v))
            if isinstance(v, list) and all(not isinstance(x, (list, dict)) for x in v)
            else json.dumps(_jsonable(v))
        )
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def print_rows(
    columns: list[str], rows: list[tuple], as_json: bool = False, as_csv: bool = False, title: str | None = None
) -> None:
    import csv
    import json
    import sys

    from ..errors import E2DataError

    if as_json and as_csv:
        raise E2DataError("--json and --csv are exclusive")
    if as_json:
        print(json.dumps([_jsonable(dict(zip(columns, r))) for r in rows], indent=2, default=str))
    elif as_csv:
        w = csv.writer(sys.stdout)
        w.writerow(columns)
        for r in rows:
            w.writerow(
                [json.dumps(_jsonable(v)) if isinstance(v, (list, dict)) else ("" if v is None else v) for v in r]
            )
    else:
        from rich.table import Table
        from rich.text import Text

        t = Table(title=None if title is None else Text(title))
        for c in columns:
            t.add_column(Text(c))
        for r in rows:
            t.add_row(*(Text(_cell(v)) for v in r))
        out.print(t)


@user_errors
def episodes(
    store: StoreOpt = None,
    where: WhereOpt = None,
    episode_list: EpisodeListOpt = None,
    split: SplitOpt = None,
    as_json: JsonOpt = False,
    as_csv: CsvOpt = False,
):
    from ..curation import sql
    from ..curation.select import select_episodes
    from ..curation.splits import assignment
    from ..store.reader import open_store

    s = open_store(store)
    chosen = select_episodes(s, where=where, episodes=episode_list, split=split)
    columns = "*" if (as_json or as_csv) else ", ".join(LIST_COLUMNS)
    rows = sql.tables.episode_columns(
        s, [s.index[i] for i in chosen], splits=assignment(s), columns=sql.tables.optional_columns(columns)
    )
    con = sql.EpisodeSQL(s, episode_table=rows)
    cols, rows = con.query(f"SELECT {columns} FROM episodes ORDER BY index")
    print_rows(cols, rows, as_json, as_csv, title=f"{len(rows)} of {len(s)} episodes in {s.path}")


@user_errors
def query(
    sql_text: Annotated[str, typer.Argument(metavar="SQL", help="One SELECT over episodes, cameras, geometry.")],
    store: StoreOpt = None,
    as_json: JsonOpt = False,
    as_csv: CsvOpt = False,
):
    from ..curation import sql
    from ..store.reader import open_store

    s = open_store(store)
    cols, rows = sql.query(s, sql_text)
    print_rows(cols, rows, as_json, as_csv)
