"""The one episode-selection rule every command shares: ``--where`` (SQL over the episode table),
``--episodes`` (indices, 12-digit ids and ranges) and ``--split`` (a named split's part), combined with AND.

Indices are positions in the store's current order: a delete renumbers the episodes after it. Ids
(``EpisodeEntry.id``) never change, so commands that act on a selection report the ids they acted on
(``selection.format_ids``)."""

from __future__ import annotations

from ..errors import E2DataError
from ..selection import parse_indices


def format_indices(indices: list[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0:3,5,7:9' (the --episodes syntax, compact for long selections)."""
    parts, idx = [], sorted(indices)
    i = 0
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        parts.append(str(idx[i]) if j == i else f"{idx[i]}:{idx[j] + 1}")
        i = j + 1
    return ",".join(parts)


def id_lookup(store):
    """``parse_indices``' resolver of ids for ``store``: id -> its index, or one line naming the id."""

    def lookup(ref: str) -> int:
        try:
            return store.index.find(ref).index
        except E2DataError as exc:
            raise E2DataError(f"{store.path}: --episodes: {exc}") from None

    return lookup


def selection_key(where: str | None = None, episodes: str | None = None) -> str | None:
    """The text that names a --where/--episodes selection in stored statistics (``stats.descriptor``'s
    ``where``): the same selection always gives the same key, so ``stats`` and ``train`` find each other's."""
    return (
        " AND ".join(x for x in (where and where.strip() and f"({where})", episodes and f"episodes {episodes}") if x)
        or None
    )


def split_condition(split: str | None) -> str | None:
    if not split:
        return None
    from .splits import PARTS

    if split not in PARTS:
        raise E2DataError(f"--split {split!r}: expected one of {', '.join(PARTS)}")
    return f"split = '{split}'"


def select_episodes(
    store,
    where: str | None = None,
    episodes: str | None = None,
    split: str | None = None,
    split_name: str | None = None,
) -> list[int]:
    """Indices (ascending) of the live episodes of ``store`` that pass every given selection."""
    chosen = parse_indices(episodes, len(store), id_lookup(store))
    conditions = [c for c in (where and where.strip() and f"({where})", split_condition(split)) if c]
    if not conditions:
        return list(range(len(store))) if chosen is None else chosen
    from . import sql
    from .splits import assignment

    splits = None
    if split or "split" in (where or ""):
        splits = assignment(store, split_name)
        if split and splits is None:
            raise E2DataError(f"--split {split}: the store {store.path} has no split yet (run e2data split first)")
    expression = " AND ".join(conditions)
    columns = sql.tables.optional_columns(expression)
    rows = (
        None
        if chosen is None
        else sql.tables.episode_columns(store, [store.index[i] for i in chosen], splits=splits, columns=columns)
    )
    what = f"--where {where!r}" if where else f"--split {split!r}"
    con = sql.EpisodeSQL(
        store, episode_table=rows, needed=sql.referenced_tables(expression), columns=columns, splits=splits
    )
    return sorted(con.where(expression, what=what))
