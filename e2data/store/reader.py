"""Reading a store: the episode index (store.index), lazy episode views, and a fast single-frame path.

Opening a store reads its metadata documents only (``layout.LocalDocuments`` / ``remote.RemoteRoot``); the
zarr root group (``Store.root``), zarr, numpy and the image codecs are imported when arrays or frames are read,
so a process that only lists or summarises a store never imports them.

Frames are read by byte offset (``store/frames.py``: one ``os.pread`` locally, one ranged GET on object
stores, checked against their crc32); a video-coded camera (``store/video.py``) reads the packets of a
frame's GOP up to the frame in one range and decodes them.
"""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import E2DataError
from .frames import SegmentFrames, read_frames
from .index import EpisodeEntry, SegmentInfo, StoreIndex
from .layout import SEGMENTS, LocalDocuments, open_group, root_attributes
from .optional import PerCamera, optional
from .remote import RangedBytes, RemoteRoot, is_url, read_ranges

if TYPE_CHECKING:
    import numpy as np
    import zarr

DEFAULT_STORE = "store.zarr"


def default_store_path(path=None) -> str:
    """--store, then $E2DATA_STORE, then ./store.zarr."""
    return str(path or os.environ.get("E2DATA_STORE") or DEFAULT_STORE)


def _spec_of(path: str):
    """The schema spec of a segment-relative array path, or None for arrays the schema does not name."""
    from .arrays import specs as array_specs  # zarr: not when a store is opened

    parts = path.split("/")
    if len(parts) == 3 and parts[0] == "cameras":
        return array_specs("camera").get(parts[2])
    return array_specs("segment").get(path) if len(parts) == 1 else None


class _Segment(SegmentFrames):
    """Array handles of one segment (opened on first use); its metadata is ``info`` (index.SegmentInfo).

    Every array is checked against the schema and the segment's committed rows when first opened, and every
    read is checked for fill values (a missing chunk) and wrapped so that a damaged chunk is one error line
    naming the segment, the episode and the array."""

    def __init__(self, store: Store, info: SegmentInfo):
        self.store, self.info, self.name = store, info, info.name
        self._group: zarr.Group | None = None
        self._arrays: dict[str, zarr.Array | None] = {}
        self._init_frames()

    def _damaged(self, what: str) -> E2DataError:
        return E2DataError(f"damaged store: segment {self.name}: {what}")

    @property
    def group(self) -> zarr.Group:
        if self._group is None:
            try:
                self._group = self.store.root[f"{SEGMENTS}/{self.name}"]
            except Exception as exc:
                raise self._damaged(f"cannot open the group ({type(exc).__name__}: {exc})") from None
        return self._group

    def array(self, path: str) -> zarr.Array | None:
        if path in self._arrays:
            return self._arrays[path]
        try:
            a = self.group[path]
        except KeyError:
            a = None
        except Exception as exc:  # unreadable array metadata
            raise self._damaged(f"array {path}: {type(exc).__name__}: {exc}") from None
        spec = _spec_of(path)
        if a is not None and spec is not None:
            problems = spec.problems(a, self.info.rows if spec.shape[0] == "N" else 0, H=self.info.horizon)
            if problems:
                raise self._damaged(f"array {path}: {problems[0]}")
        self._arrays[path] = a
        return a

    def rows(self, path: str, a: int, b: int, episode: int) -> np.ndarray | None:
        """Rows [a, b) of array ``path`` for episode ``episode`` (None when the optional array is absent)."""
        arr = self.array(path)
        if arr is None:
            return None
        try:
            data = arr[a:b]
        except Exception as exc:  # a chunk whose checksum or size is wrong
            why = (
                "a chunk fails its crc32c checksum (changed or truncated)"
                if "checksum" in str(exc)
                else f"{type(exc).__name__}: {exc}"
            )
            raise self._damaged(f"episode {episode}: array {path} rows {a}..{b}: {why}") from None
        spec = _spec_of(path)
        if spec is not None:
            fill = spec.is_fill(data)
            if fill.any():
                raise self._damaged(
                    f"episode {episode}: array {path}: row {a + int(fill.argmax())} holds the fill "
                    "value (a chunk is missing)"
                )
        return data


