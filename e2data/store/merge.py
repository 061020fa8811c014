"""Merged stores: a store whose episodes are other stores' segments, referenced (no copy) or byte-copied.

Layout of a referencing store (top-level group ``references``, attribute ``references``)::

    [{"store": "<absolute path or URL>",
      "segments": {"<segment>": {"fingerprint": sha1, "episodes": ["<record key>", ...]}}}]

A referenced segment is read from its own store (its arrays, its fast frame path, the calibration in
force there); the merged store shows exactly the listed episodes. The fingerprint is the SHA-1 of the
segment's declared cameras, targets and run plus the listed episodes' records: a source whose segment
changed, was compacted away or moved gives one line at open saying so (run ``merge`` again).
Deletes, splits and stats of the merged store are its own (tombstones name the referenced segment).

Episodes that are in two inputs — the same identity: source, source id and content-changing conversion
options (``identity``) — are reported and kept once (the first input wins).
``--copy`` writes the episodes through the ordinary pipeline instead (``commands/merge.py``), byte for byte:
JPEG frames are copied, never re-encoded; video frames are copied as their packets and GOP positions, with
their segment's codec, crf and gop, never decoded (``--reencode``: decoded and encoded again with those
settings, a new copy with its own identity); the calibration in force in the source is what is copied.
Neither way names an array: a referenced segment is read as it is stored, and a copy goes through the store
source (``converters/store.py``), which carries every array of the schema.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import E2DataError
from .records import decode as decode_records
from .remote import is_url

GROUP = "references"
ATTR = "references"


def identity(entry) -> str:
    """What makes two stored episodes (index entries) the same episode: the identity the writer records
    (``RunInfo.identity``: source, source id and the run options that change its content, not the input's
    path). The same episode converted the same way from two inputs is one episode; converted with other
    content options (``--no-upright``, another ``--horizon``, ``--size``) it is another."""
    return entry.identity


def fingerprint(segment_attrs: dict, records: list[dict]) -> str:
    body = {k: segment_attrs.get(k) for k in ("cameras", "targets", "run")}
    body["episodes"] = records
    return hashlib.sha1(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def _location(path: str) -> str:
    return path if is_url(path) else str(Path(path).resolve())


def read(root) -> list[dict]:
    """The references of an opened root group or of a store's metadata documents ([] for an ordinary store)."""
    from .layout import documents_of

    raw = documents_of(root).get([f"{GROUP}/zarr.json"])[0]
    if raw is None:
        return []
    try:
        return list(json.loads(raw).get("attributes", {}).get(ATTR, []))
    except (ValueError, AttributeError, TypeError):
        raise E2DataError(f"damaged store: {GROUP}/zarr.json is not a zarr group's metadata") from None


def open_references(root, own_path: str):
    """[(Store, {segment: set(keys)})] of the referenced stores (``root``: a root group or the store's metadata
    documents), fingerprints checked."""
    from .reader import Store

    out = []
    for ref in read(root):
        location = ref["store"]
        try:
            src = Store(location)
        except E2DataError as exc:
            raise E2DataError(f"{own_path} references the store {location}, which cannot be opened: {exc}") from None
        wanted = {}
        for seg, info in ref["segments"].items():
            try:
                attrs = src.root[f"segments/{seg}"].attrs.asdict()
            except KeyError:
                raise E2DataError(
                    f"{own_path}: segment {seg} of {location} is gone (compacted or removed): run e2data merge again"
                ) from None
            keys = list(info["episodes"])
            by_key = {r["key"]: r for r in decode_records(attrs.get("episodes"))}
            if (
                any(k not in by_key for k in keys)
                or fingerprint(attrs, [by_key[k] for k in keys]) != info["fingerprint"]
            ):
                raise E2DataError(
                    f"{own_path}: segment {seg} of {location} changed since the merge (fingerprint differs): "
                    "run e2data merge again"
                )
            wanted[seg] = set(keys)
        out.append((src, wanted))
    return out


@dataclass
class MergeReport:
    inputs: list[str] = field(default_factory=list)
    episodes: int = 0
    per_input: dict[str, int] = field(default_factory=dict)
    duplicates: list[tuple[str, str, str]] = field(default_factory=list)  # (input, source:source_id, kept from)
    chosen: list[tuple[str, list[int]]] = field(default_factory=list)  # (input, episode indices kept)

    def summary(self) -> str:
        s = (
            f"{self.episodes} episodes from {len(self.inputs)} stores ("
            + ", ".join(f"{k}: {v}" for k, v in self.per_input.items())
            + ")"
        )
        if self.duplicates:
            s += f"; {len(self.duplicates)} duplicate episodes kept once"
        return s


def _select(inputs: list[str]):
    """[(input path, Store, [index entries kept])] and the report: duplicates across (and within) inputs dropped."""
    from .reader import open_store

    report = MergeReport(inputs=list(inputs))
    seen: dict[tuple, str] = {}
    chosen = []
    for path in inputs:
        s = open_store(path)
        kept = []
        for e in s.index:
            ident = identity(e)
            if ident in seen:
                report.duplicates.append((path, f"{e.source}:{e.source_id}", seen[ident]))
                continue
            seen[ident] = path
            kept.append(e)
        chosen.append((path, s, kept))
        report.per_input[path] = report.per_input.get(path, 0) + len(kept)  # an input named twice adds up
        report.episodes += len(kept)
    return chosen, report


def merge(out: str, inputs: list[str], copy: bool = False, progress=None) -> MergeReport:
    """Create the store ``out`` referencing the episodes of ``inputs``. With ``copy`` only check and select
    (``report.chosen``: [(input, [episode indices])]); the caller copies them (``commands/merge.py``)."""
    from .layout import create_or_open, is_store

    if len(inputs) < 1:
        raise E2DataError("merge needs at least one input store")
    if not is_url(out) and (is_store(out) or (Path(out).exists() and any(Path(out).iterdir()))):
        raise E2DataError(f"--out {out} already exists; merge writes a new store")
    outs = _location(out)
    if outs in {_location(p) for p in inputs}:
        raise E2DataError(f"--out {out} is one of the inputs")
    chosen, report = _select(inputs)
    if report.episodes == 0:
        raise E2DataError("the inputs hold no episode to merge")
    report.chosen = [(path, [e.index for e in kept]) for path, _, kept in chosen]
    if copy:  # the command copies them through the conversion pipeline (a higher layer)
        return report
    references = []
    for path, s, kept in chosen:
        if read(s.root):
            raise E2DataError(f"{path} is itself a merged store: merge its inputs, or use --copy")
        by_seg: dict[str, list] = {}
        for e in kept:
            by_seg.setdefault(e.segment.name, []).append(e.record)
        segs = {}
        for seg, recs in sorted(by_seg.items()):
            attrs = s.root[f"segments/{seg}"].attrs.asdict()
            segs[seg] = {"fingerprint": fingerprint(attrs, recs), "episodes": [r["key"] for r in recs]}
        references.append({"store": _location(path), "segments": segs})
        if progress:
            progress(len(kept))
    root = create_or_open(out)
    root.require_group(GROUP).attrs[ATTR] = references  # the commit
    return report
