"""Closed-loop evaluation in Meta-world: observe, predict a target chunk, decode it to base-frame poses,
execute the first steps as Meta-world actions, repeat.

Decoding: ``targets.decode`` (the action space's decoder; for 'ours' the paper's D_r) maps the predicted
(H,10) chunk, the reference camera pose and the EE pose to future ``T_base_ee*`` poses and openness.
Execution of a future pose: ``sim.metaworld.action_towards`` (``a[:3] = (p* - p_now) / action_scale``
clipped to [-1, 1], with p_now the measured ``tcp_center``; ``a[3]`` the grip effort of the openness, the
inverse of how the converter stores the commanded openness).

Embodiment changes (the paper's group G): a base-frame change ``g_b = T_b'_b`` (``base_shift`` metres,
``base_rotate`` degrees, scipy 'xyz' extrinsic) and an EE-frame redefinition ``g_e = T_e_e'``
(``ee_rotate`` degrees). The policy sees ``g_b T_base_cam`` and ``g_b T_base_ee g_e``; its decoded poses
``T_b'_e'*`` are mapped back with ``g_b^-1 T g_e^-1`` before execution. The 'ours' decoder is
equivariant to both, so its success rate does not change; 'be' predicts absolute base-frame poses and
collapses under a base change, 'ee' under an EE rotation.

Robot masks: a checkpoint trained with ``--mask-robot arm|robot`` (its ``data.mask_robot``) is evaluated on
observations that carry each camera's live robot mask (the simulators' ``robot_mask=True``), filled by the
loader's own rule (``observation.fill_decoded``: at the scale ``observation.mask_fit`` gives the rendered size
under the checkpoint's ``mask_scale`` and ``reduced_decode``) with the checkpoint's colour, before the resize;
an observation without masks is refused in one line (``PolicyRunner.act``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from .. import geometry, targets
from ..errors import E2DataError
from .checkpoint import load_checkpoint, policy_from_checkpoint
from .dataset import DataConfig
from .observation import ROBOT_MASK_FILL, build_observation


@dataclass
class Embodiment:
    """A configuration change g = (T_b'_b, T_e_e'). Angles in degrees (scipy 'xyz'), shift in metres."""

    base_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rotate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ee_rotate: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def g_base(self) -> np.ndarray:
        return geometry.pose_from_pos_euler(np.array(self.base_shift, float), np.deg2rad(self.base_rotate), "xyz")

    @property
    def g_ee(self) -> np.ndarray:
        return geometry.pose_from_pos_euler(np.zeros(3), np.deg2rad(self.ee_rotate), "xyz")

    @property
    def identity(self) -> bool:
        return not any(self.base_shift) and not any(self.base_rotate) and not any(self.ee_rotate)

    def camera(self, T_base_cam: np.ndarray) -> np.ndarray:
        return self.g_base @ T_base_cam

    def ee(self, T_base_ee: np.ndarray) -> np.ndarray:
        return self.g_base @ T_base_ee @ self.g_ee

    def ee_back(self, T_newbase_newee: np.ndarray) -> np.ndarray:
        return geometry.inv(self.g_base) @ T_newbase_newee @ geometry.inv(self.g_ee)

    def describe(self) -> str:
        return (
            f"base shift {list(self.base_shift)} m, base rotate {list(self.base_rotate)} deg, "
            f"ee rotate {list(self.ee_rotate)} deg"
        )


class PolicyRunner:
    """A trained checkpoint as a controller: ``act(observation)`` -> future base-frame EE poses and
    openness. Diffusion noise comes from ``generator`` so that runs are reproducible."""

    def __init__(self, checkpoint, device: str = "cpu", cameras: list[str] | None = None):
        ck = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
        self.ck = ck
        self.data = DataConfig(**ck["data"])
        self.policy = policy_from_checkpoint(ck, device)
        self.cameras = list(cameras or self.data.cameras)
        self.camera_sizes = {k: tuple(v) for k, v in ck.get("camera_sizes", {}).items()}
        # the cameras the training images had turned upright (train.turned_cameras); older checkpoints: all
        self.turned_cameras = ck.get("turned_cameras")
        self.action_space = self.data.action_space
        self.mask_robot = self.data.mask_robot  # 'none', or the fill the images were trained with

    @property
    def needs_masks(self) -> bool:
        """Whether observations must carry robot masks (the simulator's ``robot_mask=True``)."""
        return self.mask_robot != "none"

    def act(self, obs, language: str, embodiment: Embodiment = Embodiment(), generator=None):
        """``obs``: ``e2data.sim.metaworld.Observation`` or ``sim.robosuite_sim.Observation`` (base frame; with
        ``needs_masks`` its ``robot_mask`` of every camera). Returns (H,4,4) T_base_ee* in the original
        base/EE frames, (H,) openness and the raw (H,10) prediction."""
        if self.needs_masks:
            masks = getattr(obs, "robot_mask", None) or {}
            missing = [c for c in self.cameras if masks.get(c) is None]
            if missing:
                raise E2DataError(
                    f"the policy was trained with --mask-robot {self.mask_robot}: this evaluation renders no robot "
                    f"mask of camera {missing[0]!r} (a simulator built with robot_mask=True does)"
                )
        o = policy_view(
            obs,
            self.cameras,
            embodiment,
            self.data.image_size,
            self.data.max_cameras,
            mask_mode=self.mask_robot,
            fill=self.data.mask_fill,
            mask_scale=self.data.mask_scale,
            reduced_decode=self.data.reduced_decode,
        )
        keys = ("images", "image_mask", "camera_mask", "K", "T_ref_cam", "T_ref_ee", "gripper")
        batch = default_collate([{**{k: o[k] for k in keys}, "language": language}])
        y = self.policy.predict(batch, generator)[0].cpu().numpy().astype(np.float64)
        fut, grip = decode_chunk(y, o, self.action_space, embodiment)
        return fut, grip, y


def policy_view(
    obs,
    cameras: list[str],
    embodiment: Embodiment,
    image_size: int,
    max_cameras: int,
    mask_mode: str = "none",
    fill=ROBOT_MASK_FILL,
    mask_scale: str = "decoded",
    reduced_decode: bool = True,
) -> dict:
    """What the policy sees of a simulator observation after the embodiment change (``build_observation``
    of the transformed camera and EE poses; camera 0 = reference); with ``mask_mode`` the robot's pixels of
    each camera (``obs.robot_mask``) filled with ``fill`` by the loader's rule (the run's ``mask_scale`` and
    ``reduced_decode``: ``observation.fill_decoded``)."""
    T_cams = [embodiment.camera(obs.T_base_cam[c]) for c in cameras]
    return build_observation(
        [obs.rgb[c] for c in cameras],
        [obs.K[c] for c in cameras],
        T_cams,
        embodiment.ee(obs.ee_pose),
        obs.gripper,
        image_size,
        max_cameras,
        robot_masks=[obs.robot_mask[c] for c in cameras] if mask_mode != "none" else None,
        mask_mode=mask_mode,
        fill=fill,
        mask_scale=mask_scale,
        reduced_decode=reduced_decode,
    )


def decode_chunk(y: np.ndarray, view: dict, action_space: str, embodiment: Embodiment) -> tuple[np.ndarray, np.ndarray]:
    """(H,10) prediction -> (H,4,4) future T_base_ee* in the simulator's own frames and (H,) openness.

    Decodes with the poses the policy saw (``view['T_base_ref']``, ``view['ee_pose']``, both after the
    embodiment change) and maps the result back to the original base and EE definitions."""
    poses, openness = targets.decode(y, view["T_base_ref"], view["ee_pose"], action_space)
    return embodiment.ee_back(poses), openness


@dataclass
class EpisodeResult:
    index: int
    success: bool
    steps: int
    first_success_step: int | None
    video: str | None = None


@dataclass
class EvalResult:
    task: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    seconds: float = 0.0
    embodiment: str = ""

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "success_rate": self.success_rate,
            "episodes": len(self.episodes),
            "successes": int(sum(e.success for e in self.episodes)),
            "seconds": round(self.seconds, 2),
            "embodiment": self.embodiment,
            "per_episode": [
                {
                    "index": e.index,
                    "success": e.success,
                    "steps": e.steps,
                    "first_success_step": e.first_success_step,
                    "video": e.video,
                }
                for e in self.episodes
            ],
        }


