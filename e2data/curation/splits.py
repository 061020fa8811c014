"""Named train/val/test splits: a deterministic hash of each episode's identity, stable as a store grows.

An episode's part is a pure function of its identity and the split's definition: u = the first 8 bytes
(little-endian) of sha1("<seed>:<group>") / 2^64, uniform in [0, 1); ``val`` if u < val, ``test`` if
u < val + test, else ``train``. The group is ``<source>:<source_id>`` (``--by episode``: the identity, so
copies and merges of an episode land in the same part), ``task:<task>`` (``--by task``) or
``scene:<scene>`` (``--by scene``: the metadata field ``scene_id`` or ``scene``, else the source and task).
Adding episodes never moves an existing one; nothing but the definition is stored.

``balance`` says what a definition gives on a store's episodes: an empty part (with the smallest fraction
that would put an episode there, under the same seed) or parts far from the asked fractions (small stores,
few tasks or scenes with ``--by``); ``e2data split`` prints it.

Layout: group ``splits`` with attribute ``splits = {"default": name, "definitions": {name: {val, test,
by, seed, where, created}}}``, written in one atomic metadata replace.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
from operator import methodcaller

import numpy as np

from ..errors import E2DataError

GROUP = "splits"
PARTS = ("train", "val", "test")
BY = ("episode", "task", "scene")
DEFAULT_NAME = "default"


def split_value(seed: int, group: str) -> float:
    """A uniform number in [0, 1) that depends only on the seed and the group key."""
    h = hashlib.sha1(f"{seed}:{group}".encode()).digest()
    return int.from_bytes(h[:8], "little") / 2.0**64


def split_values(seed: int, groups: list[str]) -> np.ndarray:
    """``split_value`` of many group keys at once, float64 (the hashes in one C-level pass: ~1 us a key)."""
    texts = map(str.encode, map(f"{seed}:".__add__, groups))
    digests = b"".join(map(methodcaller("digest"), map(hashlib.sha1, texts)))
    first = np.frombuffer(digests, dtype=np.uint8).reshape(-1, hashlib.sha1().digest_size)[:, :8]
    return np.ascontiguousarray(first).view("<u8")[:, 0] / 2.0**64


def group_key(record_like: dict, by: str) -> str:
    """The hashed key of an episode (``source``, ``source_id``, ``task``, ``metadata``) for ``by``."""
    if by == "episode":
        return f"{record_like['source']}:{record_like['source_id']}"
    if by == "task":
        return f"task:{record_like.get('task', '')}"
    if by == "scene":
        meta = record_like.get("metadata") or {}
        scene = meta.get("scene_id", meta.get("scene"))
        return f"scene:{scene}" if scene is not None else f"scene:{record_like['source']}:{record_like.get('task', '')}"
    raise E2DataError(f"--by {by!r}: expected one of {', '.join(BY)}")


def part(value: float, val: float, test: float) -> str:
    return "val" if value < val else "test" if value < val + test else "train"


def part_of(record_like: dict, definition: dict) -> str:
    """The part (train/val/test) of one episode under ``definition``."""
    by, seed = definition.get("by", "episode"), int(definition.get("seed", 0))
    return part(
        split_value(seed, group_key(record_like, by)), float(definition["val"]), float(definition.get("test", 0.0))
    )


def check_fractions(val: float, test: float) -> None:
    if not (0 <= val < 1 and 0 <= test < 1 and val + test < 1):
        raise E2DataError(f"--val {val} --test {test}: expected fractions >= 0 with val + test < 1")


def _attrs(root) -> dict:
    if GROUP not in root:
        return {}
    return dict(root[GROUP].attrs.get("splits", {}))


def definitions(root) -> tuple[str | None, dict]:
    """(default split name, {name: definition}) stored in an opened root group."""
    a = _attrs(root)
    return a.get("default"), dict(a.get("definitions", {}))


def definition(store, name: str | None = None) -> tuple[str, dict] | None:
    """(name, definition) of the split ``name`` (default: the store's default split), or None."""
    default, defs = definitions(store.root)
    name = name or default
    if name is None:
        return None
    if name not in defs:
        raise E2DataError(f"no split named {name!r} in {store.path}; splits: {', '.join(sorted(defs)) or 'none'}")
    return name, defs[name]


def _record_like(ep) -> dict:
    return {"source": ep.source, "source_id": ep.source_id, "task": ep.task, "metadata": ep.metadata}


def members(store, d: dict, episodes=None) -> list:
    """The live episodes of ``store`` (or ``episodes``) that the split definition ``d`` covers (its ``where``)."""
    eps = list(store) if episodes is None else list(episodes)
    if d.get("where"):
        from .sql import EpisodeSQL, referenced_tables
        from .table import optional_columns

        inside = set(
            EpisodeSQL(
                store, needed=referenced_tables(d["where"]), columns=optional_columns(d["where"]), splits={}
            ).where(d["where"])
        )
        eps = [ep for ep in eps if ep.index in inside]
    return eps


def assignment(store, name: str | None = None, episodes=None) -> dict[str, str] | None:
    """uid (run/key) -> part for the live episodes under the split ``name`` (default split); None if the
    store has no split. Episodes outside the split's ``where`` are absent."""
    found = definition(store, name)
    if found is None:
        return None
    _, d = found
    return {f"{ep.entry.run}/{ep.entry.key}": part_of(_record_like(ep), d) for ep in members(store, d, episodes)}


LOPSIDED = 0.1  # a part whose share of the episodes is this far (absolute) from its asked fraction is reported


def _above(value: float) -> float:
    """The smallest fraction with two decimals strictly above ``value``."""
    return (np.floor(value * 100 + 1e-9) + 1) / 100


def balance(store, name: str | None = None) -> tuple[dict[str, int], list[str]]:
    """({part: episodes}, one-line warnings) of the split ``name`` on the store's live episodes: a part asked
    for (fraction > 0) that holds no episode, with the smallest two-decimal fraction that would give it one
    under this seed (the other fraction unchanged), and parts whose shares are more than ``LOPSIDED`` from the
    asked fractions. Costs one hash per covered episode."""
    _, d = definition(store, name)
    val, test, by, seed = float(d["val"]), float(d.get("test", 0.0)), d.get("by", "episode"), int(d.get("seed", 0))
    records = [_record_like(ep) for ep in members(store, d)]
    groups = [group_key(r, by) for r in records]
    values = split_values(seed, groups) if records else np.zeros(0)
    parts = [part(float(u), val, test) for u in values]
    counts = {p: parts.count(p) for p in PARTS}
    n = len(records)
    if n == 0:
        return counts, ["the split covers no episode (check --where)"]
    unit = "episodes" if by == "episode" else f"episodes in {len(set(groups))} {by}s"
    asked = {"train": 1.0 - val - test, "val": val, "test": test}
    messages, empty = [], set()
    for p, lo, other in (("val", 0.0, test), ("test", val, val)):
        if asked[p] == 0 or counts[p]:
            continue
        empty.add(p)
        later = values[values >= lo]
        need = _above(float(later.min()) - lo) if len(later) else None
        hint = (
            f"; --{p} {need:g} would put at least one there (--seed {seed})"
            if need is not None and need + other < 1
            else ""
        )
        messages.append(f"{p} is empty: --{p} {asked[p]:g} puts none of the {n} {unit} there{hint}")
    if counts["train"] == 0:
        empty.add("train")
        messages.append(f"train is empty: --val {val:g} --test {test:g} put all {n} {unit} in val or test")
    share = {p: counts[p] / n for p in PARTS}
    if any(abs(share[p] - asked[p]) > LOPSIDED + 1e-9 for p in PARTS if p not in empty):
        got = ", ".join(f"{p} {share[p]:.0%}" for p in PARTS)
        want = "/".join(f"{asked[p]:.0%}" for p in PARTS)
        why = "few episodes" if by == "episode" else f"each {by} goes to one part"
        messages.append(f"lopsided split: {got} of {n} {unit} (asked {want} train/val/test; {why})")
    return counts, messages


def write_split(
    path: str,
    val: float,
    test: float,
    by: str = "episode",
    seed: int = 0,
    name: str = DEFAULT_NAME,
    where: str | None = None,
    make_default: bool = True,
    replace: bool = True,
) -> dict:
    """Store the split definition ``name``; returns the definition. A different definition already stored
    under ``name`` is replaced only with ``replace`` (else one line, nothing written); the same one is
    written again."""
    from ..store.layout import open_root

    check_fractions(val, test)
    if by not in BY:
        raise E2DataError(f"--by {by!r}: expected one of {', '.join(BY)}")
    root = open_root(path, mode="r+")
    group = root.require_group(GROUP)
    default, defs = definitions(root)
    d = {
        "val": float(val),
        "test": float(test),
        "by": by,
        "seed": int(seed),
        "where": where or None,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "rule": "sha1(seed:group) < val | < val+test",
    }
    old = defs.get(name)
    if old is not None and not replace and any(old.get(k) != d[k] for k in ("val", "test", "by", "seed", "where")):
        raise E2DataError(
            f"--name {name!r}: the store already has a split of that name (--val {old.get('val'):g} --test "
            f"{old.get('test', 0.0):g} --by {old.get('by', 'episode')} --seed {old.get('seed', 0)}); pass "
            "--replace to replace it, or choose another --name"
        )
    defs[name] = d
    group.attrs["splits"] = {
        "default": name if make_default or default is None else default,
        "definitions": defs,
    }  # the commit
    return d