class CameraView:
    """One camera of one episode. ``K`` (T,3,3) px, ``pose`` (T,4,4) T_base_cam in OpenCV axes. The schema's
    optional camera arrays are attributes of their name (``depth``: (T,H,W) float32 metres, 0 = invalid;
    ``robot_mask``: (T,H,W) uint8 labels, 0 scene, 1 arm, 2 gripper), None where not recorded."""

    def __init__(self, ep: EpisodeView, name: str):
        self.episode, self.name = ep, name
        self._seg, self._a, self._b = ep._seg, ep.entry.start, ep.entry.stop
        meta = self._seg.info.cameras[name]
        self.width, self.height = meta.width, meta.height
        self.encoding, self.quality, self.wrist = meta.encoding, meta.quality, meta.wrist
        self.crf, self.gop = meta.crf, meta.gop  # a video encoding's rate factor and GOP length, else None
        rec = ep.entry.cameras[name]
        self.calibrated, self.calibration = rec.calibrated, rec.calibration
        # --- calibration overlay (e2data calibrate, see store/calibrations.py): the version in force
        # replaces this camera's pose, K, targets and provenance for the episodes it calibrated.
        ov = self._seg.store.calibration_overlay  # the segment's own store (a merged store's inputs)
        self._overlay = ov.lookup(ep.entry, name) if ov is not None else None
        if self._overlay is not None:
            self.calibrated, self.calibration = True, self._overlay.calibration
        # --- end of the calibration overlay

    def _rows(self, path):
        return self._seg.rows(f"cameras/{self.name}/{path}", self._a, self._b, self.episode.index)

    @cached_property
    def K(self) -> np.ndarray:
        if self._overlay is not None:  # calibration overlay
            return self._overlay.rows("K", self._a, self._b)
        return self._rows("K")

    @cached_property
    def pose(self) -> np.ndarray:
        if self._overlay is not None:  # calibration overlay
            return self._overlay.rows("pose", self._a, self._b)
        return self._rows("pose")

    @cached_property
    def targets(self) -> np.ndarray:
        """(T,H,10) float32 targets as stored (under the calibration in force). An uncalibrated camera's are
        computed from its placeholder pose and mean nothing: use them only where ``targets_mask`` is True."""
        if self._overlay is not None:  # calibration overlay
            return self._overlay.rows("targets", self._a, self._b)
        return self._rows("targets")

    @cached_property
    def targets_mask(self) -> np.ndarray:
        """(T,H) bool validity of this camera's targets: the episode's ``horizon_mask``, all False while the
        camera is uncalibrated (``targets.camera_mask``; a calibration version in force makes them valid)."""
        from ..targets import camera_mask  # here, not at import: targets needs scipy, which opening a store does not

        return camera_mask(self.episode.horizon_mask, self.calibrated)

    def __getattr__(self, name: str):
        return optional(self, "camera", name)

    @cached_property
    def video(self) -> bool:
        """Whether the frames are video-coded (``store/video.py``): frame t decodes from its GOP's packets."""
        from ..images import VIDEO_CODECS  # OpenCV: not when a store is opened

        return self.encoding in VIDEO_CODECS

    def encoded(self, t: int) -> bytes:
        """The stored bytes of step t: its JPEG/PNG image, or its video packet (which decodes only after the
        earlier packets of its GOP: ``frame``)."""
        return self._seg.frame_bytes(self.name, self._a + int(t), self.episode.index)

    def packets(self) -> tuple[list[bytes], np.ndarray]:
        """(every step's stored packet, (T,) int16 GOP positions) of a video-coded camera: one read of the
        episode's byte range, each packet checked against its crc32; nothing decoded."""
        import numpy as np

        seg, a, b, index = self._seg, self._a, self._b, self.episode.index
        data = seg.read(self.name, seg.gop_request(self.name, a, b - 1, index), index)
        return seg.gop_packets(self.name, a, b - 1, data, index), np.asarray(seg.gop_position(self.name)[a:b])

    def frame_request(self, t: int) -> tuple:
        return self._seg.frame_request(self.name, self._a + int(t), self.episode.index)

    def check(self, t: int, data: bytes) -> bytes:
        """``data`` (the bytes read for step t) if its length and crc32 are the recorded ones."""
        return self._seg.check_frame(self.name, self._a + int(t), data, self.episode.index)

    def frame(self, t: int) -> np.ndarray:
        """(H,W,3) uint8 RGB at step t (a video frame: its GOP decoded up to t, kept in ``video.CACHE``)."""
        if self.video:
            return self.episode.store.read_frames([(self, int(t))])[0]
        from ..images import decode  # OpenCV: not when a store is opened

        return decode(self.encoded(t))

    def frames(self, steps) -> np.ndarray:
        """(len(steps),H,W,3) uint8 RGB at ``steps``; video frames decode each GOP they need once (not cached)."""
        import numpy as np

        if not self.video:
            return np.stack([self.frame(int(t)) for t in steps])
        return np.stack(self.episode.store.read_frames([(self, int(t)) for t in steps], cache=False))

    @cached_property
    def rgb(self) -> np.ndarray:
        """(T,H,W,3) uint8 RGB, all frames decoded."""
        return self.frames(range(self._b - self._a))

    def __len__(self) -> int:
        return self._b - self._a