def _draw(frame_rgb: dict, obs, cams, future: np.ndarray | None, scale: int) -> np.ndarray:
    """Tile the cameras side by side; mark the planned future EE positions (green) and the EE (red)."""
    import cv2

    tiles = []
    for c in cams:
        img = np.ascontiguousarray(np.repeat(np.repeat(frame_rgb[c], scale, 0), scale, 1))
        pts = [(obs.ee_pose[:3, 3], (255, 0, 0))]
        if future is not None:
            pts += [(p, (0, 255, 0)) for p in future[:, :3, 3]]
        for p, col in pts:
            uv, z = geometry.project(obs.K[c], obs.T_base_cam[c], p)
            if z > 0 and np.all(np.isfinite(uv)):
                cv2.circle(
                    img,
                    (int(round((uv[0] + 0.5) * scale - 0.5)), int(round((uv[1] + 0.5) * scale - 0.5))),
                    max(1, scale),
                    col,
                    -1,
                )
        tiles.append(img)
    return np.concatenate(tiles, axis=1)


def run_episode(
    sim,
    actor,
    idx: int,
    language: str,
    *,
    max_steps: int,
    execute: int,
    embodiment: Embodiment,
    seed: int = 0,
    record: bool = False,
    stop_on_success: bool = True,
):
    """One closed-loop episode. ``actor.act(obs, language, embodiment, generator)`` -> (poses (H,4,4)
    base frame, openness (H,), raw prediction); its first ``execute`` poses are executed, then it is asked again.
    Returns (EpisodeResult, video frames or None)."""
    from ..sim.metaworld import action_towards

    obs_vec = sim.reset(idx)
    gen = torch.Generator().manual_seed(seed * 1_000_003 + idx)
    queue: list[tuple[np.ndarray, float]] = []
    frames = [] if record else None
    first, plan = None, None
    steps = 0
    scale = max(1, -(-192 // sim.size))  # videos at least 192 px high
    for steps in range(1, max_steps + 1):
        if not queue or record:  # rendering is the expensive part: only when the policy or the video needs it
            obs = sim.observe(obs_vec)
            ee_now = obs.ee_pose
        else:
            ee_now = sim.ee_pose()
        if not queue:
            fut, grip, _ = actor.act(obs, language, embodiment, gen)
            plan = fut
            queue = [(fut[k], float(grip[k])) for k in range(min(execute, len(fut)))]
        if record:
            frames.append(_draw(obs.rgb, obs, list(obs.rgb), plan, scale))
        target, g = queue.pop(0)
        obs_vec, info = sim.step(action_towards(target, g, ee_now, sim.action_scale))
        if info.get("success") and first is None:
            first = steps
            if stop_on_success:
                break
    return EpisodeResult(index=idx, success=first is not None, steps=steps, first_success_step=first), frames


def write_video(frames: list[np.ndarray], path: Path, fps: int = 20) -> str:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    frames = [f[: h - h % 2, : w - w % 2] for f in frames]
    imageio.mimwrite(str(path), frames, fps=fps, macro_block_size=1)
    return str(path)


def evaluate_metaworld(
    checkpoint,
    task: str,
    episodes: int = 20,
    *,
    seed: int = 1,
    start: int = 0,
    max_steps: int = 200,
    execute: int = 8,
    embodiment: Embodiment = Embodiment(),
    out: str | None = None,
    videos: int = 2,
    device: str = "cpu",
    size: int | None = None,
    cameras: list[str] | None = None,
    instruction: str | None = None,
    progress=None,
    runner: PolicyRunner | None = None,
) -> EvalResult:
    """Run ``episodes`` closed-loop episodes of ``task`` (episode idx = start..start+episodes-1 of the
    simulator seeded with ``seed``: seed 0 reproduces the default training variations, others are unseen).
    ``progress(advance, description, total=None)`` is called once before the first episode and after each."""
    from ..sim.metaworld import MetaworldSim
    from ..sim.metaworld import instruction as task_instruction

    runner = runner or PolicyRunner(checkpoint, device, cameras)
    if size is None:
        sizes = [runner.camera_sizes.get(c) for c in runner.cameras]
        size = int(sizes[0][0]) if sizes and sizes[0] else 224
    lang = instruction if instruction is not None else task_instruction(task)
    result = EvalResult(task=task, embodiment=embodiment.describe())
    t0 = time.time()
    if progress:
        progress(0, f"eval {task}", total=episodes)
    upright = runner.turned_cameras is None or bool(runner.turned_cameras)  # the training images' views
    with MetaworldSim(
        task, cameras=runner.cameras, size=size, seed=seed, upright=upright, robot_mask=runner.needs_masks
    ) as sim:
        for n in range(episodes):
            idx = start + n
            rec = out is not None and n < videos
            ep, frames = run_episode(
                sim,
                runner,
                idx,
                lang,
                max_steps=max_steps,
                execute=execute,
                embodiment=embodiment,
                seed=seed,
                record=rec,
            )
            if rec and frames:
                ep.video = write_video(frames, Path(out) / f"episode_{idx:04d}.mp4")
            result.episodes.append(ep)
            if progress:
                progress(1, f"eval {task}  success {result.success_rate:.0%}")
    result.seconds = time.time() - t0
    return result
