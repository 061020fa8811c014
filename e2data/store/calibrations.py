"""Calibration versions: an overlay over the converted data that never rewrites it.

Layout (schema v2, top-level key ``calibrations``)::

    calibrations/<version>/                          attrs "calibration": provenance + index (below)
    calibrations/<version>/<segment>/<camera>/pose     (N,4,4) T_base_cam, full segment length
    calibrations/<version>/<segment>/<camera>/K        (N,3,3) px
    calibrations/<version>/<segment>/<camera>/targets  (N,H,10) recomputed with e2data.targets
    root attribute "calibration": the version in force (absent or null = the source's calibration)

A version is cumulative: it holds everything its parent (the version in force when it was written) held,
referring to the parent's arrays where nothing changed, plus the episodes it calibrated itself. Its index
``segments[segment][camera] = {"arrays": group path, "rows": N, "episodes": {record key: provenance}}``
says which episodes' rows the overlay replaces; readers (``store.reader.CameraView``) use the overlay for
exactly those episodes. Arrays are written first, then the version's attributes, then the root attribute
(the commit), so an interrupted write leaves the previous calibration in force. On a local store the
version's files are flushed to the disk before the commit, a durable replace (``store/durable.py``), so
a power loss leaves the previous calibration or the whole new one in force.
"""

from __future__ import annotations

import copy
import datetime as _dt
import os
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .._version import __version__
from ..errors import E2DataError
from .durable import local_dir, sync_tree
from .index import EpisodeEntry
from .layout import SEGMENTS, jsonable, open_root, write_attributes

GROUP = "calibrations"
if TYPE_CHECKING:
    import numpy as np
    import zarr

IN_FORCE = "calibration"  # root attribute
SOURCE = "source"  # name for "no overlay: the converter's calibration"
_ARRAYS = ("pose", "K", "targets")


@dataclass
class OverlayEntry:
    """The overlay of one camera of one episode: its rows in the version's arrays and its provenance."""

    overlay: Overlay
    path: str
    calibration: dict

    def rows(self, name: str, a: int, b: int) -> np.ndarray:
        return self.overlay.array(f"{self.path}/{name}")[a:b]


class Overlay:
    """The calibration version in force of an opened store (read side)."""

    def __init__(self, root: zarr.Group, name: str):
        try:
            g = root[f"{GROUP}/{name}"]
        except KeyError:
            raise E2DataError(
                f"the store names calibration {name!r} as in force, but calibrations/{name} is missing"
            ) from None
        self.root, self.name = root, name
        self.attrs = g.attrs.get(IN_FORCE, {})
        self.segments = self.attrs.get("segments", {})
        self._arrays: dict[str, zarr.Array] = {}

    def array(self, path: str) -> zarr.Array:
        a = self._arrays.get(path)
        if a is None:
            a = self._arrays[path] = self.root[path]
        return a

    def lookup(self, episode: EpisodeEntry, camera: str) -> OverlayEntry | None:
        """The overlay entry of this episode's camera, or None when the version does not cover it."""
        e = self.segments.get(episode.segment.name, {}).get(camera)
        if not e or episode.stop > e["rows"]:
            return None
        cal = e["episodes"].get(episode.key)
        return None if cal is None else OverlayEntry(self, e["arrays"], cal)

    def covers(self, segment: str, camera: str, keys: list[str], stops: np.ndarray) -> np.ndarray | None:
        """For many episodes of ``segment`` (their record keys and row stops): does the version cover their
        ``camera`` (where ``lookup`` finds an entry)? None where it covers that camera of no episode there."""
        import numpy as np  # not when a store is opened

        e = self.segments.get(segment, {}).get(camera)
        if not e:
            return None
        episodes = e["episodes"]
        found = np.fromiter((episodes.get(k) is not None for k in keys), bool, len(keys))
        return found & (np.asarray(stops) <= e["rows"])


def in_force(root: zarr.Group) -> str | None:
    return name_in_force(root.attrs)


def name_in_force(root_attributes) -> str | None:
    """The calibration version in force, from the store's root attributes (None: the source's)."""
    name = root_attributes.get(IN_FORCE)
    return None if name in (None, SOURCE) else str(name)


def load_overlay(root: zarr.Group) -> Overlay | None:
    name = in_force(root)
    return None if name is None else Overlay(root, name)


def list_versions(root: zarr.Group) -> list[dict]:
    """[{name, created, parent, method, episodes, cameras, in_force}] oldest first."""
    if GROUP not in root:
        return []
    cur = in_force(root)
    outl = []
    for name, g in sorted(root[GROUP].groups(), key=lambda x: x[0]):
        a = g.attrs.get(IN_FORCE, {})
        outl.append(
            {
                "name": name,
                "created": a.get("created"),
                "parent": a.get("parent"),
                "method": a.get("method"),
                "episodes": len(a.get("results", [])),
                "cameras": sorted({c for r in a.get("results", []) for c in r.get("cameras", {})}),
                "in_force": name == cur,
            }
        )
    return outl