class EpisodeView:
    """A lazily loaded stored episode. Poses are T_base_ee (T,4,4), metres; gripper openness 0 closed..1 open.
    The schema's optional segment arrays are attributes of their name (``gripper_cmd`` (T,) float32,
    ``ee_pose_cmd`` (T,4,4), ``joints`` (T,J) rad, any other), None where not recorded."""

    def __init__(self, store: Store, entry: EpisodeEntry):
        self.store, self.entry, self.index = store, entry, entry.index
        self._seg = store.segment(entry.segment.name)
        self._a, self._b = entry.start, entry.stop

    def __len__(self) -> int:
        return self._b - self._a

    def _rows(self, path):
        return self._seg.rows(path, self._a, self._b, self.index)

    id = property(lambda self: self.entry.id)  # stable: never changes, whatever else is committed or deleted
    source = property(lambda self: self.entry.source)
    source_id = property(lambda self: self.entry.source_id)
    task = property(lambda self: self.entry.task)
    robot = property(lambda self: self.entry.robot)
    success = property(lambda self: self.entry.success)
    language = property(lambda self: list(self.entry.language))
    metadata = property(lambda self: self.entry.metadata)
    record = property(lambda self: self.entry.record)  # the stored record, for source-specific extras
    segment = property(lambda self: self.entry.segment.name)
    target_spec = property(lambda self: dict(self.entry.segment.targets))
    run = property(lambda self: dict(self.entry.segment.run))

    @cached_property
    def ee_pose(self) -> np.ndarray:
        return self._rows("ee_pose")

    @cached_property
    def gripper(self) -> np.ndarray:
        return self._rows("gripper")

    def __getattr__(self, name: str):
        return optional(self, "segment", name)

    def recorded(self, path: str) -> tuple[int, ...] | None:
        """The per-step shape (after N) of the segment's array ``path`` (e.g. 'joints', 'cameras/front/depth'),
        None where the segment does not hold it; reads the array's metadata only."""
        a = self._seg.array(path)
        return None if a is None else tuple(int(n) for n in a.shape[1:])

    @cached_property
    def timestamps(self) -> np.ndarray:
        return self._rows("timestamp")

    @cached_property
    def horizon_mask(self) -> np.ndarray:
        """(T,H) bool: False where step t+k is past the episode's end (the stored ``targets_mask`` array).
        Not the validity of any camera's targets: that is ``targets_mask[camera]``."""
        return self._rows("targets_mask")

    @cached_property
    def cameras(self) -> dict[str, CameraView]:
        return {n: CameraView(self, n) for n in self.entry.cameras}

    @property
    def targets(self) -> PerCamera:
        """camera name -> (T,H,10) float32 targets (``CameraView.targets``); valid only where
        ``targets_mask[camera]`` is True (never for an uncalibrated camera)."""
        return PerCamera("targets", {n: c.targets for n, c in self.cameras.items()})

    @property
    def targets_mask(self) -> PerCamera:
        """camera name -> (T,H) bool validity of that camera's targets (``CameraView.targets_mask``): False past
        the end and everywhere while the camera is uncalibrated. Per camera, because one episode can have
        calibrated and uncalibrated cameras; the horizon alone is ``horizon_mask``."""
        return PerCamera("targets_mask", {n: c.targets_mask for n, c in self.cameras.items()})

    def __repr__(self) -> str:
        return (
            f"<Episode {self.index} {self.source}:{self.source_id} task={self.task!r} T={len(self)} "
            f"cameras={list(self.entry.cameras)}>"
        )


