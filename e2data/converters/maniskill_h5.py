"""ManiSkill3 ``RecordEpisode`` trajectories: ``X.h5`` with its episode list ``X.json`` beside it (or a folder of
them, searched recursively). The conventions both ManiSkill forms share are in ``maniskill_conventions``.

Specific to this form (ManiSkill3's ``RecordEpisode`` wrapper and its trajectory format documentation):

* observations hold T+1 entries against T actions (the last observation comes after the final action); the
  last observation is dropped so that step t pairs observation t with action t.
* cameras: ``obs/sensor_data/<cam>/rgb`` with ``obs/sensor_param/<cam>/{extrinsic_cv, cam2world_gl,
  intrinsic_cv}`` (ManiSkill2's ``obs/image`` / ``obs/camera_param`` also read).
* depth: integer depth is **millimetres**; float depth (ManiSkill2) is metres.
* gripper: the last two joints of ``obs/agent/qpos`` are the fingers; the others are the arm joints.
* success, seeds, control mode and the env id come from the JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..episode import Camera, Episode
from ..errors import E2DataError, EpisodeError
from .base import Item
from .maniskill_conventions import (
    DEFAULT_FPS,
    ManiskillBase,
    camera_poses,
    finger_openness,
    gripper_action_openness,
    is_moving,
    tcp_to_pose,
)


class ManiskillH5Converter(ManiskillBase):
    """ManiSkill3 trajectories (a ``.h5`` with its ``.json`` beside it, or a folder of them)."""

    def items(self) -> list[Item]:
        root = Path(self.options["input"])
        files = [root] if root.is_file() else sorted(root.rglob("*.h5"))
        if root.is_file() and root.suffix not in (".h5", ".hdf5"):
            raise E2DataError(f"--input {root}: expected a ManiSkill trajectory .h5 (with its .json beside it)")
        if not files:
            raise E2DataError(f"--input {root}: no ManiSkill trajectory .h5 files found")
        out: list[Item] = []
        for f in files:
            meta = _read_json(f)
            rel = f.name if root.is_file() else str(f.relative_to(root))
            env_info = meta.get("env_info") or {}
            for ep in meta["episodes"]:
                if not isinstance(ep, dict) or "episode_id" not in ep:
                    raise E2DataError(f"{f.with_suffix('.json')}: every entry of 'episodes' needs an 'episode_id'")
                key = f"{rel}/traj_{ep['episode_id']}"
                out.append(Item(key=key, ordinal=len(out), payload=(str(f), ep, env_info, meta.get("source_type"))))
        return out

    # ------------------------------------------------------------------ converting
    def convert(self, item: Item) -> Episode:
        import h5py

        path, ep_meta, env_info, source_type = item.payload
        o = self.options
        env_id = str(env_info.get("env_id", ""))
        eid = f"maniskill:{item.key}"
        with h5py.File(path, "r") as f:
            gname = f"traj_{ep_meta['episode_id']}"
            if gname not in f:
                raise EpisodeError(eid, gname, f"a trajectory group {gname} in {Path(path).name} (listed in the .json)")
            g = f[gname]
            if "obs" not in g:
                raise EpisodeError(
                    eid,
                    f"{gname}/obs",
                    "recorded observations (obs_mode rgb / rgbd / sensor_data; "
                    "obs_mode 'none' has no images: replay with -o rgbd)",
                )
            obs = g["obs"]
            T = _num_actions(g, eid, gname)
            need = T + 1

            def read(name, tail_ndim=None):
                if name not in obs:
                    raise EpisodeError(eid, f"{gname}/obs/{name}", "present (ManiSkill3 RecordEpisode layout)")
                a = obs[name]
                if a.shape[0] != need:
                    raise EpisodeError(
                        eid,
                        f"{gname}/obs/{name}",
                        f"T+1 = {need} rows (one observation more than the {T} actions), got {a.shape[0]}",
                    )
                return np.asarray(a[:T])  # drop the observation after the last action

            tcp = read("extra/tcp_pose")
            if tcp.shape[1:] != (7,):
                raise EpisodeError(eid, f"{gname}/obs/extra/tcp_pose", f"(T+1, 7) [x,y,z,qw,qx,qy,qz], got {tcp.shape}")
            ee = tcp_to_pose(tcp)
            qpos = read("agent/qpos")
            if qpos.ndim != 2 or qpos.shape[1] < 2:
                raise EpisodeError(
                    eid, f"{gname}/obs/agent/qpos", f"(T+1, nq) with the two finger joints last, got {qpos.shape}"
                )
            gripper = finger_openness(qpos[:, -2:], o["gripper_max"])
            data_grp, param_grp = (
                _first_present(obs, ("sensor_data", "image")),
                _first_present(obs, ("sensor_param", "camera_param")),
            )
            if data_grp is None or param_grp is None:
                raise EpisodeError(
                    eid, f"{gname}/obs/sensor_data", "camera images and sensor_param (record with obs_mode rgb or rgbd)"
                )
            names = [c for c in obs[data_grp].keys() if c in obs[param_grp]]
            names = self._select_cameras(names, eid, f"{gname}/obs/{data_grp}")
            cams, warns = {}, []
            for c in names:
                dpath, ppath = f"{data_grp}/{c}", f"{param_grp}/{c}"
                if "rgb" not in obs[dpath]:
                    raise EpisodeError(eid, f"{gname}/obs/{dpath}/rgb", "RGB frames (T+1, H, W, 3) uint8")
                rgb = read(f"{dpath}/rgb")
                if rgb.ndim != 4 or rgb.shape[-1] not in (3, 4) or rgb.dtype != np.uint8:
                    raise EpisodeError(
                        eid, f"{gname}/obs/{dpath}/rgb", f"(T+1, H, W, 3) uint8, got {rgb.dtype} {rgb.shape}"
                    )
                rgb = np.ascontiguousarray(rgb[..., :3])
                H, W = rgb.shape[1:3]
                K = _read_K(obs, f"{ppath}/intrinsic_cv", need, T, eid, gname)
                extr = read(f"{ppath}/extrinsic_cv") if "extrinsic_cv" in obs[ppath] else None
                c2w = read(f"{ppath}/cam2world_gl") if "cam2world_gl" in obs[ppath] else None
                pose, calib, w = camera_poses(
                    eid, f"{gname}/obs/{ppath}", extr, c2w, o["pose_source"], o["pose_tol_m"], o["pose_tol_rad"]
                )
                warns += w
                calib["K"] = "intrinsic_cv per step"
                depth = None
                if o["depth"] and "depth" in obs[dpath]:
                    d = read(f"{dpath}/depth")
                    d = d[..., 0] if d.ndim == 4 else d
                    if d.shape != (T, H, W):
                        raise EpisodeError(eid, f"{gname}/obs/{dpath}/depth", f"(T+1, {H}, {W}, 1), got {d.shape}")
                    if np.issubdtype(d.dtype, np.integer):
                        depth = (np.clip(d.astype(np.float32), 0, None) / 1000.0).astype(np.float32)  # mm -> m
                        calib["depth"] = f"{d.dtype} millimetres -> metres"
                    else:
                        depth = np.clip(d.astype(np.float32), 0, None)
                        calib["depth"] = "float metres (ManiSkill2 layout)"
                moving = is_moving(pose)
                cams[c] = Camera(K=K, T_base_cam=pose, rgb=rgb, wrist=moving, depth=depth, calibration=calib)
            gripper_cmd = None
            if o["gripper_cmd"]:
                acts = g["actions"]
                if isinstance(acts, h5py.Dataset) and acts.ndim == 2 and acts.shape[1] >= 1:
                    gripper_cmd = gripper_action_openness(np.asarray(acts[:, -1]), eid, f"{gname}/actions[:, -1]")
            success = ep_meta.get("success")
            if success is None and "success" in g:
                success = bool(np.asarray(g["success"])[-1])
        kwargs = env_info.get("env_kwargs") or {}
        fps = o["fps"] or float((kwargs.get("sim_config") or {}).get("control_freq") or DEFAULT_FPS)
        language, lang_src = self._language(env_id)
        reset = ep_meta.get("reset_kwargs") or {}
        meta = {
            "format": "maniskill3-h5",
            "file": path,
            "trajectory": f"traj_{ep_meta['episode_id']}",
            "env_id": env_id,
            "control_mode": ep_meta.get("control_mode") or kwargs.get("control_mode"),
            "obs_mode": kwargs.get("obs_mode"),
            "sim_backend": kwargs.get("sim_backend"),
            "episode_seed": ep_meta.get("episode_seed", reset.get("seed")),
            "reset_kwargs": reset,
            "elapsed_steps": ep_meta.get("elapsed_steps"),
            "source_type": source_type,
            "fps": fps,
            "frame": "ManiSkill world",
            "alignment": "obs[t] with actions[t]; the last of T+1 observations dropped",
            "gripper": f"clip((qpos[-2] + qpos[-1]) / {o['gripper_max']:g} m)",
            "language_source": lang_src,
            "warnings": warns,
        }
        return Episode(
            source="maniskill",
            source_id=f"{Path(path).stem}/traj_{ep_meta['episode_id']}",
            ee_pose=ee,
            gripper=gripper,
            gripper_cmd=gripper_cmd,
            timestamps=np.arange(T) / fps,
            cameras=cams,
            language=language,
            task=env_id,
            robot=str(kwargs.get("robot_uids", "panda")),
            success=None if success is None else bool(success),
            joints=qpos[:, :-2].astype(np.float64) if qpos.shape[1] > 2 else None,
            metadata=meta,
        )


# ----------------------------------------------------------------------------------------- helpers
def _read_json(h5: Path) -> dict:
    js = h5.with_suffix(".json")
    if not js.is_file():
        raise E2DataError(f"{h5}: expected its episode list {js.name} beside it (ManiSkill RecordEpisode writes both)")
    try:
        meta = json.loads(js.read_text())
    except json.JSONDecodeError as exc:
        raise E2DataError(f"{js}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("episodes"), list):
        raise E2DataError(f"{js}: expected a JSON object with an 'episodes' list (ManiSkill trajectory metadata)")
    return meta


def _num_actions(g, eid: str, gname: str) -> int:
    import h5py

    if "actions" not in g:
        raise EpisodeError(eid, f"{gname}/actions", "the T actions of the trajectory")
    a = g["actions"]
    if isinstance(a, h5py.Group):  # dict action spaces: every leaf has T rows
        leaves = []
        a.visititems(lambda n, o: leaves.append(o) if isinstance(o, h5py.Dataset) else None)
        if not leaves:
            raise EpisodeError(eid, f"{gname}/actions", "at least one action array")
        T = leaves[0].shape[0]
    else:
        T = a.shape[0]
    if T < 1:
        raise EpisodeError(eid, f"{gname}/actions", "at least one action")
    return int(T)


def _first_present(group, names):
    for n in names:
        if n in group:
            return n
    return None


def _read_K(obs, name: str, need: int, T: int, eid: str, gname: str) -> np.ndarray:
    if name not in obs:
        raise EpisodeError(eid, f"{gname}/obs/{name}", "the camera intrinsics (T+1, 3, 3)")
    K = np.asarray(obs[name], dtype=np.float64)
    if K.shape == (3, 3):
        return K
    if K.shape != (need, 3, 3):
        raise EpisodeError(eid, f"{gname}/obs/{name}", f"(T+1 = {need}, 3, 3), got {K.shape}")
    return K[:T]