def camera_counts(store, indices=None) -> dict[str, dict[str, int]]:
    """camera -> {"calibrated": n, "uncalibrated": n} episodes among ``indices`` (default all) of an opened store
    (``reader.Store``), under the calibration in force; from the index, no array read."""
    counts: dict[str, dict[str, int]] = {}
    for i in range(len(store)) if indices is None else indices:
        entry = store.index[i]
        for camera in entry.cameras:
            ok, _ = store.camera_calibrated(entry, camera)
            c = counts.setdefault(camera, {"calibrated": 0, "uncalibrated": 0})
            c["calibrated" if ok else "uncalibrated"] += 1
    return counts


def set_in_force(path: str, name: str | None) -> None:
    """Make ``name`` (or the source calibration, for None / 'source') the calibration in force."""
    root = open_root(path, mode="r+")
    if name not in (None, SOURCE) and (GROUP not in root or name not in root[GROUP]):
        known = ", ".join(v["name"] for v in list_versions(root)) or "none"
        raise E2DataError(f"no calibration version {name!r} in {path}; versions: {known} (or 'source')")
    write_attributes(root, {**root.attrs.asdict(), IN_FORCE: SOURCE if name in (None, SOURCE) else name})


def _next_name(root: zarr.Group) -> str:
    n = 0
    if GROUP in root:
        for name, _ in root[GROUP].groups():
            m = re.fullmatch(r"v(\d+)", name)
            if m:
                n = max(n, int(m.group(1)))
    return f"v{n + 1:03d}"


def write_version(path: str, calibrated: list[tuple[object, dict[str, dict]]], provenance: dict) -> str:
    """Write a new calibration version and put it in force; returns its name.

    ``calibrated``: [(EpisodeView, {camera: {"poses": (T,4,4) T_base_cam, "K": (T,3,3), "record": dict}})].
    Targets of every affected camera are recomputed from the new poses (e2data.targets.compute_targets).
    """
    import numpy as np

    from ..targets import TargetSpec, compute_targets, gripper_for_targets  # scipy: not when a store is opened
    from .arrays import spec as array_spec  # zarr: not when a store is opened

    root = open_root(path, mode="r+")
    parent = in_force(root)
    parent_ov = Overlay(root, parent) if parent else None
    name = _next_name(root)
    new_group = GROUP not in root
    if new_group:
        root.create_group(GROUP)
    vg = root[GROUP].create_group(name)
    segments = copy.deepcopy(parent_ov.segments) if parent_ov else {}
    by_seg: dict[tuple[str, str], list] = {}
    for ep, cams in calibrated:
        for cam, res in cams.items():
            by_seg.setdefault((ep.segment, cam), []).append((ep, res))
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    for (seg_name, cam), items in sorted(by_seg.items(), key=lambda x: x[0]):
        seg = root[f"{SEGMENTS}/{seg_name}"]
        info = items[0][0].entry.segment
        rows, H = info.rows, info.horizon
        data = {}
        prev = segments.get(seg_name, {}).get(cam)
        for arr in _ARRAYS:
            base = seg[f"cameras/{cam}/{arr}"][:rows]
            if prev:  # rows the parent version replaced stay replaced
                n = min(prev["rows"], rows)
                base[:n] = root[f"{prev['arrays']}/{arr}"][:n]
            data[arr] = base
        episodes = dict(prev["episodes"]) if prev else {}
        for ep, res in items:
            a, b = ep.entry.start, ep.entry.stop
            spec = TargetSpec(horizon=int(ep.target_spec["horizon"]), stride=int(ep.target_spec.get("stride", 1)))
            g = gripper_for_targets(
                np.asarray(ep.gripper, dtype=np.float64),
                None if ep.gripper_cmd is None else np.asarray(ep.gripper_cmd, dtype=np.float64),
            )
            data["pose"][a:b] = res["poses"]
            data["K"][a:b] = res["K"]
            data["targets"][a:b] = compute_targets(
                np.asarray(res["poses"]), np.asarray(ep.ee_pose, dtype=np.float64), g, spec
            )
            episodes[ep.entry.key] = {
                "version": name,
                "source": "e2data calibrate",
                "created": created,
                **jsonable(res["record"]),
            }
        cg = vg.require_group(f"{seg_name}/{cam}")
        for arr in _ARRAYS:
            array_spec("camera", arr).create(cg, data[arr], H=H)
        segments.setdefault(seg_name, {})[cam] = {
            "arrays": f"{GROUP}/{name}/{seg_name}/{cam}",
            "rows": int(rows),
            "episodes": episodes,
        }
    attrs = {
        "name": name,
        "created": created,
        "e2data_version": __version__,
        "parent": parent,
        **jsonable(provenance),
        "segments": segments,
    }
    vg.attrs[IN_FORCE] = attrs
    folder = local_dir(root)
    if folder is not None:  # zarr wrote the version without flushing it: on the disk before the commit
        sync_tree(os.path.join(folder, GROUP if new_group else f"{GROUP}/{name}"))
    write_attributes(root, {**root.attrs.asdict(), IN_FORCE: name})  # the commit (a durable replace)
    return name
