"""Meta-world 3.x source: run the scripted expert policies in MuJoCo and record what the store needs.

Conventions translated here (from Meta-world 3.x's source; ``sim.metaworld`` owns them):
* MuJoCo cameras look along -z with y up: ``T_world_cam`` = ``[cam_xmat | cam_xpos] @ diag(1,-1,-1,1)``
  (OpenCV axes), read after every step (tracking cameras move).
* K from ``cam_fovy`` (vertical, degrees) at the render size; images come from ``mujoco.Renderer``,
  row 0 = top, which agrees with that K and pose (tests project ``tcp_center`` onto the gripper).
* ``upright`` (default on): the cameras MuJoCo renders upside down (``corner``, ``corner2``, ...) are
  rotated 180 degrees about the optical axis with K and pose adjusted exactly (``sim.metaworld``); the
  store records it per camera (calibration ``upright``) and per episode (metadata ``upright``).
* End-effector: position ``tcp_center`` (between the fingertips), orientation of the ``hand`` body.
* Gripper openness measured = obs[3] (finger distance / 0.1, clipped to [0,1]); commanded from the grip
  effort a[3] in [-1 open, +1 close]: openness = (1 - a[3]) / 2 (``sim.metaworld.openness_from_effort``).
* The world frame is the base frame (MuJoCo world); timestamps = step * env.dt (s).
* Robot masks (``robot_mask``): each camera's mask from ``MetaworldSim(robot_mask=True)``, rendered in the
  same state as its frame and turned with it (``sim.metaworld``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Iterator

import numpy as np

from ..episode import Camera, Episode
from ..errors import E2DataError
from ..geometry import UPRIGHT_NOTE
from ..sim.metaworld import (
    DEFAULT_CAMERAS,
    INSTRUCTIONS,
    TRACKING_CAMERAS,
    MetaworldSim,
    check_tasks,
    instruction,
    openness_from_effort,
)
from .base import Converter, Item
from .metaworld_options import MetaworldOptions

# Camera names of Meta-world 3.x scenes (xyz_base.xml); always addressed by name, never by id.
CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")

__all__ = ["MetaworldConverter", "DEFAULT_CAMERAS", "TRACKING_CAMERAS", "INSTRUCTIONS"]


class MetaworldConverter(Converter):
    """Generate ``episodes`` expert demonstrations per task (options: ``MetaworldOptions``)."""

    name = "metaworld"

    def __init__(self, **options):
        o = MetaworldOptions.of(options)
        tasks, cameras = list(o.tasks), list(o.cameras)
        check_tasks(tasks)
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown or not cameras:
            raise E2DataError(f"unknown Meta-world camera {(unknown or [''])[0]!r}; cameras: {', '.join(CAMERAS)}")
        from ..selection import parse_range

        rng = parse_range(str(o.episodes), flag="episodes")
        start, stop = rng.start or 0, rng.stop
        if stop is None or stop <= start or start < 0:
            raise E2DataError(f"episodes {o.episodes!r}: expected a count N or a finite range a:b with a < b")
        if o.size < 16 or o.max_steps < 2:
            raise E2DataError("--size must be >= 16 and --max-steps >= 2")
        self.indices = range(start, stop)
        super().__init__(
            tasks=tasks,
            episodes=f"{start}:{stop}",
            cameras=cameras,
            size=int(o.size),
            seed=int(o.seed),
            max_steps=int(o.max_steps),
            steps_after_success=int(o.steps_after_success),
            upright=bool(o.upright),
            **({"robot_mask": True} if o.robot_mask else {}),  # only when asked: run keys stay as they were
        )
        self._env = None

    def input_description(self) -> str:
        return "metaworld"

    def run_options(self) -> dict:
        # Episode i of a task is the same whatever range is asked for, so the range is not part of the run:
        # `--count 20` after `--count 10` adds episodes 10..19 and skips the rest.
        return {k: v for k, v in self.options.items() if k not in ("episodes", "tasks")}

    def items(self) -> list[Item]:
        # The ordinal is stable whatever tasks and range are asked for (task in the sorted task list,
        # then episode index), so stores grown over several runs list episodes in the same order.
        from ..sim.metaworld import known_tasks

        rank = {t: i for i, t in enumerate(known_tasks())}
        return [
            Item(key=f"{t}/{i:05d}", ordinal=rank[t] * 1_000_000 + i, payload=(t, i))
            for t in self.options["tasks"]
            for i in self.indices
        ]

    # ------------------------------------------------------------------ simulation
    def _make_env(self, task: str) -> MetaworldSim:
        o = self.options
        return MetaworldSim(
            task,
            cameras=o["cameras"],
            size=o["size"],
            seed=o["seed"],
            upright=o["upright"],
            robot_mask=o.get("robot_mask", False),
        )

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        current = None
        for item in items:
            task, idx = item.payload
            try:
                if current is None or current[0] != task:
                    self._close_env()
                    current = (task, self._make_env(task))
                    self._env = current
                yield item, self._rollout(task, idx, current[1])
            except E2DataError:
                raise  # bad options: stop the whole run
            except Exception as exc:
                yield item, exc

    def _rollout(self, task, idx, sim: MetaworldSim) -> Episode:
        o = self.options
        obs = sim.reset(idx)
        policy = sim.expert()
        ids = sim.camera_ids
        frames = {c: [] for c in ids}
        poses = {c: [] for c in ids}
        masks = {c: [] for c in ids} if o.get("robot_mask") else None
        ee, grip, grip_cmd = [], [], []
        success, first_success, steps = False, None, 0

        def record(obs):
            ob = sim.observe(obs)
            for c in ids:
                frames[c].append(ob.rgb[c])
                poses[c].append(ob.T_base_cam[c])
                if masks is not None:
                    masks[c].append(ob.robot_mask[c])
            ee.append(ob.ee_pose)
            grip.append(ob.gripper)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            while True:
                record(obs)
                a = np.clip(policy.get_action(obs), -1.0, 1.0)
                grip_cmd.append(openness_from_effort(a[3]))
                steps += 1
                if steps >= o["max_steps"] or (
                    first_success is not None and steps - first_success >= o["steps_after_success"]
                ):
                    break
                obs, info = sim.step(a)
                if info.get("success") and first_success is None:
                    first_success, success = steps, True
        T = len(ee)
        provenance = {"K": "cam_fovy", "pose": "simulator cam_xpos/cam_xmat"}
        cams = {
            c: Camera(
                K=sim.K[c],
                T_base_cam=np.stack(poses[c]),
                rgb=np.stack(frames[c]),
                robot_mask=None if masks is None else np.stack(masks[c]),
                wrist=c in TRACKING_CAMERAS,
                calibration={**provenance, "upright": UPRIGHT_NOTE} if c in sim.turned else dict(provenance),
            )
            for c in ids
        }
        upright = {"upright": list(sim.turned)} if sim.turned else {}
        return Episode(
            source="metaworld",
            source_id=f"{task}/{idx:05d}",
            ee_pose=np.stack(ee),
            gripper=np.array(grip),
            gripper_cmd=np.array(grip_cmd),
            timestamps=np.arange(T) * sim.dt,
            cameras=cams,
            language=[instruction(task)],
            task=task,
            robot="sawyer",
            success=success,
            metadata={
                "seed": sim.episode_seed(idx),
                "task_variation": sim.variation(idx),
                "mt1_seed": o["seed"],
                "first_success_step": first_success,
                "fps": 1.0 / sim.dt,
                **upright,
            },
        )

    def _close_env(self):
        if self._env is not None:
            self._env[1].close()
            self._env = None

    def close(self) -> None:
        self._close_env()
