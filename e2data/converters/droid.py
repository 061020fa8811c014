"""DROID source: the RLDS release (TFDS ``droid`` 1.0.1, ``droid_100`` 1.0.0) plus the calibration release.

Conventions translated here, once (facts: shared/reference/sources.md, section DROID):

* ``cartesian_position`` (observed and ``action_dict``) = flange position (m) + scipy extrinsic 'xyz'
  Euler angles (rad) in the robot base frame -> ``T_base_ee``; ``--tcp-offset`` moves it along the flange
  +z axis (the seed paper's code uses 0.15 m; the default 0 keeps DROID's flange pose).
* ``gripper_position`` is closure, 0 open .. 1 closed; the store keeps openness = 1 - closure (measured from
  ``observation``, commanded from ``action_dict``).
* Camera poses are camera->base of the left lens in OpenCV axes, 6-D like the end-effector. Exterior
  cameras: the improved calibration release joined by episode id (``cam2base_extrinsics.json``, then the
  superset) wins over the 1.0.1 episode metadata (the original calibration); each camera's ``calibration``
  says which was used. ``exterior_image_1_left`` / ``_2_left`` are the two non-wrist serials in sorted order.
  The wrist camera moves with the hand: ``T_base_cam(t) = T_base_flange(t) inv(T_base_flange(0))
  T_base_cam(0)``, with the metadata value at step 0. Cameras without any pose (1.0.0 metadata, zeros)
  get an identity placeholder and ``calibrated=False``, so ``e2data calibrate`` can fill them in.
* Intrinsics ``[fx, cx, fy, cy]`` at 1280x720 from ``intrinsics.json`` (either shape), scaled to the stored
  320x180 pixel-centre exactly; zero entries are rejected per camera with a warning and replaced by the
  documented defaults (``droid_calibration.DEFAULT_INTRINSICS``), marked as such.
* Images: the RLDS JPEG bytes are kept byte-for-byte (``tfds.decode.SkipDecoding``); frames are 320x180.
* Success = ``/success/`` in ``file_path``; the three instructions (plus the annotation file's), empty ones
  dropped; timestamps = step / 15 Hz; ``keep_ranges_1_0_1.json`` drops idle steps (recorded in metadata).

Reading: ``tfds.builder_from_directory`` gives the features and the split's files and shard lengths. Item
``i`` is example ``i`` of the split in file order (the order of ``split='train[i:i+1]'``). Only files that
hold selected items are opened, reading stops after the last selected record of a file, and unselected
records are dropped by ``tf.data`` before they are parsed; parsing runs in parallel in ``tf.data``.
"""

from __future__ import annotations

import logging
import os
from typing import Any, Iterable, Iterator

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")  # no TF maths here (only tf.data parsing); silences its banner

import numpy as np
import tensorflow as tf
import tensorflow_datasets as tfds

from .. import geometry
from ..episode import Camera, Episode
from ..errors import E2DataError, EpisodeError
from .base import Converter, Item
from .droid_calibration import DEFAULT_INTRINSICS, Release, keep_index, parse_intrinsics, parse_pose6, relative_episode_path

log = logging.getLogger("e2data.droid")
tfds.disable_progress_bar()

FPS = 15.0
WIDTH, HEIGHT = 320, 180  # stored RLDS frame size
# store camera name -> (release role, metadata extrinsics key, camera model)
CAMERAS = {
    "exterior_image_1_left": ("ext1", "extrinsics_exterior_cam_1", "ZED 2"),
    "exterior_image_2_left": ("ext2", "extrinsics_exterior_cam_2", "ZED 2"),
    "wrist_image_left": ("wrist", "extrinsics_wrist_cam", "ZED Mini"),
}
LANGUAGE_KEYS = ("language_instruction", "language_instruction_2", "language_instruction_3")
REQUIRED = ["steps/observation/" + k for k in (*CAMERAS, "cartesian_position", "gripper_position")] + [
    "steps/action_dict/cartesian_position", "steps/action_dict/gripper_position", "episode_metadata/file_path"]
WRIST_RULE = "T_base_ee(t) @ inv(T_base_ee(0)) @ T_base_cam(0)"


