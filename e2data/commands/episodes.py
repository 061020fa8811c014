"""`e2data episodes` (list the episodes that match --where) and `e2data query` (one SQL SELECT over the tables)."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, console, json_option, out, split_list, user_errors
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
# In a terminal narrower than the table, the columns left out first (index, id and source_id always stay).
DROP_FIRST = ("cameras", "robot", "source", "calibrated", "split", "length", "success", "task")
JsonOpt = json_option("Print the rows as JSON (every column, or --columns).")
CsvOpt = Annotated[
    bool,
    typer.Option(
        "--csv",
        help="Print the rows as CSV (every column, or --columns; lists and structs as JSON, floats to 15 "
        "significant digits).",
    ),
]
ColumnsOpt = Annotated[
    str | None,
    typer.Option(
        "--columns",
        help="Comma-separated columns of the episode table to print \\[default: the table: index, id, source, "
        "source_id, task, robot, success, length, cameras, calibrated, split, as many as fit a terminal; "
        "--json/--csv: every column].",
        show_default=False,
    ),
]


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


def csv_value(v):
    """A CSV field: lists and structs as JSON, None empty, a float at 15 significant digits in its shortest
    form (``1.275`` for the float64 sum ``1.2750000000000001``; 15 digits is what a float64 holds exactly)."""
    import json

    if isinstance(v, (list, dict)):
        return json.dumps(_jsonable(v))
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(float(f"{v:.15g}"))
    return v


def _natural_width(table) -> int:
    """The width ``table`` takes with no column shrunk (whatever the console's width)."""
    from rich.measure import Measurement

    return Measurement.get(out, out.options.update_width(1 << 16), table).maximum


def _table(columns: list[str], rows: list[tuple], title: str | None):
    from rich.table import Table
    from rich.text import Text

    t = Table(title=None if title is None else Text(title))
    for c in columns:
        t.add_column(Text(c))
    for r in rows:
        t.add_row(*(Text(_cell(v)) for v in r))
    return t


def print_rows(
    columns: list[str],
    rows: list[tuple],
    as_json: bool = False,
    as_csv: bool = False,
    title: str | None = None,
    drop_first: tuple[str, ...] = (),
) -> None:
    """Print query rows as JSON, CSV or a table. A table goes to a pipe or file whole (as wide as it is); in
    a terminal narrower than it, the columns of ``drop_first`` are left out in that order until it fits
    (said in one line on stderr), and a table that still does not fit is shrunk by rich."""
    import csv
    import json
    import sys

    from rich.console import Console

    from ..errors import E2DataError

    if as_json and as_csv:
        raise E2DataError("--json and --csv are exclusive")
    if as_json:
        print(json.dumps([_jsonable(dict(zip(columns, r))) for r in rows], indent=2, default=str))
    elif as_csv:
        w = csv.writer(sys.stdout)
        w.writerow(columns)
        for r in rows:
            w.writerow([csv_value(v) for v in r])
    elif not out.is_terminal:
        t = _table(columns, rows, title)
        Console(markup=False, highlight=False, width=_natural_width(t)).print(t)
    else:

        def only(names: list[str]) -> list[tuple]:
            return [tuple(r[columns.index(k)] for k in names) for r in rows]

        keep, left_out = list(columns), []
        for c in drop_first:
            if _natural_width(_table(keep, only(keep), None)) <= out.width:
                break
            if c in keep:
                keep.remove(c)
                left_out.append(c)
        out.print(_table(keep, only(keep), title))
        if left_out:
            console.print(
                f"left out to fit {out.width} columns: {', '.join(left_out)} (pick columns with --columns; a pipe "
                "or --csv gets every column)",
                soft_wrap=True,
            )


@user_errors
def episodes(
    store: StoreOpt = None,
    where: WhereOpt = None,
    episode_list: EpisodeListOpt = None,
    split: SplitOpt = None,
    columns: ColumnsOpt = None,
    as_json: JsonOpt = False,
    as_csv: CsvOpt = False,
):
    from ..curation import sql
    from ..curation.select import select_episodes
    from ..curation.splits import assignment
    from ..store.reader import open_store

    s = open_store(store)
    chosen = select_episodes(s, where=where, episodes=episode_list, split=split)
    picked = split_list(columns)
    if picked:
        names = ", ".join('"' + c.replace('"', '""') + '"' for c in picked)
    else:
        names = "*" if (as_json or as_csv) else ", ".join(LIST_COLUMNS)
    rows = sql.tables.episode_columns(
        s, [s.index[i] for i in chosen], splits=assignment(s), columns=sql.tables.optional_columns(names)
    )
    con = sql.EpisodeSQL(s, episode_table=rows)
    cols, rows = con.query(
        f"SELECT {names} FROM episodes ORDER BY index", what=f"--columns {columns}" if picked else "query"
    )
    title = f"{len(rows)} of {len(s)} episodes in {s.path}"
    print_rows(cols, rows, as_json, as_csv, title=title, drop_first=() if picked else DROP_FIRST)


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
