"""Meta-world 3.x source: run the scripted expert policies in MuJoCo and record what the store needs.

Conventions translated here (facts: shared/reference/sources.md, section Meta-World):
* MuJoCo cameras look along -z with y up: ``T_world_cam`` = ``[cam_xmat | cam_xpos] @ diag(1,-1,-1,1)``
  (OpenCV axes), read after every step (tracking cameras move).
* K from ``cam_fovy`` (vertical, degrees) at the render size; images come from ``mujoco.Renderer``,
  row 0 = top, which agrees with that K and pose (tests project ``tcp_center`` onto the gripper).
* End-effector: position ``tcp_center`` (between the fingertips), orientation of the ``hand`` body.
* Gripper openness measured = obs[3] (finger distance / 0.1, clipped to [0,1]); commanded from the grip
  effort a[3] in [-1 open, +1 close]: openness = (1 - a[3]) / 2.
* The world frame is the base frame (MuJoCo world); timestamps = step * env.dt (s).
"""

from __future__ import annotations

import os
import warnings
from typing import Iterable, Iterator

import numpy as np

from .. import geometry as G
from ..episode import Camera, Episode
from ..errors import E2DataError
from .base import Converter, Item

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

DEFAULT_CAMERAS = ("corner", "corner2", "gripperPOV")
TRACKING_CAMERAS = {"gripperPOV", "behindGripper"}  # attached to the hand: wrist cameras

INSTRUCTIONS = {
    "assembly-v3": "put the ring on the peg", "basketball-v3": "put the ball into the basket",
    "bin-picking-v3": "move the block from one bin to the other", "box-close-v3": "put the lid on the box",
    "button-press-topdown-v3": "press the button from the top", "button-press-topdown-wall-v3": "press the button from the top behind the wall",
    "button-press-v3": "press the button", "button-press-wall-v3": "press the button behind the wall",
    "coffee-button-v3": "press the button on the coffee machine", "coffee-pull-v3": "pull the mug away from the coffee machine",
    "coffee-push-v3": "push the mug under the coffee machine", "dial-turn-v3": "turn the dial",
    "disassemble-v3": "take the ring off the peg", "door-close-v3": "close the door", "door-lock-v3": "lock the door",
    "door-open-v3": "open the door", "door-unlock-v3": "unlock the door", "drawer-close-v3": "close the drawer",
    "drawer-open-v3": "open the drawer", "faucet-close-v3": "turn the faucet off", "faucet-open-v3": "turn the faucet on",
    "hammer-v3": "hammer the nail into the wall", "hand-insert-v3": "move the block into the hole",
    "handle-press-side-v3": "press the handle down from the side", "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle up from the side", "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up", "peg-insert-side-v3": "insert the peg into the hole from the side",
    "peg-unplug-side-v3": "unplug the peg from the side", "pick-out-of-hole-v3": "pick the block out of the hole",
    "pick-place-v3": "pick up the block and place it at the goal", "pick-place-wall-v3": "pick up the block and place it behind the wall",
    "plate-slide-back-side-v3": "slide the plate back into the cabinet from the side", "plate-slide-back-v3": "slide the plate back into the cabinet",
    "plate-slide-side-v3": "slide the plate into the cabinet from the side", "plate-slide-v3": "slide the plate into the cabinet",
    "push-back-v3": "push the block back to the goal", "push-v3": "push the block to the goal",
    "push-wall-v3": "push the block past the wall to the goal", "reach-v3": "reach the goal position",
    "reach-wall-v3": "reach the goal position behind the wall", "shelf-place-v3": "place the block on the shelf",
    "soccer-v3": "kick the ball into the goal", "stick-pull-v3": "pull the box with the stick",
    "stick-push-v3": "push the box with the stick", "sweep-into-v3": "sweep the block into the hole",
    "sweep-v3": "sweep the block off the table", "window-close-v3": "close the window", "window-open-v3": "open the window",
}