def _resolve_dataset_dir(path: str) -> str:
    """Accept the version directory itself, or a dataset / data directory holding exactly one version."""
    path = str(path).rstrip("/")
    if tf.io.gfile.exists(f"{path}/dataset_info.json"):
        return path
    found = sorted(set(tf.io.gfile.glob(f"{path}/*/dataset_info.json") + tf.io.gfile.glob(f"{path}/*/*/dataset_info.json")))
    if len(found) == 1:
        return found[0].rsplit("/", 1)[0]
    if found:
        raise E2DataError(f"--input {path}: several TFDS datasets below it ({', '.join(f.rsplit('/', 1)[0] for f in found)}); "
                          "pass one version directory, e.g. <data_dir>/droid/1.0.1")
    raise E2DataError(f"--input {path}: not a prepared TFDS dataset (no dataset_info.json); "
                      "expected the RLDS directory, e.g. <data_dir>/droid/1.0.1 or gs://gresearch/robotics/droid_100/1.0.0")


def _flat_keys(features, prefix: str = "") -> set[str]:
    out = set()
    for k, f in features.items():
        inner = getattr(f, "feature", f)  # Dataset/Sequence -> element features
        if isinstance(inner, tfds.features.FeaturesDict):
            out |= _flat_keys(inner, f"{prefix}{k}/")
        else:
            out.add(prefix + k)
    return out


def _text(x) -> str:
    if isinstance(x, (bytes, np.bytes_)):
        return bytes(x).decode("utf-8", errors="replace")
    if isinstance(x, np.ndarray) and x.shape == ():
        return _text(x.item())
    return str(x)


def _py(x):
    """A metadata value from tf.data: bytes -> str, numpy scalars -> Python, arrays kept."""
    if isinstance(x, np.ndarray) and x.shape == ():
        x = x.item()
    if isinstance(x, (bytes, np.bytes_)):
        return _text(x)
    if isinstance(x, np.generic):
        return x.item()
    return x


