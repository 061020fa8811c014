"""SQL over the episode tables with DuckDB, locked down: one read-only SELECT, no file or network access.

The connection is in memory, with ``enable_external_access`` off (no files, no URLs, no ATTACH/COPY),
extension installing and loading off, and its configuration locked, so a query cannot turn any of that
back on. Only a single SELECT statement is accepted. A bad expression gives one line with DuckDB's message.
"""

from __future__ import annotations

import re

from ..errors import E2DataError
from . import table as tables

CONFIG = {
    "enable_external_access": False,
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "allow_community_extensions": False,
    "allow_unsigned_extensions": False,
    "threads": 1,
    "max_memory": "2GB",
}


def _duckdb():
    try:
        import duckdb
    except ImportError:
        raise E2DataError("SQL selection needs DuckDB: pip install 'e2data[curate]'") from None
    return duckdb


def _empty_episodes():
    import pyarrow as pa

    return {
        "index": pa.int64(),
        "key": pa.string(),
        "run": pa.string(),
        "uid": pa.string(),
        "source": pa.string(),
        "source_id": pa.string(),
        "id": pa.string(),
        "task": pa.string(),
        "robot": pa.string(),
        "language": pa.list_(pa.string()),
        "instruction": pa.string(),
        "success": pa.bool_(),
        "length": pa.int64(),
        "duration": pa.float64(),
        "fps": pa.float64(),
        "cameras": pa.list_(pa.string()),
        "calibrated": pa.bool_(),
        "has_robot_mask": pa.bool_(),
        "split": pa.string(),
        "deleted": pa.bool_(),
        "segment": pa.string(),
        "store": pa.string(),
        "metadata": pa.string(),
        "ee_visible_fraction": pa.float64(),
        "ee_in_front_fraction": pa.float64(),
    }


def _empty_cameras():
    import pyarrow as pa

    return {
        "index": pa.int64(),
        "camera": pa.string(),
        "width": pa.int64(),
        "height": pa.int64(),
        "encoding": pa.string(),
        "wrist": pa.bool_(),
        "has_robot_mask": pa.bool_(),
        "calibrated": pa.bool_(),
        "version": pa.string(),
        "pose_source": pa.string(),
        "residual_rot_deg": pa.float64(),
        "residual_trans_mm": pa.float64(),
        "reproj_px": pa.float64(),
        "quality": pa.string(),
    }


def _empty_geometry():
    import pyarrow as pa

    return {
        "index": pa.int64(),
        "camera": pa.string(),
        "steps": pa.int64(),
        "ee_in_front": pa.float64(),
        "ee_visible": pa.float64(),
    }


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _statement(con, sql: str, what: str):
    duckdb = _duckdb()
    try:
        statements = con.extract_statements(sql)
    except duckdb.Error as exc:
        raise E2DataError(f"{what}: {_first_line(exc)}") from None
    if len(statements) != 1 or statements[0].type != duckdb.StatementType.SELECT:
        raise E2DataError(f"{what}: expected one SELECT statement (the tables are read-only)")


def referenced_tables(sql: str) -> set[str]:
    """The names of our tables that ``sql`` mentions (so only those are built; a false match only costs time)."""
    words = {w.lower() for w in re.findall(r"[A-Za-z_]+", sql)}
    return words & set(tables.TABLES)


class EpisodeSQL:
    """A locked-down DuckDB connection holding the store's tables (built on first use)."""

    def __init__(
        self,
        store,
        episode_table=None,
        needed: set[str] = frozenset(("episodes",)),
        columns: set[str] = frozenset(("timing", "metadata")),
        **row_kw,
    ):
        duckdb = _duckdb()
        self.store = store
        if episode_table is None and "splits" not in row_kw:
            from .splits import assignment

            row_kw["splits"] = assignment(store)
        self.con = duckdb.connect(":memory:", config=CONFIG)
        builders = {
            "episodes": (
                lambda: (
                    episode_table
                    if episode_table is not None
                    else tables.episode_columns(store, columns=columns, **row_kw)
                ),
                _empty_episodes,
            ),
            "cameras": (lambda: tables.camera_rows(store), _empty_cameras),
            "geometry": (lambda: tables.geometry_rows(store), _empty_geometry),
        }
        for name in sorted(set(needed) | {"episodes"}):
            build, empty = builders[name]
            self.con.register(name, tables.arrow_table(build(), empty()))
        self.con.execute("SET lock_configuration = true")

    def query(self, sql: str, what: str = "query") -> tuple[list[str], list[tuple]]:
        """(column names, rows) of one SELECT."""
        duckdb = _duckdb()
        _statement(self.con, sql, what)
        try:
            cur = self.con.execute(sql)
            cols = [d[0] for d in cur.description]
            return cols, cur.fetchall()
        except duckdb.Error as exc:
            raise E2DataError(f"{what}: {_first_line(exc)}") from None

    def where(self, expression: str, column: str = "index", what: str | None = None) -> list:
        """``column`` of the episodes for which ``expression`` (a SQL boolean over ``episodes``) is true."""
        sql = f"SELECT {column} FROM episodes WHERE ({expression}) ORDER BY index"
        _, rows = self.query(sql, what=what or f"--where {expression!r}")
        return [r[0] for r in rows]


def query(store, sql: str) -> tuple[list[str], list[tuple]]:
    """Run one SELECT over ``store``'s tables (episodes, cameras, geometry)."""
    return EpisodeSQL(store, needed=referenced_tables(sql), columns=tables.optional_columns(sql)).query(sql)


def where(store, expression: str, **row_kw) -> list[int]:
    """Indices of the episodes of ``store`` matching ``expression``."""
    return EpisodeSQL(
        store, needed=referenced_tables(expression), columns=tables.optional_columns(expression), **row_kw
    ).where(expression)
