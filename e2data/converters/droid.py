"""DROID source: the RLDS release (TFDS ``droid`` 1.0.1, ``droid_100`` 1.0.0) plus the calibration release.

Conventions translated here, once (facts from the DROID paper and its RLDS feature descriptions, the
calibration release's README; docs/sources.md lists them with their sources):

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

Reading goes through the shared RLDS layer (``rlds_reader``): item ``i`` is example ``i`` of the split in file
order, ``--shard`` deals out whole TFRecord files, and only the selected records are parsed.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from .. import geometry
from ..episode import Camera, Episode
from ..errors import E2DataError, EpisodeError
from .base import Converter, Item, as_text
from .droid_calibration import (
    DEFAULT_INTRINSICS,
    Release,
    keep_index,
    parse_intrinsics,
    parse_pose6,
    relative_episode_path,
)
from .droid_options import DroidOptions
from .rlds_reader import RldsDataset, camera_frames, python_value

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
    "steps/action_dict/cartesian_position",
    "steps/action_dict/gripper_position",
    "episode_metadata/file_path",
]
WRIST_RULE = "T_base_ee(t) @ inv(T_base_ee(0)) @ T_base_cam(0)"
EXAMPLE_DIR = "<data_dir>/droid/1.0.1 or gs://gresearch/robotics/droid_100/1.0.0"


class DroidConverter(Converter):
    """Convert DROID RLDS episodes, joined with the calibration release when given (options: ``DroidOptions``)."""

    name = "droid"

    def __init__(self, **options):
        o = DroidOptions.of(options, unknown="DROID")
        if not o.input:
            raise E2DataError("--input: the DROID RLDS directory is required (e.g. <data_dir>/droid/1.0.1)")
        tcp_offset = float(o.tcp_offset)
        if not np.isfinite(tcp_offset) or abs(tcp_offset) > 1.0:
            raise E2DataError(f"--tcp-offset {tcp_offset}: expected metres along the flange z axis, |offset| <= 1")
        self.rlds = RldsDataset(o.input, o.split, name="droid", example=EXAMPLE_DIR)
        keys = set(self.rlds.leaves)
        missing = [k for k in REQUIRED if k not in keys]
        if missing:
            raise E2DataError(
                f"--input {self.rlds.dataset_dir}: not a DROID RLDS dataset (missing feature {missing[0]})"
            )
        self.has_extrinsics = "episode_metadata/extrinsics_exterior_cam_1" in keys
        self.has_joints = "steps/observation/joint_position" in keys
        self.language_keys = [k for k in LANGUAGE_KEYS if f"steps/{k}" in keys]
        self.release = Release.from_options(
            o.calibration_dir,
            episode_paths=o.episode_paths_file,
            camera_serials=o.camera_serials_file,
            extrinsics=o.extrinsics_file,
            superset=o.superset_file,
            intrinsics=o.intrinsics_file,
            language=o.language_file,
            keep_ranges=o.keep_ranges,
        )
        self.split = o.split
        self.version = self.rlds.version
        self.tcp_offset = tcp_offset
        self.T_flange_tcp = geometry.make_pose(np.eye(3), np.array([0.0, 0.0, tcp_offset]))
        super().__init__(**{**o.converter_options(), "input": str(o.input), "tcp_offset": tcp_offset})

    # ------------------------------------------------------------------ identity
    def input_description(self) -> str:
        """The dataset's identity, not its path: shards run on machines that mount it elsewhere agree."""
        return self.rlds.identity()

    def run_options(self) -> dict:
        return {"split": self.split, "tcp_offset_m": self.tcp_offset, "release": self.release.identity()}

    def items(self) -> list[Item]:
        return self.rlds.items()

    # ------------------------------------------------------------------ reading
    def _select(self, ex: dict) -> dict:
        """Graph code: the tensors of one example this converter reads (the rest is never decoded)."""
        steps = ex["steps"]
        obs, act = steps["observation"], steps["action_dict"]
        out = {
            "observation": {k: obs[k] for k in (*CAMERAS, "cartesian_position", "gripper_position")},
            "action_dict": {k: act[k] for k in ("cartesian_position", "gripper_position")},
            "language": {k: steps[k][:1] for k in self.language_keys},
            "episode_metadata": ex["episode_metadata"],
        }
        if self.has_joints:
            out["observation"]["joint_position"] = obs["joint_position"]
        return out

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        return self.rlds.episodes(
            items,
            self.convert_example,
            select=self._select,
            skip_decoding=[f"steps/observation/{k}" for k in CAMERAS],
            select_key=("droid", tuple(self.language_keys), self.has_joints),
        )

    # ------------------------------------------------------------------ one episode
    def convert_example(self, item: Item, ex: dict) -> Episode:
        """Translate one parsed RLDS example (numpy) into an Episode."""
        md = {k: python_value(v) for k, v in ex["episode_metadata"].items()}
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
        warnings: list[str] = []  # -> metadata["warnings"], reported once by the pipeline
        warn = warnings.append

        serials = self._serials(eid, warn)
        cameras = {name: self._camera(name, ex, md, eid, serials, flange, warn, sid) for name in CAMERAS}

        # Idle steps: keep only the ranges of the release file (after deriving the wrist poses from step 0).
        ranges = self.release.keep_ranges(recording, file_path)
        idx = np.arange(T0) if ranges is None else keep_index(ranges, T0)
        if len(idx) == 0:
            raise EpisodeError(sid, "keep_ranges", f"at least one non-idle step in {ranges} for {T0} steps")
        if len(idx) < T0:
            for cam in cameras.values():
                if cam.jpeg is not None:
                    cam.jpeg = [cam.jpeg[i] for i in idx]
                else:
                    cam.rgb = cam.rgb[idx]
                if np.ndim(cam.T_base_cam) == 3:
                    cam.T_base_cam = cam.T_base_cam[idx]

        language, lang_sources = [], []
        for k in self.language_keys:
            vals = ex["language"][k]
            s = as_text(vals[0]).strip() if len(vals) else ""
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
            "file_path": file_path,
            "recording_folderpath": recording,
            "episode_id": eid,
            "rlds": {
                "dataset": self.rlds.name,
                "version": self.version,
                "split": self.split,
                "index": int(item.ordinal),
            },
            "fps": FPS,
            "tcp_offset_m": self.tcp_offset,
            "ee_frame": "flange" if self.tcp_offset == 0 else f"flange translated {self.tcp_offset} m along its +z",
            "serials": {n: serials.get(CAMERAS[n][0]) for n in CAMERAS},
            "steps_in_source": int(T0),
            "language_sources": lang_sources,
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
            source="droid",
            source_id=sid,
            robot="franka",
            task=task,
            success=success,
            language=language,
            ee_pose=(flange @ self.T_flange_tcp)[idx],
            ee_pose_cmd=(flange_cmd @ self.T_flange_tcp)[idx],
            gripper=(1.0 - closure)[idx],
            gripper_cmd=(1.0 - closure_cmd)[idx],
            joints=None if joints is None else np.asarray(joints, dtype=np.float64)[idx],
            timestamps=idx / FPS,
            cameras=cameras,
            metadata=meta,
        )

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
            warn(
                f"the release has extrinsics for serial {', '.join(improved)} but camera_serials.json has no "
                "entry for this episode, so the camera cannot be identified; not used"
            )
        return out

    def _camera(
        self, name: str, ex: dict, md: dict, eid: str | None, serials: dict, flange: np.ndarray, warn, sid: str
    ) -> Camera:
        role, md_key, model = CAMERAS[name]
        serial = serials.get(role)
        frame_kwargs, frames_note = camera_frames(ex["observation"][name], WIDTH, HEIGHT, sid, f"observation/{name}")
        calib: dict[str, Any] = {"camera_model": model, "serial": serial, "lens": "left", "frames": frames_note}
        # ---- intrinsics
        K, entry = None, None
        table = self.release.intrinsics(eid)
        if table is not None and serial is not None:
            entry = table.get(serial)
        if entry is not None:
            parsed = parse_intrinsics(entry)
            if isinstance(parsed, str):
                warn(
                    f"{name} (serial {serial}): intrinsics.json entry rejected ({parsed}); "
                    f"using the default {model} intrinsics"
                )
                calib["K_rejected"] = f"{self.release.files['intrinsics'].name}: {parsed}"
            else:
                K = parsed.K_at(WIDTH, HEIGHT)
                calib["K"] = self.release.files["intrinsics"].name
                calib["K_source"] = {"fx_cx_fy_cy": parsed.as_list(), "width": parsed.width, "height": parsed.height}
        if K is None:
            d = DEFAULT_INTRINSICS[model]
            K = d.K_at(WIDTH, HEIGHT)
            why = (
                "no intrinsics file given"
                if "intrinsics" not in self.release
                else "rejected entry"
                if entry is not None
                else "camera serial unknown"
                if serial is None
                else "episode/serial not in intrinsics.json"
            )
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
        return Camera(
            K=K, T_base_cam=pose, wrist=role == "wrist", calibrated=calibrated, calibration=calib, **frame_kwargs
        )


def _runs(idx: np.ndarray) -> list[list[int]]:
    """Sorted indices -> [start, end) runs."""
    out: list[list[int]] = []
    for i in idx.tolist():
        if out and out[-1][1] == i:
            out[-1][1] = i + 1
        else:
            out.append([i, i + 1])
    return out
