"""The DROID calibration and annotation release (Hugging Face model repo ``KarlP/droid``): reading its JSON
files and answering per-episode questions (serials, improved extrinsics, intrinsics, language, idle ranges).

Facts (the README of the release and its calibration example; docs/sources.md, section DROID):

* Episode id ``<LAB>+<collector 8 hex>+<YYYY-MM-DD-HHh-MMm-SSs>``; ``episode_id_to_path.json`` maps it to the
  relative episode path ``<LAB>/<success|failure>/<date>/<timestamp dir>``, which is the part of the RLDS
  ``file_path`` between ``r2d2-data-full/`` and ``/trajectory.h5``.
* ``camera_serials.json``: ``{id: {ext1_cam_serial, ext2_cam_serial, wrist_cam_serial}}``.
* ``cam2base_extrinsics.json``: ``{id: {<serial digits>: [x,y,z,a,b,c], <metadata keys>}}`` (one exterior
  camera per entry); ``cam2base_extrinsic_superset.json``: both exterior cameras per entry, with
  ``<serial>_<metric>`` keys. Poses are camera->base of the left lens, OpenCV axes, 6-D = metres + scipy
  extrinsic 'xyz' Euler radians -- the same convention as the RLDS metadata.
* ``intrinsics.json``: ``{id: {serial: [fx, cx, fy, cy]}}`` or ``{id: {serial: {"cameraMatrix": [fx, cx,
  fy, cy], "width": 1280, "height": 720}}}``, pixels at 1280x720; about 2 % of entries are zeros.
* ``droid_language_annotations.json``: ``{id: {language_instruction1..3}}``.
* ``keep_ranges_1_0_1.json``: ``{"<recording_folderpath>--<file_path>": [[start, end), ...]}`` non-idle steps.

Nothing here knows about the store: the converter turns these answers into poses and K.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import geometry
from ..errors import E2DataError

# role -> default file name in a release directory (first existing name wins)
RELEASE_FILES: dict[str, tuple[str, ...]] = {
    "episode_paths": ("episode_id_to_path.json",),
    "camera_serials": ("camera_serials.json",),
    "extrinsics": ("cam2base_extrinsics.json",),
    "superset": ("cam2base_extrinsic_superset.json",),
    "intrinsics": ("intrinsics.json",),
    "language": ("droid_language_annotations.json", "aggregated-annotations-030724.json"),
    "keep_ranges": ("keep_ranges_1_0_1.json",),
}

# Source resolution of the release intrinsics (and of DROID's raw recordings).
FULL_WIDTH, FULL_HEIGHT = 1280, 720


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels at ``width`` x ``height`` (pixel centres at integer coordinates)."""

    fx: float
    cx: float
    fy: float
    cy: float
    width: int = FULL_WIDTH
    height: int = FULL_HEIGHT

    def K_at(self, width: int, height: int) -> np.ndarray:
        """K for the image resized to ``width`` x ``height`` (pixel-centre exact, ``geometry.K_scale``)."""
        K = np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
        return geometry.K_scale(K, width / self.width, height / self.height)

    def as_list(self) -> list[float]:
        return [self.fx, self.cx, self.fy, self.cy]


# Used when an episode has no usable intrinsics: the values of the seed paper's DROID script (one K for
# every camera, f = 522.42, c = (653.96, 358.79) at 1280x720; hhcaz/e2vla process_droid.py), which are
# nominal for the rectified ZED 2 left image at HD720. No measured ZED Mini default is published with
# DROID, so the wrist camera gets the same values; both are marked "default" in the provenance.
DEFAULT_INTRINSICS: dict[str, Intrinsics] = {
    "ZED 2": Intrinsics(522.42, 653.96, 522.42, 358.79),
    "ZED Mini": Intrinsics(522.42, 653.96, 522.42, 358.79),
}


def relative_episode_path(file_path: str) -> str:
    """``gs://.../r2d2-data-full/<LAB>/success/<date>/<ts>/trajectory.h5`` -> ``<LAB>/success/<date>/<ts>``."""
    p = file_path.replace("\\", "/")
    marker = "r2d2-data-full/"
    if marker in p:
        p = p.split(marker, 1)[1]
    else:  # another mirror: keep the last four directory levels, as the release does
        p = "/".join(p.rstrip("/").split("/")[-5:])
    for tail in ("/trajectory.h5", "/trajectory_im128.h5", "/trajectory"):
        if p.endswith(tail):
            p = p[: -len(tail)]
            break
    return p.strip("/")