class Store:
    """An opened store: ``len(store)`` episodes in a stable global order, ``store.episode(i)``.

    ``store.index`` (:class:`~e2data.store.index.StoreIndex`) holds the committed episodes and cameras as
    typed records, read once at open."""

    def __init__(self, path):
        self.path = str(path)
        attributes = root_attributes(self.path)  # checked: an e2data store of the current schema
        url = is_url(self.path)  # the one rule (store/remote.py): a URL goes through fsspec, a path through files
        self.local_root = None if url else Path(self.path)
        self.remote = RemoteRoot(self.path) if url else None  # object stores: ranged frame reads
        self.documents = self.remote or LocalDocuments(self.local_root)
        from .calibrations import Overlay, name_in_force  # calibration overlay: the version in force, or None

        name = name_in_force(attributes)
        self.calibration_overlay = None if name is None else Overlay(self.root, name)
        from .merge import open_references  # merged stores: segments read from the stores they live in

        references = open_references(self.documents, self.path)
        self._sources = {seg: src for src, wanted in references for seg in wanted}
        self.index = StoreIndex.read(self.documents, [(src.index, wanted) for src, wanted in references])
        self._segments: dict[str, _Segment] = {}

    @cached_property
    def root(self) -> zarr.Group:
        """The store's zarr root group, opened on first use (arrays need it; the index does not)."""
        return open_group(self.path, mode="r")

    def camera_calibrated(self, entry: EpisodeEntry, camera: str) -> tuple[bool, dict]:
        """(calibrated, provenance) of an episode's camera under the calibration in force, from the index and
        the overlay alone (no array read): what ``CameraView.calibrated``/``.calibration`` return."""
        overlay = self.calibration_overlay_of(entry.segment.name)
        found = overlay.lookup(entry, camera) if overlay is not None else None
        rec = entry.cameras[camera]
        return (True, found.calibration) if found is not None else (rec.calibrated, rec.calibration)

    @property
    def calibrations_in_force(self) -> bool:
        """Whether a calibration version (``e2data calibrate``) is in force here or in a store this one
        references (a merge): then an episode's cameras may be calibrated unlike its record says."""
        return self.calibration_overlay is not None or any(src.calibrations_in_force for src in self._sources.values())

    def calibration_overlay_of(self, segment: str):
        """The calibration version in force over ``segment``: that of the store it lives in (a merged store's
        input), or None."""
        return (self._sources[segment] if segment in self._sources else self).calibration_overlay

    def segment(self, name: str) -> _Segment:
        if name in self._sources:
            return self._sources[name].segment(name)
        seg = self._segments.get(name)
        if seg is None:
            seg = self._segments[name] = _Segment(self, self.index.segments[name])
        return seg

    @property
    def segments(self) -> list[_Segment]:
        return [self.segment(name) for name in self.index.segments]

    def __len__(self) -> int:
        return len(self.index)

    def episode(self, i: int | str) -> EpisodeView:
        """Episode by index (negative counts from the end) or by its stable 12-digit id."""
        try:
            return EpisodeView(self, self.index.find(i))
        except E2DataError as exc:
            raise E2DataError(f"{self.path}: {exc}") from None

    def __iter__(self):
        return (self.episode(i) for i in range(len(self)))

    def __getitem__(self, i: int) -> EpisodeView:
        return self.episode(i)

    def encoded_frames(self, frames: list[tuple[CameraView, int]]) -> list[bytes]:
        """The stored bytes of many ``(camera, step)`` frames; on object stores one batch of concurrent
        ranged GETs (``remote.read_ranges``), locally one pread each."""
        if self.remote is None:
            return [cam.encoded(t) for cam, t in frames]
        requests = [cam.frame_request(t) for cam, t in frames]
        if requests and all(isinstance(r[0], RangedBytes) for r in requests):
            return [cam.check(t, data) for (cam, t), data in zip(frames, read_ranges(requests))]
        return [cam.encoded(t) for cam, t in frames]

    def read_frames(self, frames: list[tuple[CameraView, int]], cache: bool = True, sizes: list | None = None) -> list:
        """Many ``(camera, step)`` frames as a batch needs them (``frames.read_frames``): JPEG/PNG frames as
        their stored bytes, video frames decoded (each GOP once; ``cache``: through ``video.CACHE``; ``sizes``:
        (w, h) per frame, video frames scaled to it)."""
        return read_frames(self, frames, cache, sizes)

    def committed_keys(self, run_key: str) -> set[str]:
        return self.index.committed_keys(run_key)

    def holds_arrays(self, arrays: list[tuple[str, str]]) -> list[bool]:
        """For each (segment, array path inside it, e.g. 'cameras/front/robot_mask'): whether the segment holds
        that array (an optional one is there only where its episodes record it). From the arrays' metadata
        documents alone, no zarr: one batch of reads per store the segments live in (a merged store's inputs)."""
        out = [False] * len(arrays)
        by_store: dict[int, tuple[Store, list[int]]] = {}
        for i, (segment, _) in enumerate(arrays):
            src = self._sources.get(segment, self)
            by_store.setdefault(id(src), (src, []))[1].append(i)
        for src, where in by_store.values():
            wanted = [arrays[i] for i in where]
            if src is not self:
                found = src.holds_arrays(wanted)
            else:
                found = [
                    d is not None for d in self.documents.get([f"{SEGMENTS}/{s}/{p}/zarr.json" for s, p in wanted])
                ]
            for i, held in zip(where, found):
                out[i] = held
        return out

    def size_bytes(self) -> int | None:
        """Bytes of every file under a local store (walks the tree; None for URLs). ``index.bytes`` is the
        cheap figure from the records."""
        if self.local_root is None:
            return None
        return sum(f.stat().st_size for f in self.local_root.rglob("*") if f.is_file())


def open_store(path=None) -> Store:
    return Store(default_store_path(path))
