"""Any RLDS dataset (Open X-Embodiment and others), converted by a declarative spec (``rlds_spec``) on the shared
RLDS reading layer (``rlds_reader``: ``tfds.builder_from_directory``, local or any URL tfds reads, sharded by
TFRecord file, JPEG bytes kept when the stored size is the source size).

Conversions done here, once, as the spec declares them:

* the end-effector pose from a feature slice in the spec's format and units (rotation vector, quaternion
  xyzw / wxyz, Euler with its scipy sequence, 4x4) -> ``T_base_ee`` in metres (``@ tcp_offset`` when the
  feature is the flange);
* the gripper from its raw range and direction -> openness 0 closed .. 1 open (values past the declared
  range by more than 2 % are the episode's error: a wrong range or polarity);
* timestamps from a feature (s / ms / us / ns) or the dataset's rate -> seconds;
* language from text features (the first step's value of each, empty ones dropped), success by the spec's rule;
* cameras: frames (BGR swapped when declared), K and the camera pose from the spec, a camera_info file or a
  per-step feature. **Unknown geometry is first-class**: a camera whose intrinsics or extrinsics are
  ``unknown`` is stored with ``calibrated: false``, an identity placeholder pose and a placeholder K
  (f = the larger image side, principal point at the centre), both recorded as placeholders in its
  provenance, for ``e2data calibrate`` to replace.

A spec key naming a missing feature, or a slice past a feature's size, stops the run with one line naming
the dataset and the key; a bad value in one episode (a pose that is not rigid, a gripper outside its range)
skips that episode with one line naming the dataset, episode, feature and expectation.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from ..episode import Camera, Episode, pose_problem
from ..errors import E2DataError, EpisodeError
from .base import Converter, Item, as_text
from .camera_info import load_calibration
from .rlds_options import RldsOptions
from .rlds_reader import RldsDataset, camera_frames, python_value
from .rlds_spec import FeatureRef, RldsCameraSpec, RldsSpec, load_spec, resolve_spec
from .spec_vocabulary import SpecError

PLACEHOLDER_POSE = "none: unknown extrinsics (identity placeholder, uncalibrated)"


def placeholder_K(width: int, height: int) -> np.ndarray:
    """The stand-in K of a camera with unknown intrinsics: f = the larger side (about 53 degrees across it),
    principal point at the image centre (pixel centres at integers)."""
    f = float(max(width, height))
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def _get(example: dict, path: str):
    node = example
    for part in path.split("/"):
        node = node[part]
    return node


class RldsConverter(Converter):
    """Episodes of the RLDS dataset at ``input`` (a TFDS version directory, its dataset directory, or a
    ``data_dir`` holding one dataset; local or ``gs://``) described by ``spec`` (a YAML path or a shipped name);
    options: ``RldsOptions``."""

    name = "rlds"

    def __init__(self, **options):
        o = RldsOptions.of(options, unknown="RLDS")
        if not o.spec:
            raise E2DataError(
                "--spec: expected an RLDS spec (a shipped name such as bridge, or a YAML file; "
                "--inspect prints a skeleton)"
            )
        if not o.input:
            raise E2DataError("--input: expected the RLDS dataset directory (e.g. <data_dir>/bridge_dataset/1.0.0)")
        spec_path = resolve_spec(o.spec)
        self.spec: RldsSpec = load_spec(spec_path)
        self.rlds = RldsDataset(o.input, o.split, name=self.spec.dataset)
        if self.spec.dataset and self.spec.dataset != self.rlds.name:
            raise SpecError(
                f"{spec_path.name}: dataset: written for {self.spec.dataset}, the input is {self.rlds.name} "
                f"({self.rlds.dataset_dir}); use a spec for it (--inspect prints a skeleton)"
            )
        self._check_features()
        digest = hashlib.sha1(spec_path.read_bytes()).hexdigest()[:12]
        super().__init__(input=str(o.input), spec=str(spec_path.resolve()), spec_sha1=digest, split=o.split)
        self._calib: dict[str, Any] = {}

    def input_description(self) -> str:
        return self.rlds.identity()

    def run_options(self) -> dict:
        return {"split": self.options["split"], "spec": self.spec.name, "spec_sha1": self.options["spec_sha1"]}

    def items(self) -> list[Item]:
        return self.rlds.items()

    # ------------------------------------------------------------------ up-front checks
    def _check_features(self) -> None:
        """Every key of the spec names a feature of the dataset, and every slice fits its last axis."""
        leaves, src = self.rlds.leaves, f"{self.rlds.name}: spec {self.spec.name}"
        for ref in self.spec.feature_refs():
            if ref.path not in leaves:
                near = [k for k in leaves if k.rsplit("/", 1)[-1] == ref.path.rsplit("/", 1)[-1]]
                hint = f" (did you mean {near[0]}?)" if near else " (--inspect lists them)"
                raise SpecError(f"{src}: {ref.text}: expected a feature of the dataset, there is none{hint}")
            shape = tuple(leaves[ref.path].shape)
            if ref.index is not None:
                if not shape or shape[-1] is None:
                    raise SpecError(
                        f"{src}: {ref.text}: expected a feature with a last axis to slice, its shape is {shape}"
                    )
                n = shape[-1]
                picked = range(n)[ref.index] if isinstance(ref.index, slice) else None
                if (picked is not None and len(picked) == 0) or (picked is None and not -n <= ref.index < n):
                    raise SpecError(f"{src}: {ref.text}: expected a slice inside the feature's last axis of {n}")
        for cam in self.spec.cameras.values():
            feature = leaves[cam.image.path]
            if type(feature).__name__ != "Image":
                raise SpecError(
                    f"{src}: cameras.{cam.name}.image: expected an image feature, {cam.image.path} is "
                    f"{type(feature).__name__}"
                )

    # ------------------------------------------------------------------ reading
    def _select(self, example: dict) -> dict:
        """Graph code: only the features the spec reads (the rest is never decoded)."""
        out: dict = {}
        for ref in self.spec.feature_refs():
            node, parts = out, ref.path.split("/")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = _get(example, ref.path)
        return out

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        return self.rlds.episodes(
            items,
            self.convert_example,
            select=self._select,
            skip_decoding=[c.image.path for c in self.spec.cameras.values()],
        )

    # ------------------------------------------------------------------ one episode
    def _value(self, ex: dict, ref: FeatureRef, T: int | None, eid: str) -> np.ndarray:
        a = ref.take(np.asarray(_get(ex, ref.path)))
        if T is not None and ref.per_step and len(a) != T:
            raise EpisodeError(eid, ref.text, f"{T} steps, got {len(a)}")
        return a

    def _pose(self, pose_spec, ref: FeatureRef, ex: dict, T: int | None, eid: str) -> np.ndarray:
        raw = self._value(ex, ref, T, eid)
        try:
            P = pose_spec.to_matrix(raw)
        except ValueError as exc:
            raise EpisodeError(eid, ref.text, f"{exc} (spec format {pose_spec.format})") from None
        if pose_spec.recorded == "flange":
            P = P @ pose_spec.tcp_offset
        problem = pose_problem(P)
        if problem:
            raise EpisodeError(eid, ref.text, f"{problem} (spec format {pose_spec.format}, {pose_spec.position_unit})")
        return P

    def _gripper(self, gs, ref: FeatureRef, ex: dict, T: int, eid: str) -> np.ndarray:
        raw = self._value(ex, ref, T, eid).reshape(T, -1)
        if raw.shape[1] != 1:
            raise EpisodeError(
                eid, ref.text, f"one gripper value per step, got shape {raw.shape} (slice it: {ref.path}[i])"
            )
        try:
            return gs.checked_openness(raw[:, 0])
        except ValueError as exc:
            raise EpisodeError(eid, ref.text, f"{exc} (spec gripper range)") from None

    def convert_example(self, item: Item, ex: dict) -> Episode:
        s, split = self.spec, self.options["split"]
        eid = f"{self.rlds.name}:{split}[{item.ordinal}]"
        ee = self._pose(s.ee_pose, s.ee_ref, ex, None, eid)
        T = len(ee)
        if T < 1:
            raise EpisodeError(eid, s.ee_ref.text, "at least one step")
        ee_cmd = self._pose(s.ee_pose_cmd, s.ee_cmd_ref, ex, T, eid) if s.ee_pose_cmd else None
        gripper = self._gripper(s.gripper, s.gripper_ref, ex, T, eid)
        gripper_cmd = self._gripper(s.gripper_cmd, s.gripper_cmd_ref, ex, T, eid) if s.gripper_cmd else None
        raw_ts = self._value(ex, s.timing_ref, T, eid) if s.timing_ref else None
        try:
            timestamps, start = s.timing.seconds(raw_ts, T)
        except ValueError as exc:
            raise EpisodeError(eid, s.timing_ref.text if s.timing_ref else "timestamps", str(exc)) from None
        joints = None
        if s.joints_ref:
            joints = self._value(ex, s.joints_ref, T, eid).astype(np.float64).reshape(T, -1)
            joints = np.deg2rad(joints) if s.joints_unit == "deg" else joints
        language, lang_sources = [], []
        for ref in s.language_refs:
            v = self._value(ex, ref, T, eid)
            text = (as_text(v[0]) if ref.per_step and len(v) else as_text(v) or "").strip()
            if text and text not in language:
                language.append(text)
                lang_sources.append(ref.text)
        for text in s.language_value:
            if text.strip() and text not in language:
                language.append(text.strip())
                lang_sources.append("spec value")
        success, success_source = self._success(ex, T, eid)
        cameras = {name: self._camera(cam, ex, ee, T, eid) for name, cam in s.cameras.items()}
        task = ""
        if s.task_ref:
            v = self._value(ex, s.task_ref, T, eid)
            task = (as_text(v[0]) if s.task_ref.per_step and len(v) else as_text(v)) or ""
        episode_metadata = {k: python_value(v) for k, v in (ex.get("episode_metadata") or {}).items()}
        meta = {
            "rlds": {
                "dataset": self.rlds.name,
                "version": self.rlds.version,
                "split": split,
                "index": int(item.ordinal),
            },
            "spec": s.name,
            "spec_sha1": self.options["spec_sha1"],
            "spec_notes": s.notes,
            "ee_pose_convention": f"{s.ee_ref.text}: {s.ee_pose.describe()}",
            "gripper": f"{s.gripper_ref.text}: openness = (raw - {s.gripper.closed:g}) / "
            f"({s.gripper.open:g} - {s.gripper.closed:g})",
            "start_time_s": start,
            "language_sources": lang_sources,
            "success_source": success_source,
            "episode_metadata": {k: v for k, v in episode_metadata.items() if not isinstance(v, np.ndarray)},
        }
        return Episode(
            source="rlds",
            source_id=f"{self.rlds.name}/{split}[{item.ordinal}]",
            ee_pose=ee,
            ee_pose_cmd=ee_cmd,
            gripper=gripper,
            gripper_cmd=gripper_cmd,
            timestamps=timestamps,
            cameras=cameras,
            language=language,
            task=task or (language[0] if language else ""),
            robot=s.robot,
            success=success,
            joints=joints,
            metadata=meta,
        )

    def _success(self, ex: dict, T: int, eid: str) -> tuple[bool | None, str]:
        s = self.spec
        if s.success_rule == "value":
            return s.success_value, "spec value"
        if s.success_rule == "last_reward":
            reward = np.asarray(_get(ex, "steps/reward"))
            return bool(len(reward) and reward[-1] > 0), "reward of the last step > 0"
        if s.success_rule == "feature":
            v = self._value(ex, s.success_ref, T, eid)
            v = np.asarray(v).ravel()
            return bool(v[-1]) if len(v) else None, f"{s.success_ref.text} (last value)"
        return None, "unknown (the dataset has no success label the spec could rely on)"

    def _file_calibration(self, cam: RldsCameraSpec):
        path = cam.K_source.split(":", 1)[1]
        if path not in self._calib:
            from pathlib import Path

            p = Path(path) if Path(path).is_absolute() else Path(self.spec.path).parent / path
            self._calib[path] = load_calibration(p, cam.mount, {})
        return self._calib[path]

    def _camera(self, cam: RldsCameraSpec, ex: dict, ee: np.ndarray, T: int, eid: str) -> Camera:
        H, W = self.rlds.step_shape(cam.image.path)[:2]
        field = cam.image.text
        frames = self._value(ex, cam.image, T, eid)
        kwargs, frames_note = camera_frames(frames, W, H, eid, field)
        if cam.color == "bgr":
            from ..images import decode

            rgb = kwargs["rgb"] if "rgb" in kwargs else np.stack([decode(b) for b in kwargs["jpeg"]])
            kwargs, frames_note = {"rgb": np.ascontiguousarray(rgb[..., ::-1])}, "source frames decoded, BGR -> RGB"
        calib: dict[str, Any] = {"frames": frames_note, "image": field}
        K, T_fixed, calibrated = cam.K, cam.T_fixed, cam.calibrated
        if cam.K_source.startswith("file:"):
            c = self._file_calibration(cam)
            K, T_fixed, calibrated = c.K, c.T_parent_cam, True
            calib["file"] = c.path
            K_size = c.size
        else:
            K_size = cam.K_size
        if K is None:
            K = placeholder_K(W, H)
            calib.update(K=f"placeholder f = {max(W, H)} px, centre (unknown intrinsics)", K_default=True)
        else:
            from .. import geometry

            if K_size is not None and K_size != (W, H):
                K = geometry.K_scale(K, W / K_size[0], H / K_size[1])
            calib["K"] = "calibration file" if cam.K_source.startswith("file:") else "spec"
        if cam.pose is not None:
            pose = self._pose(cam.pose, cam.pose_ref, ex, T, eid)
            calib["pose"] = cam.extrinsics_source
        elif T_fixed is not None and calibrated:
            pose = ee @ T_fixed if cam.mount == "wrist" else T_fixed
            calib["pose"] = (
                "T_base_cam(t) = T_base_ee(t) @ T_ee_cam" if cam.mount == "wrist" else "T_base_cam"
            ) + f" ({cam.extrinsics_source})"
        else:
            pose, calibrated = np.eye(4), False
            calib["pose"] = PLACEHOLDER_POSE
        return Camera(
            K=K, T_base_cam=pose, wrist=cam.mount == "wrist", calibrated=calibrated, calibration=calib, **kwargs
        )
