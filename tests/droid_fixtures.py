"""Real DROID RLDS datasets for the tests, written with tensorflow-datasets in DROID's exact feature spec.

``write_droid_rlds`` builds a prepared TFDS directory (``<root>/<name>/<version>/``: dataset_info.json,
features.json, ``<name>-train.tfrecord-0000i-of-0000n``) with a tiny ``GeneratorBasedBuilder`` whose
``FeaturesDict`` is DROID's: the step features of 1.0.0/1.0.1 and either the 1.0.1 episode metadata
(building, collector_id, date, scene_id, task_category, three 6-D extrinsics) or the 1.0.0/droid_100 one
(file_path and recording_folderpath only). ``write_release`` writes the calibration release JSON files
(KarlP/droid layout) for the same episodes.

Every episode comes from a known scene (``FixtureEpisode``): a flange trajectory (position + extrinsic
'xyz' Euler, DROID's ``cartesian_position``), gripper closure (DROID: 1 = closed), two exterior cameras
with known camera->base poses (OpenCV axes) and intrinsics at 1280x720, and a wrist camera rigidly
attached to the flange. The images are rendered the way DROID's were made: a 1280x720 frame (grey
background, a red disc at the true projection of the flange origin in the exterior views, a green disc at
the projection of a fixed base-frame point, ``FixtureEpisode.wrist_target``, in the wrist view) resized
to 320x180 and JPEG-encoded. So the converter's geometry can be checked against the pixels, independently
of its own formulas.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

FULL_W, FULL_H = 1280, 720
W, H = 320, 180
LAB = "TESTLAB"
GCS = "gs://xembodiment_data/r2d2/r2d2-data-full"


# --------------------------------------------------------------------------- scene helpers
def look_at(eye, target, roll: float = 0.0) -> np.ndarray:
    """camera->base pose, OpenCV axes (x right, y down, z forward), for a camera at ``eye`` looking at
    ``target`` with the base +z axis up in the image, then rolled by ``roll`` rad about its optical axis."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1) @ Rotation.from_euler("z", roll).as_matrix()
    T[:3, 3] = eye
    return T


def pose6(T: np.ndarray) -> np.ndarray:
    """4x4 -> DROID 6-D [x, y, z, a, b, c] with scipy extrinsic 'xyz' Euler angles (radians)."""
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_euler("xyz")])


