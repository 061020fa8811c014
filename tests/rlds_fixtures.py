"""RLDS datasets for the tests, written with tensorflow-datasets in the exact feature layout of the datasets the
shipped RLDS specs are for, from a scene with known geometry.

* ``bridge_dataset``: the FeaturesDict is rebuilt from the real dataset's own ``features.json``
  (tests/data/bridge_dataset/1.0.0), so names, dtypes, shapes and encodings are the real ones.
* ``fractal20220817_data`` and ``berkeley_autolab_ur5``: the feature structure of their TFDS catalogue pages
  (every step and episode feature with its dtype and shape; images JPEG).

Each episode follows a known end-effector trajectory (positions in metres, rotations from a scipy
``Rotation``), a known gripper openness, and frames with a red square in the top-left corner on a grey
background, so colour order and every pose convention can be checked against the truth.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

BRIDGE_FEATURES = Path(__file__).parent / "data" / "bridge_dataset" / "1.0.0" / "features.json"


@dataclass
class Truth:
    position: np.ndarray  # (T, 3) metres
    rotation: Rotation  # T rotations, base <- ee
    openness: np.ndarray  # (T,) 0 closed .. 1 open
    language: str

    @property
    def T_base_ee(self) -> np.ndarray:
        T = np.tile(np.eye(4), (len(self.position), 1, 1))
        T[:, :3, :3] = self.rotation.as_matrix()
        T[:, :3, 3] = self.position
        return T


def truth(seed: int, T: int = 5) -> Truth:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)[:, None]
    position = np.array([0.4, -0.1, 0.2]) + t * rng.uniform(-0.1, 0.1, 3)
    r0, r1 = Rotation.random(random_state=seed).as_rotvec(), rng.uniform(-0.5, 0.5, 3)
    rotation = Rotation.from_rotvec(r0 + t * r1)
    openness = np.clip(1.0 - 1.2 * t[:, 0], 0.0, 1.0)
    return Truth(position, rotation, openness, f"pick up object {seed}")


def frame(height: int, width: int) -> bytes:
    """Grey RGB frame with a red square at the top left, JPEG-encoded (RGB order, as tfds stores images)."""
    rgb = np.full((height, width, 3), 90, np.uint8)
    rgb[: height // 4, : width // 4] = (230, 20, 20)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    return buf.tobytes()


def write_rlds(root, name: str, version: str, features, examples: list[dict], num_shards: int = 1) -> Path:
    """A prepared TFDS dataset ``<root>/<name>/<version>`` holding ``examples`` in this order."""
    import tensorflow_datasets as tfds

    class _Builder(tfds.core.GeneratorBasedBuilder, skip_registration=True):
        VERSION = tfds.core.Version(version)
        RELEASE_NOTES = {version: "e2data test fixture."}

        def _info(self):
            return tfds.core.DatasetInfo(
                builder=self, description=f"{name} test fixture", features=features, disable_shuffling=True
            )

        def _split_generators(self, dl_manager):
            return {"train": self._generate_examples()}

        def _generate_examples(self):
            for i, ex in enumerate(examples):
                yield f"{i:05d}", ex

    _Builder.name = name
    builder = _Builder(data_dir=str(root))
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(num_shards=num_shards), file_format="tfrecord"
    )
    return Path(builder.data_dir)


# ----------------------------------------------------------------------------------------- bridge_dataset
def bridge_features():
    import tensorflow_datasets as tfds

    return tfds.features.FeatureConnector.from_json(json.loads(BRIDGE_FEATURES.read_text()))


def bridge_example(tr: Truth, euler_order: str = "xyz") -> dict:
    T = len(tr.position)
    euler = tr.rotation.as_euler(euler_order)
    img = frame(64, 64)
    steps = [
        {
            "action": np.r_[np.zeros(6), tr.openness[t] > 0.5].astype(np.float32),
            "language_embedding": np.zeros(512, np.float32),
            "is_terminal": False,
            "is_last": t == T - 1,
            "language_instruction": tr.language,
            "is_first": t == 0,
            "discount": 1.0,
            "reward": 0.0,
            "observation": {
                "state": np.r_[tr.position[t], euler[t], tr.openness[t]].astype(np.float32),
                **{f"image_{k}": img for k in range(4)},
            },
        }
        for t in range(T)
    ]
    meta = {"episode_id": 0, "file_path": "fixture", "has_language": True, **{f"has_image_{k}": True for k in range(4)}}
    return {"steps": steps, "episode_metadata": meta}


# ----------------------------------------------------------------------------------------- fractal20220817_data
def fractal_features():
    import tensorflow_datasets as tfds

    f = tfds.features
    t = lambda *shape, dtype=np.float32: f.Tensor(shape=shape, dtype=dtype)  # noqa: E731
    return f.FeaturesDict(
        {
            "steps": f.Dataset(
                {
                    "action": f.FeaturesDict(
                        {
                            "base_displacement_vector": t(2),
                            "base_displacement_vertical_rotation": t(1),
                            "gripper_closedness_action": t(1),
                            "rotation_delta": t(3),
                            "terminate_episode": t(3, dtype=np.int32),
                            "world_vector": t(3),
                        }
                    ),
                    "is_first": f.Scalar(dtype=np.bool_),
                    "is_last": f.Scalar(dtype=np.bool_),
                    "is_terminal": f.Scalar(dtype=np.bool_),
                    "observation": f.FeaturesDict(
                        {
                            "base_pose_tool_reached": t(7),
                            "gripper_closed": t(1),
                            "gripper_closedness_commanded": t(1),
                            "height_to_bottom": t(1),
                            "image": f.Image(shape=(256, 320, 3), dtype=np.uint8, encoding_format="jpeg"),
                            "natural_language_embedding": t(512),
                            "natural_language_instruction": f.Text(),
                            "orientation_box": t(2, 3),
                            "orientation_start": t(4),
                            "robot_orientation_positions_box": t(3, 3),
                            "rotation_delta_to_go": t(3),
                            "src_rotation": t(4),
                            "vector_to_go": t(3),
                            "workspace_bounds": t(3, 3),
                        }
                    ),
                    "reward": f.Scalar(dtype=np.float32),
                }
            )
        }
    )


def fractal_example(tr: Truth, zero_quaternion_at: int | None = None) -> dict:
    T = len(tr.position)
    q = tr.rotation.as_quat()  # x, y, z, w
    if zero_quaternion_at is not None:
        q[zero_quaternion_at] = 0.0
    img = frame(256, 320)
    z = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    steps = [
        {
            "action": {
                "base_displacement_vector": z(2),
                "base_displacement_vertical_rotation": z(1),
                "gripper_closedness_action": z(1),
                "rotation_delta": z(3),
                "terminate_episode": np.array([0, 1, 0], np.int32),
                "world_vector": z(3),
            },
            "is_first": t == 0,
            "is_last": t == T - 1,
            "is_terminal": t == T - 1,
            "reward": float(t == T - 1),
            "observation": {
                "base_pose_tool_reached": np.r_[tr.position[t], q[t]].astype(np.float32),
                "gripper_closed": np.array([1.0 - tr.openness[t]], np.float32),
                "gripper_closedness_commanded": z(1),
                "height_to_bottom": z(1),
                "image": img,
                "natural_language_embedding": z(512),
                "natural_language_instruction": tr.language,
                "orientation_box": z(2, 3),
                "orientation_start": z(4),
                "robot_orientation_positions_box": z(3, 3),
                "rotation_delta_to_go": z(3),
                "src_rotation": z(4),
                "vector_to_go": z(3),
                "workspace_bounds": z(3, 3),
            },
        }
        for t in range(T)
    ]
    return {"steps": steps}


# ----------------------------------------------------------------------------------------- berkeley_autolab_ur5
def autolab_features():
    import tensorflow_datasets as tfds

    f = tfds.features
    t = lambda *shape: f.Tensor(shape=shape, dtype=np.float32)  # noqa: E731
    return f.FeaturesDict(
        {
            "steps": f.Dataset(
                {
                    "action": f.FeaturesDict(
                        {
                            "gripper_closedness_action": f.Scalar(dtype=np.float32),
                            "rotation_delta": t(3),
                            "terminate_episode": f.Scalar(dtype=np.float32),
                            "world_vector": t(3),
                        }
                    ),
                    "is_first": f.Scalar(dtype=np.bool_),
                    "is_last": f.Scalar(dtype=np.bool_),
                    "is_terminal": f.Scalar(dtype=np.bool_),
                    "observation": f.FeaturesDict(
                        {
                            "hand_image": f.Image(shape=(480, 640, 3), dtype=np.uint8, encoding_format="jpeg"),
                            "image": f.Image(shape=(480, 640, 3), dtype=np.uint8, encoding_format="jpeg"),
                            "image_with_depth": f.Image(shape=(480, 640, 1), dtype=np.float32),
                            "natural_language_embedding": t(512),
                            "natural_language_instruction": f.Text(),
                            "robot_state": t(15),
                        }
                    ),
                    "reward": f.Scalar(dtype=np.float32),
                }
            )
        }
    )


def autolab_example(tr: Truth, joints: np.ndarray, closed_override: float | None = None) -> dict:
    T = len(tr.position)
    q = tr.rotation.as_quat()
    img = frame(480, 640)
    depth = np.zeros((480, 640, 1), np.float32)
    steps = []
    for t in range(T):
        closed = float(tr.openness[t] < 0.5) if closed_override is None else closed_override
        state = np.r_[joints[t], tr.position[t], q[t], closed, 0.0].astype(np.float32)
        steps.append(
            {
                "action": {
                    "gripper_closedness_action": 0.0,
                    "rotation_delta": np.zeros(3, np.float32),
                    "terminate_episode": float(t == T - 1),
                    "world_vector": np.zeros(3, np.float32),
                },
                "is_first": t == 0,
                "is_last": t == T - 1,
                "is_terminal": t == T - 1,
                "reward": 0.0,
                "observation": {
                    "hand_image": img,
                    "image": img,
                    "image_with_depth": depth,
                    "natural_language_embedding": np.zeros(512, np.float32),
                    "natural_language_instruction": tr.language,
                    "robot_state": state,
                },
            }
        )
    return {"steps": steps}
