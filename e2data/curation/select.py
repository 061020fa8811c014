"""The one episode-selection rule every command shares: ``--where`` (SQL over the episode table),
``--episodes`` (indices and ranges) and ``--split`` (a named split's part), combined with AND."""

from __future__ import annotations

from ..errors import E2DataError


def parse_indices(text: str | None, n: int) -> list[int] | None:
    """'3,7,10:20' -> [3, 7, 10, ..., 19] (ranges half-open, ':5' and '5:' allowed; negative = from the end).

    None for no selection. An index outside 0..n-1 is an error naming it."""
    if text is None or not text.strip():
        return None
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            if ":" in part:
                a, b = part.split(":", 1)
                out.extend(range(n)[slice(int(a) if a.strip() else None, int(b) if b.strip() else None)])
                continue
            i = int(part)
        except ValueError:
            raise E2DataError(f"--episodes {text!r}: expected indices and ranges like 3,7,10:20") from None
        if not -n <= i < n:
            raise E2DataError(f"--episodes {text!r}: episode {i} does not exist (the store has {n} episodes, 0..{n - 1})")
        out.append(i % n)
    return sorted(set(out))


def split_condition(split: str | None) -> str | None:
    if not split:
        return None
    from .splits import PARTS

    if split not in PARTS:
        raise E2DataError(f"--split {split!r}: expected one of {', '.join(PARTS)}")
    return f"split = '{split}'"


def select_episodes(store, where: str | None = None, episodes: str | None = None, split: str | None = None,
                    split_name: str | None = None) -> list[int]:
    """Indices (ascending) of the live episodes of ``store`` that pass every given selection."""
    chosen = parse_indices(episodes, len(store))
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
    rows = None if chosen is None else sql.tables.episode_rows(store, [store.episode(i) for i in chosen], splits=splits)
    what = f"--where {where!r}" if where else f"--split {split!r}"
    con = sql.EpisodeSQL(store, episode_rows=rows, needed=sql.referenced_tables(expression), splits=splits)
    return sorted(con.where(expression, what=what))