def parse_intrinsics(value: Any) -> Intrinsics | str:
    """One release entry (either shape) -> Intrinsics, or a string saying why it is rejected."""
    width, height = FULL_WIDTH, FULL_HEIGHT
    if isinstance(value, dict):
        width = int(value.get("width", width) or width)
        height = int(value.get("height", height) or height)
        for key in ("cameraMatrix", "camera_matrix", "intrinsics", "K"):
            if key in value:
                value = value[key]
                break
        else:
            return f"no cameraMatrix in {sorted(value)}"
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return f"not numbers: {value!r}"
    if a.shape == (3, 3):  # a full matrix, seen in derived copies
        a = np.array([a[0, 0], a[0, 2], a[1, 1], a[1, 2]])
    if a.shape != (4,):
        return f"expected [fx, cx, fy, cy], got shape {a.shape}"
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        return f"zero, negative or non-finite entries {a.tolist()}"
    if width <= 0 or height <= 0:
        return f"bad image size {width}x{height}"
    return Intrinsics(float(a[0]), float(a[1]), float(a[2]), float(a[3]), width, height)


def parse_pose6(value: Any) -> np.ndarray | None:
    """A 6-D camera->base pose [x, y, z, a, b, c] (metres, extrinsic 'xyz' Euler radians) -> (4,4), or None
    when missing (not 6 finite numbers, or all zeros as in episodes without calibration)."""
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if v.shape != (6,) or not np.all(np.isfinite(v)) or not np.any(v != 0):
        return None
    return geometry.pose_from_pos_euler(v[:3], v[3:], seq="xyz")


def parse_extrinsics_entry(entry: Any) -> dict[str, tuple[list[float], dict]]:
    """One cam2base entry -> {serial: (6 floats, metadata)}; metadata keys are either plain (one camera per
    entry: ``quality_metric``, ``metric_type``) or prefixed by the serial (``<serial>_quality_metric``)."""
    if not isinstance(entry, dict):
        return {}
    serials = [k for k in entry if str(k).isdigit()]
    out = {}
    for s in serials:
        meta = {}
        for k, v in entry.items():
            k = str(k)
            if k.isdigit():
                continue
            if k.startswith(f"{s}_"):
                meta[k[len(s) + 1 :]] = v
            elif len(serials) == 1 and not k[:1].isdigit():
                meta[k] = v
        out[str(s)] = (entry[s], meta)
    return out


def file_identity(path: Path) -> dict:
    """Name, size and SHA-1 of a file: identifies the release version in the run key, independent of where it
    is mounted (shards on other machines must agree)."""
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return {"name": path.name, "bytes": path.stat().st_size, "sha1": h.hexdigest()[:16]}


