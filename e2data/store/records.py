"""A segment's episode records as one columnar table (schema v3: the segment attribute ``episodes``).

The records of a segment are stored column by column, not as a list of objects, so that opening a store
parses a few long lists instead of one dict per episode (benchmarks/bench_index.py measures an open at
100,000 episodes)::

    {"count": n,
     "columns": {"key": [n values], ...,                              # 'plain' fields: one value per record
                 "task": {"values": [distinct values], "codes": [n indices into values]}, ...}}  # 'coded'

``codes`` is left out where ``values`` has one entry (every record has that value: the usual case for run,
source, session, robot...), so such a column costs nothing per record.

Which fields are plain and which coded is the schema's (``episode_record.table``). Coded fields are those
that repeat from record to record (run, source, session, task, robot, success, language, cameras,
metadata); ``metadata`` values are stored as JSON text, decoded only when an episode's metadata is asked
for. :class:`RecordTable` builds the table as records are committed (the writer); :func:`read` checks one
for the index; :func:`decode` and :func:`encode` convert to and from record dicts (compact, merge).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from ..schemas import CURRENT, load

_SPEC = load(CURRENT)["episode_record"]["table"]
PLAIN: tuple[str, ...] = tuple(_SPEC["plain"])
CODED: tuple[str, ...] = tuple(_SPEC["coded"])
TEXT = "metadata"  # a coded field whose values are stored as JSON text
FIELDS = PLAIN + CODED

_STRING, _INTEGER = (str,), (int,)
_TYPES = {
    "key": _STRING,
    "source_id": _STRING,
    "identity": _STRING,
    "ordinal": _INTEGER,
    "start": _INTEGER,
    "stop": _INTEGER,
    "digest": _INTEGER,
    "bytes": _INTEGER,
    "committed": (int, float),
    "run": _STRING,
    "source": _STRING,
    "session": _STRING,
    "task": _STRING,
    "robot": _STRING,
    "success": (bool, type(None)),
    "language": (list,),
    "cameras": (dict,),
    "metadata": _STRING,
}
_WHAT = {_STRING: "a string", _INTEGER: "an integer"}


def _dump(value) -> str:
    return json.dumps(value, allow_nan=False)


class RecordTable:
    """The records of the segment being written and the JSON text of each column, kept between commits: a
    commit joins the kept text (nothing is re-encoded but the new record)."""

    def __init__(self):
        self.records: list[dict] = []
        self._plain: dict[str, list[str]] = {f: [] for f in PLAIN}
        self._codes: dict[str, list[str]] = {f: [] for f in CODED}
        self._values: dict[str, dict[str, int]] = {f: {} for f in CODED}  # a value's JSON -> its code
        self._added: list[list[str]] = []  # per record: the coded fields it added a value to (for pop)

    def __len__(self) -> int:
        return len(self.records)

    def append(self, record: dict) -> None:
        for f in PLAIN:
            self._plain[f].append(_dump(record[f]))
        added = []
        for f in CODED:
            value = record.get(f) if f != TEXT else _dump(record.get(f) or {})
            values, text = self._values[f], _dump(value)
            code = values.get(text)
            if code is None:
                code = values[text] = len(values)
                added.append(f)
            self._codes[f].append(str(code))
        self._added.append(added)
        self.records.append(record)

    def pop(self) -> dict:
        """Remove the last record (a commit that failed)."""
        for f in PLAIN:
            self._plain[f].pop()
        for f in CODED:
            self._codes[f].pop()
        for f in self._added.pop():
            self._values[f].popitem()
        return self.records.pop()

    def json(self) -> str:
        """The table as JSON text (the value of the segment attribute ``episodes``)."""
        cols = [f'"{f}": [{",".join(self._plain[f])}]' for f in PLAIN]
        for f in CODED:
            codes = "" if len(self._values[f]) == 1 else f', "codes": [{",".join(self._codes[f])}]'
            cols.append(f'"{f}": {{"values": [{",".join(self._values[f])}]{codes}}}')
        return f'{{"count": {len(self.records)}, "columns": {{{", ".join(cols)}}}}}'


def encode(records: list[dict]) -> dict:
    """The table of ``records`` (record dicts as the writer makes them)."""
    table = RecordTable()
    for r in records:
        table.append(r)
    return json.loads(table.json())


def count(table) -> int:
    """Number of records in a table (0 for anything that is not one)."""
    n = table.get("count") if isinstance(table, dict) else None
    return n if type(n) is int else 0


@dataclass(frozen=True, slots=True)
class Columns:
    """A checked table: ``plain[f]`` lists n values; ``coded[f]`` is (distinct values, n codes), the codes
    None where every record has the one value."""

    count: int
    plain: dict[str, list]
    coded: dict[str, tuple[list, list[int] | None]]

    def value(self, field: str, i: int):
        """Field ``field`` of record ``i``."""
        if field in self.plain:
            return self.plain[field][i]
        values, codes = self.coded[field]
        return values[0] if codes is None else values[codes[i]]


def _bad(field: str, values: list, types: tuple) -> int | None:
    """Position of the first value of ``values`` that is not of ``types`` (bool is no integer), else None."""
    if set(map(type, values)) <= set(types):  # one pass in C
        return None
    return next(i for i, v in enumerate(values) if type(v) not in types)


def read(table) -> Columns:
    """Check a table read from a segment's metadata; raises ValueError naming the record and field."""
    if not isinstance(table, dict) or not isinstance(table.get("columns"), dict) or type(table.get("count")) is not int:
        raise ValueError("attribute 'episodes' must be a record table ({count, columns}, schema v3)")
    n, columns = table["count"], table["columns"]
    if n < 0:
        raise ValueError(f"attribute 'episodes': count {n} is negative")
    missing = [f for f in FIELDS if f not in columns]
    if missing:
        raise ValueError(f"episode records: missing {', '.join(missing)}")
    plain, coded = {}, {}
    for f in PLAIN:
        values = columns[f]
        if not isinstance(values, list) or len(values) != n:
            raise ValueError(f"episode records: column {f} must list {n} values")
        at = _bad(f, values, _TYPES[f])
        if at is not None:
            raise ValueError(f"episode record {at}: {f}: wrong type ({_WHAT.get(_TYPES[f], 'a number')} expected)")
        plain[f] = values
    for f in CODED:
        col = columns[f]
        values, codes = (col.get("values"), col.get("codes")) if isinstance(col, dict) else (None, None)
        if codes is None and isinstance(values, list) and len(values) == 1:
            at = _bad(f, values, _TYPES[f])
            if at is not None:
                raise ValueError(f"episode record 0: {f}: wrong type")
            coded[f] = (values, None)
            continue
        if not isinstance(values, list) or not isinstance(codes, list) or len(codes) != n:
            raise ValueError(f"episode records: column {f} must be {{values, codes}} with {n} codes")
        at = _bad(f, codes, _INTEGER)
        if at is None and codes and not 0 <= min(codes) <= max(codes) < len(values):
            at = next(i for i, c in enumerate(codes) if not 0 <= c < len(values))
        if at is not None:
            raise ValueError(f"episode record {at}: {f}: code {codes[at]!r} is not one of its {len(values)} values")
        at = _bad(f, values, _TYPES[f])
        if at is not None:
            raise ValueError(f"episode record {codes.index(at) if at in codes else '-'}: {f}: wrong type")
        coded[f] = (values, codes)
    return Columns(n, plain, coded)


def decode(table) -> list[dict]:
    """The record dicts of a table (metadata decoded); [] for a segment without one."""
    if not count(table):
        return []
    cols = read(table)
    return [row(cols, i) for i in range(cols.count)]


def row_fields(cols: Columns, i: int) -> dict:
    """Record ``i`` of a checked table, its metadata left as JSON text."""
    return {f: cols.value(f, i) for f in FIELDS}


def row(cols: Columns, i: int) -> dict:
    """Record ``i`` of a checked table as the dict the writer committed."""
    record = row_fields(cols, i)
    record[TEXT] = json.loads(record[TEXT])
    return record