class MetaworldConverter(Converter):
    """Generate ``episodes`` expert demonstrations per task.

    Options: tasks (list of names), episodes (per task), cameras, size (px, square), seed, max_steps,
    steps_after_success (keep recording this many steps after the first success).
    """

    name = "metaworld"

    def __init__(self, tasks=("pick-place-v3",), episodes: int | str = 10, cameras=DEFAULT_CAMERAS, size: int = 224,
                 seed: int = 0, max_steps: int = 500, steps_after_success: int = 16, **kw):
        from metaworld.policies import ENV_POLICY_MAP

        tasks, cameras = list(tasks), list(cameras)
        unknown = [t for t in tasks if t not in ENV_POLICY_MAP]
        if unknown:
            raise E2DataError(f"unknown Meta-world task {unknown[0]!r}; known tasks: {', '.join(sorted(ENV_POLICY_MAP))}")
        from ..pipeline import parse_range

        rng = parse_range(str(episodes))
        start, stop = rng.start or 0, rng.stop
        if stop is None or stop <= start or start < 0:
            raise E2DataError(f"--episodes {episodes!r}: expected a count N or a finite range a:b with a < b")
        if size < 16 or max_steps < 2:
            raise E2DataError("--size must be >= 16 and --max-steps >= 2")
        self.indices = range(start, stop)
        super().__init__(tasks=tasks, episodes=f"{start}:{stop}", cameras=cameras, size=int(size), seed=int(seed),
                         max_steps=int(max_steps), steps_after_success=int(steps_after_success))
        self._env = None

    def input_description(self) -> str:
        return "metaworld"

    def run_options(self) -> dict:
        # Episode i of a task is the same whatever range is asked for, so the range is not part of the run:
        # `--episodes 20` after `--episodes 10` adds episodes 10..19 and skips the rest.
        return {k: v for k, v in self.options.items() if k not in ("episodes", "tasks")}

    def items(self) -> list[Item]:
        o = self.options
        out = []
        for t in o["tasks"]:
            for i in self.indices:
                out.append(Item(key=f"{t}/{i:05d}", ordinal=len(out), payload=(t, i)))
        return out

    # ------------------------------------------------------------------ simulation
    def _make_env(self, task: str):
        import metaworld
        import mujoco

        mt1 = metaworld.MT1(task, seed=self.options["seed"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = mt1.train_classes[task]()
        model = env.model
        ids = {}
        for cam in self.options["cameras"]:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
            if cid < 0:
                names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
                raise E2DataError(f"unknown Meta-world camera {cam!r}; cameras: {', '.join(names)}")
            ids[cam] = cid
        s = self.options["size"]
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, s)
        model.vis.global_.offheight = max(model.vis.global_.offheight, s)
        renderer = mujoco.Renderer(model, height=s, width=s)
        return mt1, env, ids, renderer

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        current = None
        for item in items:
            task, idx = item.payload
            try:
                if current is None or current[0] != task:
                    self._close_env()
                    current = (task,) + self._make_env(task)
                    self._env = current
                yield item, self._rollout(task, idx, *current[1:])
            except E2DataError:
                raise  # bad options: stop the whole run
            except Exception as exc:
                yield item, exc

    def _rollout(self, task, idx, mt1, env, ids, renderer) -> Episode:
        from metaworld.policies import ENV_POLICY_MAP

        o = self.options
        s = o["size"]
        seed = o["seed"] * 100003 + idx
        env.set_task(mt1.train_tasks[idx % len(mt1.train_tasks)])
        obs, _ = env.reset(seed=seed)
        policy = ENV_POLICY_MAP[task]()
        model, data = env.model, env.data
        K = {c: G.K_from_fovy(float(model.cam_fovy[i]), s, s) for c, i in ids.items()}
        frames = {c: [] for c in ids}
        poses = {c: [] for c in ids}
        ee, grip, grip_cmd = [], [], []
        success, first_success, steps = False, None, 0

        def record(obs):
            for c, i in ids.items():
                renderer.update_scene(data, camera=i)
                frames[c].append(renderer.render().copy())
                poses[c].append(G.mujoco_cam_to_opencv(data.cam_xpos[i].copy(), data.cam_xmat[i].copy()))
            R = data.body("hand").xmat.reshape(3, 3).copy()
            ee.append(G.make_pose(R, np.array(env.tcp_center, dtype=np.float64)))
            grip.append(float(np.clip(obs[3], 0.0, 1.0)))

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            while True:
                record(obs)
                a = np.clip(policy.get_action(obs), -1.0, 1.0)
                grip_cmd.append(float(np.clip((1.0 - a[3]) / 2.0, 0.0, 1.0)))
                steps += 1
                if steps >= o["max_steps"] or (first_success is not None and steps - first_success >= o["steps_after_success"]):
                    break
                obs, _, _, _, info = env.step(a)
                if info.get("success") and first_success is None:
                    first_success, success = steps, True
        T = len(ee)
        cams = {c: Camera(K=K[c], T_base_cam=np.stack(poses[c]), rgb=np.stack(frames[c]), wrist=c in TRACKING_CAMERAS,
                          calibration={"K": "cam_fovy", "pose": "simulator cam_xpos/cam_xmat"}) for c in ids}
        return Episode(source="metaworld", source_id=f"{task}/{idx:05d}", ee_pose=np.stack(ee), gripper=np.array(grip),
                       gripper_cmd=np.array(grip_cmd), timestamps=np.arange(T) * float(env.dt), cameras=cams,
                       language=[INSTRUCTIONS.get(task, task.removesuffix("-v3").replace("-", " "))], task=task,
                       robot="sawyer", success=success,
                       metadata={"seed": seed, "task_variation": idx % len(mt1.train_tasks), "mt1_seed": o["seed"],
                                 "first_success_step": first_success, "fps": 1.0 / float(env.dt)})

    def _close_env(self):
        if self._env is not None:
            _, _, env, _, renderer = self._env
            try:
                renderer.close()
                env.close()
            except Exception:
                pass
            self._env = None

    def close(self) -> None:
        self._close_env()