class DroidConverter(Converter):
    """Convert DROID RLDS episodes, joined with the calibration release when given.

    Options: input (TFDS directory or URL), split, calibration_dir (release directory with the standard file
    names), the individual release files (episode_paths_file, camera_serials_file, extrinsics_file,
    superset_file, intrinsics_file, language_file, keep_ranges), tcp_offset (metres along flange +z).
    """

    name = "droid"

    def __init__(self, input: str, split: str = "train", calibration_dir: str | None = None,
                 episode_paths_file: str | None = None, camera_serials_file: str | None = None,
                 extrinsics_file: str | None = None, superset_file: str | None = None,
                 intrinsics_file: str | None = None, language_file: str | None = None,
                 keep_ranges: str | None = None, tcp_offset: float = 0.0, **kw):
        if kw:
            raise E2DataError(f"unknown DROID converter options: {', '.join(sorted(kw))}")
        if not input:
            raise E2DataError("--input: the DROID RLDS directory is required (e.g. <data_dir>/droid/1.0.1)")
        tcp_offset = float(tcp_offset)
        if not np.isfinite(tcp_offset) or abs(tcp_offset) > 1.0:
            raise E2DataError(f"--tcp-offset {tcp_offset}: expected metres along the flange z axis, |offset| <= 1")
        self.dataset_dir = _resolve_dataset_dir(input)
        try:
            self.builder = tfds.builder_from_directory(self.dataset_dir)
        except Exception as exc:
            raise E2DataError(f"--input {self.dataset_dir}: cannot open as a TFDS dataset ({exc})") from None
        info = self.builder.info
        if split not in info.splits:
            raise E2DataError(f"--split {split!r}: the dataset has splits {', '.join(info.splits)}")
        self.features = info.features
        keys = _flat_keys(self.features)
        missing = [k for k in REQUIRED if k not in keys]
        if missing:
            raise E2DataError(f"--input {self.dataset_dir}: not a DROID RLDS dataset (missing feature {missing[0]})")
        self.keys = keys
        self.has_extrinsics = "episode_metadata/extrinsics_exterior_cam_1" in keys
        self.language_keys = [k for k in LANGUAGE_KEYS if f"steps/{k}" in keys]
        si = info.splits[split]
        self.filepaths = [str(p) for p in si.filepaths]
        self.shard_lengths = [int(n) for n in si.shard_lengths]
        self.num_examples = int(sum(self.shard_lengths))
        self.release = Release.from_options(calibration_dir, episode_paths=episode_paths_file,
                                            camera_serials=camera_serials_file, extrinsics=extrinsics_file,
                                            superset=superset_file, intrinsics=intrinsics_file,
                                            language=language_file, keep_ranges=keep_ranges)
        self.split = split
        self.version = str(info.version)
        self.tcp_offset = tcp_offset
        self.T_flange_tcp = geometry.make_pose(np.eye(3), np.array([0.0, 0.0, tcp_offset]))
        super().__init__(input=str(input), split=split, tcp_offset=tcp_offset, calibration_dir=calibration_dir,
                         episode_paths_file=episode_paths_file, camera_serials_file=camera_serials_file,
                         extrinsics_file=extrinsics_file, superset_file=superset_file, intrinsics_file=intrinsics_file,
                         language_file=language_file, keep_ranges=keep_ranges)

    # ------------------------------------------------------------------ identity
    def input_description(self) -> str:
        """The dataset's identity, not its path: shards run on machines that mount it elsewhere agree."""
        return f"tfds:{self.builder.info.name}/{self.version}/{self.split} ({self.num_examples} episodes, {len(self.filepaths)} files)"

    def run_options(self) -> dict:
        return {"split": self.split, "tcp_offset_m": self.tcp_offset, "release": self.release.identity()}

    def items(self) -> list[Item]:
        # group = the tfrecord file holding the example: --shard i/n gives each process whole files
        files = np.repeat(np.arange(len(self.shard_lengths)), self.shard_lengths)
        return [Item(key=f"{self.split}/{i:06d}", ordinal=i, group=int(files[i])) for i in range(self.num_examples)]

    # ------------------------------------------------------------------ reading
    def _decoders(self) -> dict:
        return {"steps": {"observation": {k: tfds.decode.SkipDecoding() for k in CAMERAS}}}

    def _dataset(self, ordinals: list[int]) -> tf.data.Dataset:
        """(ordinal, example) for the sorted ``ordinals``, in that order; unselected records are never parsed."""
        starts = np.concatenate([[0], np.cumsum(self.shard_lengths)[:-1]]).astype(np.int64)
        keep = np.zeros(self.num_examples, dtype=bool)
        keep[ordinals] = True
        paths, first, count = [], [], []
        for f, (s, n) in enumerate(zip(starts, self.shard_lengths)):
            sel = np.flatnonzero(keep[s:s + n])
            if len(sel):
                paths.append(self.filepaths[f])
                first.append(int(s))
                count.append(int(sel[-1]) + 1)  # stop reading after the last selected record
        keep_t = tf.constant(keep)
        features, decoders = self.features, self._decoders()
        lang_keys = self.language_keys

        def records(path, start, n):
            return tf.data.Dataset.zip((tf.data.Dataset.range(start, start + n),
                                        tf.data.TFRecordDataset(path, buffer_size=8 << 20).take(n)))

        @tf.autograph.experimental.do_not_convert  # plain graph code: skip autograph's source rewrite
        def parse(ordinal, serialized):
            ex = features.deserialize_example(serialized, decoders=decoders)
            steps = ex["steps"].batch(1 << 30).get_single_element()
            obs, act = steps["observation"], steps["action_dict"]
            out = {"observation": {k: obs[k] for k in (*CAMERAS, "cartesian_position", "gripper_position")},
                   "action_dict": {k: act[k] for k in ("cartesian_position", "gripper_position")},
                   "language": {k: steps[k][:1] for k in lang_keys},
                   "episode_metadata": ex["episode_metadata"]}
            if "joint_position" in obs:
                out["observation"]["joint_position"] = obs["joint_position"]
            return ordinal, out

        ds = tf.data.Dataset.from_tensor_slices((tf.constant(paths, tf.string), tf.constant(first, tf.int64),
                                                 tf.constant(count, tf.int64))).flat_map(records)
        ds = ds.filter(lambda o, _: tf.gather(keep_t, o))
        ds = ds.map(parse, num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
        return ds.prefetch(2)

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        by_ordinal = {it.ordinal: it for it in items}
        pending = sorted(by_ordinal)
        while pending:
            done = 0
            dataset = self._dataset(pending)  # errors building the pipeline are bugs or bad input: raise them
            try:
                for ordinal, ex in dataset.as_numpy_iterator():
                    ordinal = int(ordinal)
                    item = by_ordinal[ordinal]
                    done = pending.index(ordinal, done) + 1
                    try:
                        yield item, self.convert_example(item, ex)
                    except Exception as exc:  # reported per episode by the pipeline
                        yield item, exc
                pending = []
            except tf.errors.OpError as exc:
                # The record after the last good one could not be read or parsed: report it, go on after it.
                bad = pending[done]
                msg = getattr(exc, "message", str(exc)).strip().splitlines()[0]
                yield by_ordinal[bad], EpisodeError(f"{self.split}[{bad}]", "tfrecord", f"a readable DROID record ({msg})")
                pending = pending[done + 1:]

    # ------------------------------------------------------------------ one episode
    def convert_example(self, item: Item, ex: dict) -> Episode:
        """Translate one parsed RLDS example (numpy) into an Episode."""
        md = {k: _py(v) for k, v in ex["episode_metadata"].items()}
        file_path = str(md["file_path"])
        recording = str(md.get("recording_folderpath", ""))
        rel = relative_episode_path(file_path) if file_path else ""
        sid = rel or f"{self.split}[{item.ordinal}]"
        obs, act = ex["observation"], ex["action_dict"]
        cart = np.asarray(obs["cartesian_position"], dtype=np.float64)
        T0 = len(cart)
        if T0 < 1:
            raise EpisodeError(sid, "steps", "at least one step")
        if cart.shape != (T0, 6):
            raise EpisodeError(sid, "observation/cartesian_position", f"(T, 6) xyz + Euler xyz, got {cart.shape}")
        flange = geometry.pose_from_pos_euler(cart[:, :3], cart[:, 3:], seq="xyz")
        cmd = np.asarray(act["cartesian_position"], dtype=np.float64).reshape(T0, 6)
        flange_cmd = geometry.pose_from_pos_euler(cmd[:, :3], cmd[:, 3:], seq="xyz")
        closure = np.asarray(obs["gripper_position"], dtype=np.float64).reshape(T0)
        closure_cmd = np.asarray(act["gripper_position"], dtype=np.float64).reshape(T0)
        eid = self.release.episode_id(file_path) if file_path else None
        warnings: list[str] = []

        def warn(msg: str) -> None:
            warnings.append(msg)
            log.warning("episode %s: %s", sid, msg)

        serials = self._serials(eid, warn)
        cameras = {name: self._camera(name, ex, md, eid, serials, flange, warn, sid) for name in CAMERAS}

        # Idle steps: keep only the ranges of the release file (after deriving the wrist poses from step 0).
        ranges = self.release.keep_ranges(recording, file_path)
        idx = np.arange(T0) if ranges is None else keep_index(ranges, T0)
        if len(idx) == 0:
            raise EpisodeError(sid, "keep_ranges", f"at least one non-idle step in {ranges} for {T0} steps")
        if len(idx) < T0:
            for cam in cameras.values():
                cam.jpeg = [cam.jpeg[i] for i in idx]
                if np.ndim(cam.T_base_cam) == 3:
                    cam.T_base_cam = cam.T_base_cam[idx]

        language, lang_sources = [], []
        for k in self.language_keys:
            vals = ex["language"][k]
            s = _text(vals[0]).strip() if len(vals) else ""
            if s and s not in language:
                language.append(s)
                lang_sources.append(f"rlds:{k}")
        for i, s in enumerate(self.release.language(eid)):
            if s not in language:
                language.append(s)
                lang_sources.append(f"{self.release.files['language'].name}[{i}]")
        success = True if "/success/" in file_path else (False if "/failure/" in file_path else None)
        joints = obs.get("joint_position")
        meta: dict[str, Any] = {
            "file_path": file_path, "recording_folderpath": recording, "episode_id": eid,
            "rlds": {"dataset": self.builder.info.name, "version": self.version, "split": self.split,
                     "index": int(item.ordinal)},
            "fps": FPS, "tcp_offset_m": self.tcp_offset,
            "ee_frame": "flange" if self.tcp_offset == 0 else f"flange translated {self.tcp_offset} m along its +z",
            "serials": {n: serials.get(CAMERAS[n][0]) for n in CAMERAS},
            "steps_in_source": int(T0), "language_sources": lang_sources,
        }
        for k in ("building", "collector_id", "date", "scene_id", "task_category"):
            if k in md:
                meta[k] = md[k]
        if rel:
            meta["lab"] = rel.split("/")[0]
        if ranges is not None:
            cut = np.setdiff1d(np.arange(T0), idx)
            meta["keep_ranges"] = ranges
            meta["idle_steps_removed"] = int(len(cut))
            meta["idle_ranges_removed"] = _runs(cut)
        elif "keep_ranges" in self.release:
            meta["keep_ranges"] = "episode not listed: all steps kept"
        if warnings:
            meta["warnings"] = warnings
        task = str(md.get("task_category", ""))
        return Episode(
            source="droid", source_id=sid, robot="franka", task=task, success=success, language=language,
            ee_pose=(flange @ self.T_flange_tcp)[idx], ee_pose_cmd=(flange_cmd @ self.T_flange_tcp)[idx],
            gripper=(1.0 - closure)[idx], gripper_cmd=(1.0 - closure_cmd)[idx],
            joints=None if joints is None else np.asarray(joints, dtype=np.float64)[idx],
            timestamps=idx / FPS, cameras=cameras, metadata=meta)

    def _serials(self, eid: str | None, warn) -> dict[str, str]:
        """role (ext1/ext2/wrist) -> serial. RLDS exterior_image_1/2 are the two non-wrist serials sorted."""
        s = self.release.camera_serials(eid)
        out: dict[str, str] = {}
        if s:
            ext = sorted(v for k, v in s.items() if k != "wrist")
            if len(ext) == 2:
                out["ext1"], out["ext2"] = ext
            if "wrist" in s:
                out["wrist"] = s["wrist"]
            return out
        improved = self.release.improved_extrinsics(eid)
        if len(improved) == 2:  # the superset lists both exterior cameras: sorted, they are ext1 and ext2
            out["ext1"], out["ext2"] = sorted(improved)
        elif improved:
            warn(f"the release has extrinsics for serial {', '.join(improved)} but camera_serials.json has no "
                 "entry for this episode, so the camera cannot be identified; not used")
        return out

    def _camera(self, name: str, ex: dict, md: dict, eid: str | None, serials: dict, flange: np.ndarray,
                warn, sid: str) -> Camera:
        role, md_key, model = CAMERAS[name]
        serial = serials.get(role)
        frames = [bytes(b) for b in ex["observation"][name]]
        calib: dict[str, Any] = {"camera_model": model, "serial": serial, "lens": "left"}
        # ---- intrinsics
        K, entry = None, None
        table = self.release.intrinsics(eid)
        if table is not None and serial is not None:
            entry = table.get(serial)
        if entry is not None:
            parsed = parse_intrinsics(entry)
            if isinstance(parsed, str):
                warn(f"{name} (serial {serial}): intrinsics.json entry rejected ({parsed}); "
                     f"using the default {model} intrinsics")
                calib["K_rejected"] = f"{self.release.files['intrinsics'].name}: {parsed}"
            else:
                K = parsed.K_at(WIDTH, HEIGHT)
                calib["K"] = self.release.files["intrinsics"].name
                calib["K_source"] = {"fx_cx_fy_cy": parsed.as_list(), "width": parsed.width, "height": parsed.height}
        if K is None:
            d = DEFAULT_INTRINSICS[model]
            K = d.K_at(WIDTH, HEIGHT)
            why = ("no intrinsics file given" if "intrinsics" not in self.release
                   else "rejected entry" if entry is not None
                   else "camera serial unknown" if serial is None else "episode/serial not in intrinsics.json")
            calib["K"] = f"default {model} ({why})"
            calib["K_default"] = True
            calib["K_source"] = {"fx_cx_fy_cy": d.as_list(), "width": d.width, "height": d.height}
        # ---- pose
        T_cam, source = None, None
        if role != "wrist" and serial is not None:
            imp = self.release.improved_extrinsics(eid).get(serial)
            if imp is not None:
                T_cam, fname, quality = imp
                source = f"{fname} (improved calibration release)"
                if quality:
                    calib["quality"] = quality
        if T_cam is None and md_key in md:
            T_cam = parse_pose6(md[md_key])
            if T_cam is not None:
                source = f"rlds episode_metadata/{md_key} (original DROID calibration)"
        calibrated = T_cam is not None
        if role == "wrist" and calibrated:
            T_ee_cam = geometry.inv(flange[0]) @ T_cam  # flange -> camera, frozen at step 0
            pose = flange @ T_ee_cam
            calib["T_flange_cam"] = np.round(T_ee_cam, 9).tolist()
            calib["pose_rule"] = WRIST_RULE
        elif calibrated:
            pose = T_cam
        else:
            pose = np.eye(4)
            source = "none: no extrinsics for this camera (identity placeholder, uncalibrated)"
        calib["pose"] = source
        return Camera(K=K, T_base_cam=pose, jpeg=frames, width=WIDTH, height=HEIGHT, wrist=role == "wrist",
                      calibrated=calibrated, calibration=calib)


def _runs(idx: np.ndarray) -> list[list[int]]:
    """Sorted indices -> [start, end) runs."""
    out: list[list[int]] = []
    for i in idx.tolist():
        if out and out[-1][1] == i:
            out[-1][1] = i + 1
        else:
            out.append([i, i + 1])
    return out
