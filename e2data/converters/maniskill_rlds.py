"""The Open-X RLDS form of ManiSkill, ``maniskill_dataset_converted_externally_to_rlds`` (0.1.0), read through the
shared RLDS layer (``rlds_reader``). The conventions both ManiSkill forms share are in ``maniskill_conventions``.

Specific to this form (its TFDS catalogue page and the ManiSkill2 RLDS builder that wrote it):

* steps keep all T+1 observations, with a zero action on the last one: all steps are kept, and the last
  commanded gripper repeats the one before.
* cameras ``main_camera`` (``image``) and ``wrist_camera`` (``wrist_image``), 256x256, with
  ``<camera>_{extrinsic_cv, cam2world_gl, intrinsic_cv}`` per step; frames are PNG in the published data
  (decoded), JPEG frames at the feature size are kept byte for byte.
* depth is uint16 **/ 2**10 = metres**.
* ``state`` (18) = 7 joints, 2 fingers (``state[7:9]``, metres), 9 velocities.
* ``episode_metadata/episode_id`` = ``<EnvId>_traj_<n>``; success = reward on the last step (1 for demos).
"""

from __future__ import annotations

import numpy as np

from ..episode import Camera, Episode
from ..errors import EpisodeError
from .base import Item, as_text
from .maniskill_conventions import (
    DEFAULT_FPS,
    ManiskillBase,
    camera_poses,
    finger_openness,
    gripper_action_openness,
    is_moving,
    tcp_to_pose,
)
from .rlds_reader import RldsDataset, camera_frames

RLDS_NAME = "maniskill_dataset_converted_externally_to_rlds"
# RLDS camera -> (rgb feature, depth feature, prefix of its calibration features)
RLDS_CAMERAS = {
    "main_camera": ("image", "depth", "main_camera"),
    "wrist_camera": ("wrist_image", "wrist_depth", "wrist_camera"),
}
RLDS_DEPTH_SCALE = 2.0**10  # uint16 / 2**10 = metres (catalogue: "Divide the depth value by 2**10")


class ManiskillRldsConverter(ManiskillBase):
    """The RLDS form (its TFDS builder folder ``.../maniskill_dataset_converted_externally_to_rlds[/0.1.0]``, or the
    TFDS data_dir holding it)."""

    def __init__(self, input: str = "", **options):
        super().__init__(input=input, **options)
        self.rlds = RldsDataset(
            self.options["input"], self.options["split"], name=RLDS_NAME, example=f"<data_dir>/{RLDS_NAME}/0.1.0"
        )

    def items(self) -> list[Item]:
        return self.rlds.items()

    def episodes(self, items):
        obs = self.rlds.features["steps"]["observation"]
        skip = [f"steps/observation/{k}" for k in ("image", "wrist_image") if k in obs]
        if not self.options["depth"]:
            skip += [f"steps/observation/{k}" for k in ("depth", "wrist_depth") if k in obs]
        return self.rlds.episodes(items, self.convert_example, skip_decoding=skip)

    def convert_example(self, item: Item, raw: dict) -> Episode:
        o = self.options
        eid = f"maniskill:{item.key}"
        steps = raw["steps"]
        md = raw.get("episode_metadata", {})
        ep_name = as_text(md.get("episode_id", b"")) or item.key
        env_id = ep_name.split("_traj_")[0] if "_traj_" in ep_name else ""
        obs = steps["observation"]
        T = len(steps["action"])
        if T < 1:
            raise EpisodeError(eid, "steps", "at least one step")
        if "tcp_pose" not in obs:
            raise EpisodeError(eid, "steps/observation/tcp_pose", "present ([x,y,z,qw,qx,qy,qz] per step)")
        ee = tcp_to_pose(obs["tcp_pose"])
        state = np.asarray(obs["state"], dtype=np.float64)
        if state.shape[1:] != (18,):
            raise EpisodeError(
                eid, "steps/observation/state", f"(T, 18) [7 joints, 2 fingers, 7+2 velocities], got {state.shape}"
            )
        gripper = finger_openness(state[:, 7:9], o["gripper_max"])
        cams, warns = {}, []
        avail = [c for c, (img, _, pre) in RLDS_CAMERAS.items() if img in obs and f"{pre}_intrinsic_cv" in obs]
        for c in self._select_cameras(avail, eid, "steps/observation"):
            img_key, depth_key, pre = RLDS_CAMERAS[c]
            H, W = self.rlds.step_shape(f"steps/observation/{img_key}")[:2]
            K = np.asarray(obs[f"{pre}_intrinsic_cv"], dtype=np.float64)
            pose, calib, w = camera_poses(
                eid,
                f"steps/observation/{pre}",
                obs.get(f"{pre}_extrinsic_cv"),
                obs.get(f"{pre}_cam2world_gl"),
                o["pose_source"],
                o["pose_tol_m"],
                o["pose_tol_rad"],
            )
            warns += w
            calib["K"] = f"{pre}_intrinsic_cv per step"
            cam_kw, calib["frames"] = camera_frames(obs[img_key], W, H, eid, f"steps/observation/{img_key}")
            depth = None
            if o["depth"] and depth_key in obs:
                d = np.asarray(obs[depth_key])
                d = d[..., 0] if d.ndim == 4 else d
                depth = (d.astype(np.float32) / RLDS_DEPTH_SCALE).astype(np.float32)
                calib["depth"] = "uint16 / 2**10 -> metres"
            cams[c] = Camera(
                K=K,
                T_base_cam=pose,
                wrist=c == "wrist_camera" or is_moving(pose),
                depth=depth,
                calibration=calib,
                **cam_kw,
            )
        gripper_cmd = None
        if o["gripper_cmd"] and T > 0:
            a = np.asarray(steps["action"], dtype=np.float64)[:, -1]
            if T > 1:
                a = a.copy()
                a[-1] = a[-2]  # the last RLDS step carries a zero placeholder action
            gripper_cmd = gripper_action_openness(a, eid, "steps/action[:, -1]")
        lang_src_text = as_text(steps["language_instruction"][0]) if "language_instruction" in steps else ""
        language, lang_src = self._language(env_id, lang_src_text)
        fps = o["fps"] or DEFAULT_FPS
        reward = np.asarray(steps.get("reward", np.zeros(T)))
        meta = {
            "format": "rlds",
            "dataset": self.rlds.dataset_dir,
            "episode_id": ep_name,
            "file_path": as_text(md.get("file_path", b"")) or "",
            "env_id": env_id,
            "fps": fps,
            "frame": "ManiSkill world",
            "alignment": "all RLDS steps kept (the last carries a zero action)",
            "base_pose_step0": np.asarray(obs["base_pose"][0]).tolist() if "base_pose" in obs else None,
            "gripper": f"clip((state[7] + state[8]) / {o['gripper_max']:g} m)",
            "language_source": lang_src,
            "success_source": "reward on the last step (1 for demos)",
            "warnings": warns,
        }
        return Episode(
            source="maniskill",
            source_id=ep_name,
            ee_pose=ee,
            gripper=gripper,
            gripper_cmd=gripper_cmd,
            timestamps=np.arange(T) / fps,
            cameras=cams,
            language=language,
            task=env_id,
            robot="panda",
            success=bool(reward[-1] > 0),
            joints=state[:, :7],
            metadata=meta,
        )