def _read_json(path: Path, role: str) -> dict:
    try:
        with open(path) as f:
            data = json.load(f)
    except FileNotFoundError:
        raise E2DataError(f"{role} file {path}: does not exist") from None
    except (OSError, ValueError) as exc:
        raise E2DataError(f"{role} file {path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise E2DataError(f"{role} file {path}: expected a JSON object keyed by episode, got {type(data).__name__}")
    return data


class Release:
    """The release files that were given (any subset). ``files`` maps role -> path (see RELEASE_FILES)."""

    def __init__(self, files: dict[str, Path]):
        self.files = {k: Path(v) for k, v in files.items() if v is not None}
        unknown = set(self.files) - set(RELEASE_FILES)
        if unknown:
            raise ValueError(f"unknown release roles {sorted(unknown)}")
        self.data = {role: _read_json(p, role.replace("_", " ")) for role, p in self.files.items()}
        per_episode = {"camera_serials", "extrinsics", "superset", "intrinsics", "language"} & set(self.data)
        self.path_to_id: dict[str, str] = {}
        if "episode_paths" in self.data:
            for eid, rel in self.data["episode_paths"].items():
                if isinstance(rel, str):
                    self.path_to_id[rel.strip("/")] = eid
        elif per_episode:
            raise E2DataError(
                f"the release files {', '.join(sorted(per_episode))} are keyed by episode id and need "
                "episode_id_to_path.json to be joined with the RLDS episodes "
                "(pass --calibration-dir or --episode-paths-file)"
            )

    @classmethod
    def from_options(cls, calibration_dir: str | None = None, **files: str | None) -> Release:
        """Files from a release directory (standard names), overridden by explicitly given files."""
        chosen: dict[str, Path] = {}
        if calibration_dir:
            d = Path(calibration_dir)
            if not d.is_dir():
                raise E2DataError(f"--calibration-dir {d}: not a directory")
            for role, names in RELEASE_FILES.items():
                for n in names:
                    if (d / n).is_file():
                        chosen[role] = d / n
                        break
            if not chosen:
                raise E2DataError(
                    f"--calibration-dir {d}: none of the release files "
                    f"({', '.join(n for ns in RELEASE_FILES.values() for n in ns)}) are there"
                )
        for role, path in files.items():
            if path:
                p = Path(path)
                if not p.is_file():
                    raise E2DataError(f"{role.replace('_', ' ')} file {p}: does not exist")
                chosen[role] = p
        return cls(chosen)

    def __contains__(self, role: str) -> bool:
        return role in self.data

    def identity(self) -> dict:
        return {role: file_identity(p) for role, p in sorted(self.files.items())}

    # ------------------------------------------------------------------ per episode
    def episode_id(self, file_path: str) -> str | None:
        return self.path_to_id.get(relative_episode_path(file_path))

    def _entry(self, role: str, eid: str | None) -> Any:
        if eid is None or role not in self.data:
            return None
        return self.data[role].get(eid)

    def camera_serials(self, eid: str | None) -> dict[str, str] | None:
        e = self._entry("camera_serials", eid)
        if not isinstance(e, dict):
            return None
        out = {k: str(e[f"{k}_cam_serial"]) for k in ("ext1", "ext2", "wrist") if e.get(f"{k}_cam_serial")}
        return out or None

    def improved_extrinsics(self, eid: str | None) -> dict[str, tuple[np.ndarray, str, dict]]:
        """serial -> (T_base_cam 4x4, source file name, quality metadata); cam2base_extrinsics.json wins over
        the superset for a serial present in both. Unusable entries are left out."""
        out: dict[str, tuple[np.ndarray, str, dict]] = {}
        for role in ("superset", "extrinsics"):  # later roles override earlier ones
            for serial, (vec, meta) in parse_extrinsics_entry(self._entry(role, eid)).items():
                T = parse_pose6(vec)
                if T is not None:
                    out[serial] = (T, self.files[role].name, meta)
        return out

    def intrinsics(self, eid: str | None) -> dict[str, Any] | None:
        e = self._entry("intrinsics", eid)
        return {str(k): v for k, v in e.items()} if isinstance(e, dict) else None

    def language(self, eid: str | None) -> list[str]:
        e = self._entry("language", eid)
        if isinstance(e, dict):
            vals = [e[k] for k in sorted(e) if str(k).startswith("language_instruction")]
        elif isinstance(e, (list, tuple)):
            vals = list(e)
        elif isinstance(e, str):
            vals = [e]
        else:
            vals = []
        return [v.strip() for v in vals if isinstance(v, str) and v.strip()]

    def keep_ranges(self, recording_folderpath: str, file_path: str) -> list[list[int]] | None:
        """Ranges [start, end) of non-idle steps, or None when the file is not given or lacks the episode."""
        if "keep_ranges" not in self.data:
            return None
        r = self.data["keep_ranges"].get(f"{recording_folderpath}--{file_path}")
        if r is None:
            return None
        out = []
        for pair in r:
            a, b = (int(x) for x in pair)
            out.append([a, b])
        return out


def keep_index(ranges: list[list[int]], T: int) -> np.ndarray:
    """Sorted unique step indices covered by ``ranges`` ([start, end) each), clipped to [0, T)."""
    mask = np.zeros(T, dtype=bool)
    for a, b in ranges:
        mask[max(0, a) : max(0, min(T, b))] = True
    return np.flatnonzero(mask)


__all__ = [
    "DEFAULT_INTRINSICS",
    "FULL_HEIGHT",
    "FULL_WIDTH",
    "Intrinsics",
    "RELEASE_FILES",
    "Release",
    "file_identity",
    "keep_index",
    "parse_extrinsics_entry",
    "parse_intrinsics",
    "parse_pose6",
    "relative_episode_path",
]
