"""Parsing of the selection options every conversion shares: ``--items a:b`` and ``--shard i/n``; lists
of store episodes (indices, 12-digit ids and ranges: ``3,6198378d6cf6,10:20``) for the commands that select
stored episodes; comma-separated names (``--cameras a,b``, ``--tasks a,b``).

A leaf module (it imports only ``errors``), so converters and commands can use it without importing the
pipeline.
"""

from __future__ import annotations

from .errors import E2DataError

ID_LENGTH = 12  # hex digits of an episode's stable id (``store.entries.EpisodeEntry.id``)


def split_list(text: str | None) -> list[str]:
    """'a, b,,c' -> ['a', 'b', 'c']: the comma-separated names of an option, blanks dropped; None or '' -> []."""
    return [x.strip() for x in (text or "").split(",") if x.strip()]


def format_ids(ids: list[str], limit: int = 20, rest: str = "--json lists all") -> str:
    """The ids a command acted on, for its text output: all of them up to ``limit``, else the first ``limit``,
    how many more and where ``rest`` says the others are listed."""
    ids = list(ids)
    if len(ids) <= limit:
        return ", ".join(ids) or "none"
    return ", ".join(ids[:limit]) + f", ... ({len(ids) - limit} more; {rest})"


def parse_range(text: str | None, flag: str = "--items") -> slice:
    """'0:100', ':10', '10:' -> slice over item ordinals; a bare 'N' means the first N (':N').
    Bounds are non-negative with start <= stop: Python's negative indices ('-2' = all but the last two)
    are refused rather than silently meaning something else. ``flag`` names the option in the errors."""
    if text is None or text == "":
        return slice(None)
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            sel = slice(int(a) if a.strip() else None, int(b) if b.strip() else None)
        else:
            sel = slice(0, int(text))
    except ValueError:
        raise E2DataError(f"{flag} {text!r}: expected a range like 0:100, :10, 10: or a count N (= 0:N)") from None
    if (sel.start or 0) < 0 or (sel.stop is not None and sel.stop < 0):
        raise E2DataError(f"{flag} {text!r}: expected non-negative bounds (a range a:b, or a count N)")
    if sel.stop is not None and (sel.start or 0) > sel.stop:
        raise E2DataError(f"{flag} {text!r}: expected start <= stop")
    return sel


def parse_shard(text: str | None) -> tuple[int, int]:
    """'i/n' with 0 <= i < n."""
    if not text:
        return (0, 1)
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise E2DataError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    if n < 1 or not 0 <= i < n:
        raise E2DataError(f"--shard {text!r}: expected 0 <= i < n")
    return (i, n)


def is_episode_id(text: str) -> bool:
    """Whether ``text`` names an episode by its stable id: exactly 12 hex digits (any case). An index of 12
    decimal digits would read as an id; no store holds that many episodes."""
    t = text.strip().lower()
    return len(t) == ID_LENGTH and all(c in "0123456789abcdef" for c in t)


def parse_indices(text: str | None, n: int, lookup=None) -> list[int] | None:
    """'3,6198378d6cf6,10:20' -> [3, 10, ..., 19] plus the index of episode 6198378d6cf6: store episode indices
    (positions 0..n-1, which renumber after a delete), stable 12-digit ids and ranges of indices (half-open,
    ':5' and '5:' allowed, bounds non-negative with start <= stop; a single negative index counts from the
    end: '-1' is the last episode).

    ``lookup(id) -> index`` resolves an id (``StoreIndex.find``; it raises the one line naming an id the store
    does not hold); without it an id is an error. None for no selection. An index outside 0..n-1 is an error
    naming it."""
    if text is None or not text.strip():
        return None
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if is_episode_id(part):
            if lookup is None:
                raise E2DataError(f"--episodes {text!r}: {part!r} is an episode id; only indices are accepted here")
            out.append(lookup(part.lower()))
            continue
        try:
            if ":" in part:
                a, b = part.split(":", 1)
                start, stop = int(a) if a.strip() else 0, int(b) if b.strip() else n
            else:
                i = int(part)
        except ValueError:
            raise E2DataError(
                f"--episodes {text!r}: expected indices, {ID_LENGTH}-digit episode ids and ranges "
                "like 3,6198378d6cf6,10:20"
            ) from None
        if ":" in part:
            # Python's negative slice bounds (':-1' = all but the last) are refused rather than silently
            # meaning something else; a single negative index counts from the end, like `view episode -1`.
            if start < 0 or stop < 0:
                raise E2DataError(f"--episodes {text!r}: expected non-negative range bounds in {part!r}")
            if start > stop:
                raise E2DataError(f"--episodes {text!r}: expected start <= stop in {part!r}")
            out.extend(range(start, min(stop, n)))
            continue
        if not -n <= i < n:
            raise E2DataError(
                f"--episodes {text!r}: episode {i} does not exist (the store has {n} episodes, 0..{n - 1})"
            )
        out.append(i % n)
    return sorted(set(out))