def from6(v) -> np.ndarray:
    v = np.asarray(v, float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", v[3:]).as_matrix()
    T[:3, 3] = v[:3]
    return T


def K_full(fx, cx, fy, cy) -> np.ndarray:
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def project_full(K, T_base_cam, p_base):
    """Pixel (u, v) at 1280x720 and depth of a base-frame point (independent of e2data.geometry)."""
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    pc = R.T @ (np.asarray(p_base, float) - t)
    uvw = K @ pc
    return uvw[:2] / uvw[2], pc[2]


def render(points_colors, texture: np.ndarray | None = None) -> bytes:
    """Render 1280x720 discs at full-resolution pixel positions, resize to 320x180 like DROID (which used
    bicubic; an exact 4x box filter here) and JPEG-encode. ``texture`` (180,320,3 int16) is added after the
    resize to give the frames natural-image JPEG sizes (benchmarks). Returns the JPEG bytes of the RGB image."""
    img = np.full((FULL_H, FULL_W, 3), 96, np.uint8)
    img[:, :, 2] = 110  # a slightly bluish grey, far from the marker colours
    shift = 4  # sub-pixel disc centres (1/16 px)
    for (u, v), colour in points_colors:
        if -50 < u < FULL_W + 50 and -50 < v < FULL_H + 50:
            # OpenCV draws with integer pixel centres at integer coordinates, like the pinhole model here.
            cv2.circle(img, (int(round(u * 16)), int(round(v * 16))), 24 * 16, colour, -1, cv2.LINE_AA, shift)
    small = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    if texture is not None:
        small = np.clip(small.astype(np.int16) + texture, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def marker_centroid(rgb: np.ndarray, colour: str = "red") -> tuple[float, float] | None:
    """Intensity-weighted centroid (u, v) in pixels of the red (or green) disc in a 320x180 RGB image."""
    img = rgb.astype(np.float64)
    if colour == "red":
        w = img[:, :, 0] - 0.5 * (img[:, :, 1] + img[:, :, 2])
    else:
        w = img[:, :, 1] - 0.5 * (img[:, :, 0] + img[:, :, 2])
    w = np.clip(w - 20.0, 0, None)
    if w.sum() < 50:
        return None
    vs, us = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return float((w * us).sum() / w.sum()), float((w * vs).sum() / w.sum())


# --------------------------------------------------------------------------- episodes
SERIAL_EXT_A, SERIAL_EXT_B, SERIAL_WRIST = "18482824", "24259877", "13062452"  # A < B (sorted order)
K_EXT_A = (531.2, 641.7, 530.6, 362.3)  # [fx, cx, fy, cy] at 1280x720
K_EXT_B = (527.9, 637.4, 528.4, 356.8)
K_WRIST = (733.5, 646.1, 733.1, 351.9)
T_EE_WRIST = np.eye(4)
T_EE_WRIST[:3, :3] = Rotation.from_euler("xyz", [0.15, -0.2, 1.45]).as_matrix()
T_EE_WRIST[:3, 3] = [-0.07, 0.03, 0.05]


@dataclass
class FixtureEpisode:
    """One known episode. ``ext_true`` are the true camera->base poses the images are drawn with;
    ``ext_meta`` what the 1.0.1 metadata says (may be perturbed, or None = zeros = missing)."""

    name: str
    T: int = 12
    success: bool = True
    language: tuple[str, str, str] = ("pick up the red block", "grab the block", "lift the red cube")
    seed: int = 0
    idle: tuple[int, int] | None = None  # [a, b): the arm does not move in these steps
    ext_meta_noise: bool = False  # metadata extrinsics perturbed (the improved release has the truth)
    ext_meta_missing: tuple[str, ...] = ()  # cameras (ext1/ext2/wrist) whose metadata extrinsics are zeros
    date: str = "2023-03-07"
    timestamp_dir: str = "Tue_Mar__7_16:19:59_2023"
    episode_id: str = ""
    collector_id: str = "ef107c48"
    texture: bool = False  # textured frames with realistic JPEG sizes (benchmarks); markers stay exact
    # filled by build()
    cart: np.ndarray = field(default=None, repr=False)
    grip: np.ndarray = field(default=None, repr=False)
    joints: np.ndarray = field(default=None, repr=False)
    ext_true: dict = field(default=None, repr=False)
    ext_meta: dict = field(default=None, repr=False)
    frames: dict = field(default=None, repr=False)
    wrist_target: np.ndarray = field(default=None, repr=False)  # base frame, seen by the wrist camera

    @property
    def rel_path(self) -> str:
        return f"{LAB}/{'success' if self.success else 'failure'}/{self.date}/{self.timestamp_dir}"

    @property
    def file_path(self) -> str:
        return f"{GCS}/{self.rel_path}/trajectory.h5"

    @property
    def recording_folderpath(self) -> str:
        return f"{GCS}/{self.rel_path}/recordings/MP4"

    def T_base_ee(self) -> np.ndarray:
        return np.stack([from6(c) for c in self.cart])

    def build(self) -> FixtureEpisode:
        rng = np.random.default_rng(self.seed)
        t = np.arange(self.T, dtype=float)
        if self.idle:
            a, b = self.idle  # hold still in [a, b): the motion parameter stops advancing
            s = np.where(t < a, t, np.where(t < b, a - 1 if a > 0 else 0, t - (b - a)))
        else:
            s = t
        pos = np.stack(
            [0.48 + 0.012 * s, -0.06 + 0.01 * s + 0.01 * rng.standard_normal(), 0.24 + 0.02 * np.sin(0.4 * s)], axis=1
        )
        eul = np.stack([np.pi - 0.04 * s, 0.08 + 0.01 * s, 0.3 + 0.05 * s], axis=1)
        self.cart = np.concatenate([pos, eul], axis=1)
        self.grip = np.clip(0.07 * s, 0, 1)[:, None]  # DROID closure: 0 open .. 1 closed
        self.joints = 0.1 * np.stack([np.sin(s + j) for j in range(7)], axis=1)
        jitter = rng.uniform(-0.05, 0.05, size=(2, 3))
        self.ext_true = {
            "ext1": look_at([0.45, -0.80, 0.55] + jitter[0], [0.52, 0.0, 0.2], 0.1),
            "ext2": look_at([0.40, 0.78, 0.58] + jitter[1], [0.52, 0.0, 0.2], -0.08),
            "wrist": self.T_base_ee()[0] @ T_EE_WRIST,
        }
        self.ext_meta = {}
        for cam, T0 in self.ext_true.items():
            v = pose6(T0)
            if self.ext_meta_noise and cam != "wrist":
                v = v + np.array([0.03, -0.02, 0.025, 0.04, -0.03, 0.05])
            if cam in self.ext_meta_missing:
                v = np.zeros(6)
            self.ext_meta[cam] = v
        mid = self.T_base_ee()[self.T // 2] @ T_EE_WRIST
        self.wrist_target = (mid @ np.array([0.02, 0.01, 0.3, 1.0]))[:3]  # 0.3 m in front of the mid-episode view
        self.frames = self._render()
        if not self.episode_id:
            self.episode_id = f"{LAB}+{self.collector_id}+{self.date}-16h-19m-{self.seed:02d}s"
        return self

    def _render(self) -> dict:
        ee = self.T_base_ee()
        out = {"ext1": [], "ext2": [], "wrist": []}
        tex = None
        if self.texture:
            rng = np.random.default_rng(1000 + self.seed)
            noise = rng.normal(0, 40, (H, W, 3)).astype(np.float32)
            tex = (cv2.GaussianBlur(noise, (0, 0), 1.5) * 1.5 + rng.normal(0, 3, (H, W, 3))).astype(np.int16)
        for t in range(self.T):
            for cam, K4 in (("ext1", K_EXT_A), ("ext2", K_EXT_B)):
                uv, z = project_full(K_full(*K4), self.ext_true[cam], ee[t, :3, 3])
                out[cam].append(render([(uv, (230, 20, 20))] if z > 0 else [], tex))
            uv, z = project_full(K_full(*K_WRIST), ee[t] @ T_EE_WRIST, self.wrist_target)
            out["wrist"].append(render([(uv, (20, 230, 20))] if z > 0 else [], tex))
        return out

    def steps(self) -> list[dict]:
        T = self.T
        nxt = np.minimum(np.arange(T) + 1, T - 1)
        lang = self.language
        out = []
        for t in range(T):
            out.append(
                {
                    "observation": {
                        "exterior_image_1_left": self.frames["ext1"][t],
                        "exterior_image_2_left": self.frames["ext2"][t],
                        "wrist_image_left": self.frames["wrist"][t],
                        "cartesian_position": self.cart[t],
                        "gripper_position": self.grip[t],
                        "joint_position": self.joints[t],
                    },
                    "action_dict": {
                        "cartesian_position": self.cart[nxt[t]],
                        "cartesian_velocity": np.zeros(6),
                        "gripper_position": self.grip[nxt[t]],
                        "gripper_velocity": np.zeros(1),
                        "joint_position": self.joints[nxt[t]],
                        "joint_velocity": np.zeros(7),
                    },
                    "action": np.concatenate([self.cart[nxt[t]], self.grip[nxt[t]]]),
                    "discount": 1.0,
                    "reward": float(t == T - 1 and self.success),
                    "is_first": t == 0,
                    "is_last": t == T - 1,
                    "is_terminal": t == T - 1,
                    "language_instruction": lang[0],
                    "language_instruction_2": lang[1],
                    "language_instruction_3": lang[2],
                }
            )
        return out

    def metadata(self, version: str) -> dict:
        m = {"file_path": self.file_path, "recording_folderpath": self.recording_folderpath}
        if version == "1.0.1":
            m.update(
                building="Building 1",
                collector_id=self.collector_id,
                date=self.date,
                scene_id=7,
                task_category="pick",
                extrinsics_exterior_cam_1=self.ext_meta["ext1"],
                extrinsics_exterior_cam_2=self.ext_meta["ext2"],
                extrinsics_wrist_cam=self.ext_meta["wrist"],
            )
        return m


# --------------------------------------------------------------------------- the TFDS builder
def droid_features(version: str):
    """DROID's FeaturesDict (step features identical in 1.0.0 and 1.0.1; metadata differs)."""
    import tensorflow_datasets as tfds

    tfds_features = tfds.features

    def img(doc):
        return tfds_features.Image(shape=(H, W, 3), dtype=np.uint8, encoding_format="jpeg", doc=doc)

    def t64(n, doc):
        return tfds_features.Tensor(shape=(n,), dtype=np.float64, doc=doc)

    meta = {
        "file_path": tfds_features.Text(doc="Path to the original data file."),
        "recording_folderpath": tfds_features.Text(doc="Path to the folder of recordings."),
    }
    if version == "1.0.1":
        meta.update(
            {
                "building": tfds_features.Text(doc="Building name."),
                "collector_id": tfds_features.Text(doc="Collector ID."),
                "date": tfds_features.Text(doc="Date."),
                "scene_id": tfds_features.Scalar(dtype=np.int64, doc="Scene ID."),
                "task_category": tfds_features.Text(doc="Task category."),
                "extrinsics_exterior_cam_1": t64(6, "Exterior camera 1 extrinsics."),
                "extrinsics_exterior_cam_2": t64(6, "Exterior camera 2 extrinsics."),
                "extrinsics_wrist_cam": t64(6, "Wrist camera extrinsics."),
            }
        )
    return tfds_features.FeaturesDict(
        {
            "steps": tfds_features.Dataset(
                {
                    "observation": tfds_features.FeaturesDict(
                        {
                            "exterior_image_1_left": img("Exterior camera 1 left viewpoint"),
                            "exterior_image_2_left": img("Exterior camera 2 left viewpoint"),
                            "wrist_image_left": img("Wrist camera RGB left viewpoint"),
                            "cartesian_position": t64(6, "Robot Cartesian state"),
                            "gripper_position": t64(1, "Gripper position state"),
                            "joint_position": t64(7, "Joint position state"),
                        }
                    ),
                    "action_dict": tfds_features.FeaturesDict(
                        {
                            "cartesian_position": t64(6, "Commanded Cartesian position"),
                            "cartesian_velocity": t64(6, "Commanded Cartesian velocity"),
                            "gripper_position": t64(1, "Commanded gripper position"),
                            "gripper_velocity": t64(1, "Commanded gripper velocity"),
                            "joint_position": t64(7, "Commanded joint position"),
                            "joint_velocity": t64(7, "Commanded joint velocity"),
                        }
                    ),
                    "action": t64(7, "Robot action, consists of [6x cartesian position, 1x gripper position]."),
                    "discount": tfds_features.Scalar(dtype=np.float32, doc="Discount if provided, default to 1."),
                    "reward": tfds_features.Scalar(
                        dtype=np.float32, doc="Reward if provided, 1 on final step for demos."
                    ),
                    "is_first": tfds_features.Scalar(dtype=np.bool_, doc="True on first step of the episode."),
                    "is_last": tfds_features.Scalar(dtype=np.bool_, doc="True on last step of the episode."),
                    "is_terminal": tfds_features.Scalar(
                        dtype=np.bool_, doc="True on last step of the episode if it is a terminal step."
                    ),
                    "language_instruction": tfds_features.Text(doc="Language Instruction."),
                    "language_instruction_2": tfds_features.Text(doc="Alternative Language Instruction."),
                    "language_instruction_3": tfds_features.Text(doc="Alternative Language Instruction."),
                }
            ),
            "episode_metadata": tfds_features.FeaturesDict(meta),
        }
    )


def write_droid_rlds(
    root, episodes: list[FixtureEpisode], version: str = "1.0.1", name: str = "droid", num_shards: int = 2
) -> Path:
    """Write a prepared TFDS dataset of ``episodes`` (in this order) and return its version directory."""
    import tensorflow_datasets as tfds

    eps = list(episodes)

    class _Builder(tfds.core.GeneratorBasedBuilder, skip_registration=True):
        VERSION = tfds.core.Version(version)
        RELEASE_NOTES = {version: "e2data test fixture in the DROID feature spec."}

        def _info(self):
            return tfds.core.DatasetInfo(
                builder=self,
                description="DROID test fixture",
                features=droid_features(version),
                supervised_keys=None,
                disable_shuffling=True,
            )

        def _split_generators(self, dl_manager):
            return {"train": self._generate_examples()}

        def _generate_examples(self):
            for i, ep in enumerate(eps):
                yield f"{i:05d}", {"steps": ep.steps(), "episode_metadata": ep.metadata(version)}

    _Builder.name = name
    b = _Builder(data_dir=str(root))
    # Keep the generation order (no shuffling by key), so example i of the split is eps[i].
    b.download_and_prepare(download_config=tfds.download.DownloadConfig(num_shards=num_shards), file_format="tfrecord")
    return Path(b.data_dir)


# --------------------------------------------------------------------------- the calibration release
def write_release(
    directory,
    episodes: list[FixtureEpisode],
    *,
    improved: dict | None = None,
    superset: dict | None = None,
    intrinsics_shape: dict | None = None,
    zero_intrinsics: dict | None = None,
    no_intrinsics: tuple[str, ...] = (),
    swap_serial_labels: tuple[str, ...] = (),
    language: dict | None = None,
    keep_ranges: dict | None = None,
) -> Path:
    """Write the KarlP/droid release files for ``episodes``.

    improved: episode name -> camera (ext1/ext2) in cam2base_extrinsics.json (true pose);
    superset: episode name -> cameras in cam2base_extrinsic_superset.json; intrinsics_shape: episode name ->
    'list' ([fx,cx,fy,cy]) or 'dict' ({"cameraMatrix": [...], "width", "height"}); zero_intrinsics: name ->
    camera with [0,0,0,0]; no_intrinsics: names without an intrinsics entry; swap_serial_labels: names whose
    camera_serials.json lists ext1/ext2 in the opposite (unsorted) order; language: name -> 3 strings;
    keep_ranges: name -> [[start, end), ...]."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    improved, superset = improved or {}, superset or {}
    intrinsics_shape, zero_intrinsics = intrinsics_shape or {}, zero_intrinsics or {}
    serial = {"ext1": SERIAL_EXT_A, "ext2": SERIAL_EXT_B, "wrist": SERIAL_WRIST}
    kvals = {"ext1": K_EXT_A, "ext2": K_EXT_B, "wrist": K_WRIST}
    id2path, serials, cam2base, sup, intr, lang, keep = {}, {}, {}, {}, {}, {}, {}
    for ep in episodes:
        eid = ep.episode_id
        id2path[eid] = ep.rel_path
        a, b = (SERIAL_EXT_B, SERIAL_EXT_A) if ep.name in swap_serial_labels else (SERIAL_EXT_A, SERIAL_EXT_B)
        serials[eid] = {"ext1_cam_serial": a, "ext2_cam_serial": b, "wrist_cam_serial": SERIAL_WRIST}
        if ep.name in improved:
            cam = improved[ep.name]
            cam2base[eid] = {
                serial[cam]: pose6(ep.ext_true[cam]).tolist(),
                "quality_metric": 0.93,
                "metric_type": "iou",
            }
        if ep.name in superset:
            entry = {}
            for cam in superset[ep.name]:
                entry[serial[cam]] = pose6(ep.ext_true[cam]).tolist()
                entry[f"{serial[cam]}_quality_metric"] = 0.9
                entry[f"{serial[cam]}_metric_type"] = "iou"
            sup[eid] = entry
        if ep.name not in no_intrinsics:
            shape = intrinsics_shape.get(ep.name, "list")
            entry = {}
            for cam, s in serial.items():
                vals = [0.0, 0.0, 0.0, 0.0] if zero_intrinsics.get(ep.name) == cam else list(kvals[cam])
                entry[s] = vals if shape == "list" else {"cameraMatrix": vals, "width": FULL_W, "height": FULL_H}
            intr[eid] = entry
        if language and ep.name in language:
            l1, l2, l3 = language[ep.name]
            lang[eid] = {"language_instruction1": l1, "language_instruction2": l2, "language_instruction3": l3}
        if keep_ranges and ep.name in keep_ranges:
            keep[f"{ep.recording_folderpath}--{ep.file_path}"] = keep_ranges[ep.name]
    files = {
        "episode_id_to_path.json": id2path,
        "camera_serials.json": serials,
        "cam2base_extrinsics.json": cam2base,
        "cam2base_extrinsic_superset.json": sup,
        "intrinsics.json": intr,
        "droid_language_annotations.json": lang,
        "keep_ranges_1_0_1.json": keep,
    }
    for fname, content in files.items():
        (d / fname).write_text(json.dumps(content))
    return d


def standard_episodes() -> list[FixtureEpisode]:
    """The 1.0.1 fixture: six episodes covering the cases the converter must handle."""
    return [
        FixtureEpisode("plain", T=12, seed=1, timestamp_dir="Tue_Mar__7_16:19:01_2023"),
        FixtureEpisode("improved", T=14, seed=2, ext_meta_noise=True, timestamp_dir="Tue_Mar__7_16:19:02_2023"),
        FixtureEpisode("zero_k", T=10, seed=3, timestamp_dir="Tue_Mar__7_16:19:03_2023"),
        FixtureEpisode(
            "failure",
            T=11,
            seed=4,
            success=False,
            language=("wipe the table", "", ""),
            timestamp_dir="Tue_Mar__7_16:19:04_2023",
        ),
        FixtureEpisode("missing", T=10, seed=5, ext_meta_missing=("ext2",), timestamp_dir="Tue_Mar__7_16:19:05_2023"),
        FixtureEpisode("idle", T=16, seed=6, idle=(5, 9), timestamp_dir="Tue_Mar__7_16:19:06_2023"),
    ]


def standard_release(directory, episodes: list[FixtureEpisode]) -> Path:
    by = {e.name: e for e in episodes}
    assert set(by) >= {"plain", "improved", "zero_k", "missing", "idle"}
    return write_release(
        directory,
        episodes,
        improved={"improved": "ext1"},
        superset={"improved": ["ext1", "ext2"]},
        intrinsics_shape={"improved": "dict", "idle": "dict"},
        zero_intrinsics={"zero_k": "ext2"},
        no_intrinsics=("missing",),
        swap_serial_labels=("improved",),
        keep_ranges={"idle": [[0, 5], [9, 16]]},
    )
