"""robosuite source: replay robosuite / robomimic demonstration files in the simulator, or generate scripted
demonstrations for any robosuite arm, recording what the store needs.

Both go through the robosuite replay core (``e2data.sim.robosuite``, whose docstring states the camera,
image, pose, end-effector and gripper conventions) and the action maps of ``e2data.sim.robosuite_control``.

Replay (``--input``), per demo: build the environment the file names (``robosuite_files``) with the installed
robosuite, rebuild it from the demo's own model XML (``robosuite_env.load_model``; a model the installed
MuJoCo or robosuite cannot take is one line naming the version and the element), then for each step j set
the recorded ``states[j]`` and record the observation (step j = the state before ``actions[j]``), then step
``actions[j]`` from it and compare the result with ``states[j+1]``: the one-step replay error (max |qpos|,
max |qvel|) says how exactly the installed simulator and controller reproduce the recording. Success is the
environment's own check after the last action. Commands: the OSC_POSE goal of ``actions[j]`` from the
measured pose with the file's controller config, gripper (1 - a[-1]) / 2. Metadata ``replay: env``.
Where the installed robosuite cannot take the file (``robosuite_env.CannotBind``: no such environment or
robot, or element names it cannot bind) or the file is from robosuite 0.x, the demo replays from its own
model instead (``robosuite_model``, metadata ``replay: model``), automatically.

Generation (``--generate``, ``robosuite_generate``): seeded scripted experts for Lift and PickPlaceCan.
Timestamps: step * control period.

Robot masks (``robot_mask``, all three paths): each camera's mask rendered by the replay core in the same
instant as its frame (``SceneRecorder(robot_mask=True)``), at the render size, upright like the frame.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator

import numpy as np

from .. import geometry
from ..episode import Episode
from ..errors import E2DataError, EpisodeError
from ..sim.robosuite_control import gripper_cmd_openness
from .base import Converter, Item
from .robosuite_files import DemoFile, list_files, model_xml, read_demo_file
from .robosuite_hdf5 import demo_items, read_dataset
from .robosuite_options import RobosuiteOptions


class RobosuiteConverter(Converter):
    """Options: ``RobosuiteOptions`` (a replay keeps input, cameras, size and instruction; ``generate`` the
    generator's). ``step_hook(env, key, t)`` (API only) is called after step t of an episode is recorded."""

    name = "robosuite"

    def __init__(self, step_hook=None, **options):
        o = RobosuiteOptions.of(options)
        cameras = list(o.cameras)
        if not cameras:
            raise E2DataError("--cameras: name at least one camera (e.g. agentview,robot0_eye_in_hand)")
        if int(o.size) < 16:
            raise E2DataError("--size must be >= 16")
        self.step_hook = step_hook
        self._env = None  # replay: (env key, env, context); generation: the RobosuiteSim
        self.stats = {
            "demos": 0,
            "steps": 0,
            "seconds": 0.0,
            "errors": 0,
            "max_state_error": 0.0,
            "failed": [],
            "succeeded": 0,
            "per_demo": [],
        }
        common = dict(cameras=cameras, size=int(o.size), instruction=o.instruction)
        if o.robot_mask:  # only when asked: a run without masks keeps the run key and identities it had before
            common["robot_mask"] = True
        if o.generate:
            from ..sim.robosuite_sim import check
            from .robosuite_generate import parse_episodes

            if o.input:
                raise E2DataError("--input and --generate are exclusive: replay files or generate episodes")
            check(o.task, o.robot)
            self.indices = parse_episodes(o.episodes)
            super().__init__(
                generate=True,
                robot=o.robot,
                task=o.task,
                episodes=f"{self.indices.start}:{self.indices.stop}",
                randomize_camera=bool(o.randomize_camera),
                # only when asked: a run from robosuite's own start keeps the run key and identities it had before
                **({"randomize_start": float(o.randomize_start)} if o.randomize_start else {}),
                seed=int(o.seed),
                max_steps=o.max_steps,
                steps_after_success=int(o.steps_after_success),
                control_freq=float(o.control_freq),
                **common,
            )
            self._files = []
        else:
            if not o.input:
                raise E2DataError(
                    "--input is required (a robosuite/robomimic demo.hdf5 or a folder of them), or --generate"
                )
            super().__init__(input=str(o.input), generate=False, **common)
            self._files = list_files(o.input)

    # ------------------------------------------------------------------ listing
    def input_description(self) -> str:
        if self.options["generate"]:
            return f"robosuite-generate:{self.options['task']}:{self.options['robot']}"
        return ";".join(str(p.resolve()) for p in self._files)

    def run_options(self) -> dict:
        # generated episode i is the same whatever range is asked for: the range is not part of the run
        return {k: v for k, v in self.options.items() if k not in ("input", "episodes")}

    def items(self) -> list[Item]:
        if self.options["generate"]:
            from .robosuite_generate import items

            return items(self.options["task"], self.options["robot"], self.indices)
        return demo_items(self._files, lambda path: f"{path.parent.name}/{path.stem}")

    # ------------------------------------------------------------------ conversion
    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        demo_file = None
        for item in items:
            t0 = time.perf_counter()
            try:
                if self.options["generate"]:
                    from .robosuite_generate import generate_episode

                    ep = generate_episode(self._sim(), item, self.options, self.step_hook)
                else:
                    path, demo = item.payload
                    if demo_file is None or str(demo_file.path) != path:
                        from pathlib import Path

                        demo_file = read_demo_file(Path(path))
                    ep = self._replay(item, demo_file, demo)
            except E2DataError as exc:
                if not isinstance(exc, EpisodeError):
                    raise  # bad options or input: stop the run with one line
                self.stats["errors"] += 1
                yield item, exc
            except Exception as exc:
                self.stats["errors"] += 1
                yield item, exc
            else:
                self.stats["steps"] += len(ep)
                self.stats["succeeded"] += bool(ep.success)
                if ep.success is False:
                    self.stats["failed"].append(item.key)
                yield item, ep
            finally:
                self.stats["demos"] += 1
                self.stats["seconds"] += time.perf_counter() - t0

    def _sim(self):
        from ..sim.robosuite_env import CameraRandomization
        from ..sim.robosuite_sim import RobosuiteSim

        if self._env is None:
            o = self.options
            self._env = RobosuiteSim(
                o["task"],
                o["robot"],
                cameras=o["cameras"],
                size=o["size"],
                seed=o["seed"],
                randomize=CameraRandomization() if o["randomize_camera"] else None,
                control_freq=o["control_freq"],
                robot_mask=o.get("robot_mask", False),
                start_offset=o.get("randomize_start", 0.0),
            )
        return self._env

    def _env_for(self, demo_file: DemoFile):
        import json

        from ..sim.robosuite_control import OscMap
        from ..sim.robosuite_env import make_env

        kwargs = demo_file.env_kwargs
        key = (demo_file.env_name, json.dumps(kwargs, sort_keys=True, default=str))
        if self._env is not None and self._env[0] == key:
            return self._env[1], self._env[2]
        self.close()
        extra = {k: v for k, v in kwargs.items() if k not in ("robots", "controller_configs", "control_freq")}
        env = make_env(
            demo_file.env_name,
            kwargs.get("robots", "Panda"),
            kwargs.get("controller_configs"),
            control_freq=demo_file.control_freq,
            **extra,
        )
        controller = env.robots[0].controller
        ctx = {
            "osc": OscMap.from_limits(
                controller.input_max, controller.input_min, controller.output_max, controller.output_min
            ),
            "controller": type(controller).__name__,
            "dt": float(env.control_timestep),
        }
        self._env = (key, env, ctx)
        return env, ctx

    def _replay(self, item: Item, demo_file: DemoFile, demo: str) -> Episode:
        import h5py

        from ..sim.robosuite import (
            BASE_BODY,
            GRIP_SITE,
            SceneRecorder,
            camera_names,
            hide_camera_observables,
            set_state,
            state_error,
        )
        from ..sim.robosuite_env import CannotBind, fingers_of, installed_version, instruction, load_model

        if demo_file.env_refused:
            return self._replay_own_model(item, demo_file, demo)
        eid = f"robosuite:{item.key}"
        with h5py.File(demo_file.path, "r") as f:
            g = f["data"][demo]
            states = read_dataset(g, "states", eid, 2)
            actions = read_dataset(g, "actions", eid, 2)
            xml, xml_source = model_xml(demo_file, g, eid)
        if len(states) != len(actions):
            raise EpisodeError(eid, "states", f"one state per action ({len(actions)}), got {len(states)}")
        try:
            env, ctx = self._env_for(demo_file)
            moved = load_model(env, xml)
        except CannotBind as exc:  # the installed task cannot take it: replay the file's own model
            self.close()
            demo_file.env_refused = str(exc)
            return self._replay_own_model(item, demo_file, demo)
        except E2DataError as exc:
            if self._env is None:
                raise  # the environment could not be made: a problem of the whole file
            self.close()  # the environment may be half rebuilt: make a fresh one for the next demo
            raise EpisodeError(
                eid,
                "model_file",
                f"a model that the installed robosuite {installed_version()} loads "
                f"(file from {demo_file.describe_version()}): {exc}",
            ) from None
        o, sim = self.options, env.sim
        nq, nv = sim.model.nq, sim.model.nv
        if states.shape[1] != 1 + nq + nv:
            raise EpisodeError(
                eid,
                "states",
                f"flattened MuJoCo states of length 1+nq+nv = {1 + nq + nv} for this model, got {states.shape[1]}",
            )
        if actions.shape[1] != env.action_dim:
            raise EpisodeError(
                eid,
                "actions",
                f"{env.action_dim} numbers per action for {demo_file.env_name} with "
                f"{ctx['controller']}, got {actions.shape[1]}",
            )
        missing = [c for c in o["cameras"] if c not in camera_names(sim)]
        if missing:
            raise E2DataError(
                f"--cameras {missing[0]!r}: unknown camera; this scene has {', '.join(camera_names(sim))}"
            )
        hide_camera_observables(env, o["cameras"])
        recorder = SceneRecorder(
            env, o["cameras"], o["size"], fingers=fingers_of(env), robot_mask=o.get("robot_mask", False)
        )
        set_state(sim, states[0])
        recorder.sync()
        T_base_world = geometry.inv(recorder.T_world_base())
        rec, osc = recorder.recording, ctx["osc"]
        ee_cmd_world, grip_cmd = [], []
        err_q, err_v, err_step = 0.0, 0.0, None
        for j, a in enumerate(actions):
            set_state(sim, states[j])
            recorder.record()
            if self.step_hook is not None:
                self.step_hook(env, item.key, j)
            ee_cmd_world.append(osc.commanded_pose(rec.ee_world[-1], a))
            grip_cmd.append(gripper_cmd_openness(a))
            env.step(a)
            if j + 1 < len(states):
                dq, dv = state_error(sim, states[j + 1])
                if dq > err_q:
                    err_q, err_step = dq, j
                err_v = max(err_v, dv)
        success = bool(env._check_success())
        self.stats["max_state_error"] = max(self.stats["max_state_error"], err_q)
        self.stats["per_demo"].append((item.key, err_q))
        T = len(rec)
        language = o["instruction"] or demo_file.language or instruction(demo_file.env_name)
        return Episode(
            source="robosuite",
            source_id=item.key,
            ee_pose=T_base_world @ np.stack(rec.ee_world),
            gripper=np.array(rec.gripper),
            gripper_cmd=np.array(grip_cmd),
            ee_pose_cmd=T_base_world @ np.stack(ee_cmd_world),
            timestamps=np.arange(T) * ctx["dt"],
            cameras=recorder.episode_cameras(T_base_world),
            language=[language],
            task=demo_file.env_name,
            robot=env.robots[0].name.lower(),
            success=success,
            joints=np.stack(rec.joints),
            metadata={
                "mode": "replay",
                "replay": "env",
                "file": demo_file.path.name,
                "demo": demo,
                "layout": demo_file.layout,
                "file_robosuite_version": demo_file.version,
                "robosuite_version": installed_version(),
                "model_file": xml_source,
                "assets_moved": moved,
                "max_qpos_error": err_q,
                "max_qpos_error_step": err_step,
                "max_qvel_error": err_v,
                "state_error": "one-step: actions[j] stepped from states[j] vs states[j+1]",
                "fps": 1.0 / ctx["dt"],
                "base_frame": BASE_BODY,
                "T_world_base": geometry.inv(T_base_world).tolist(),
                "ee_frame": GRIP_SITE,
                "controller": ctx["controller"],
                "osc": osc.as_dict(),
                "gripper_joints": list(recorder.fingers.names),
                "success_source": "env._check_success() after the last action",
            },
        )

    def _replay_own_model(self, item: Item, demo_file: DemoFile, demo: str) -> Episode:
        from .robosuite_model import replay_model

        ep = replay_model(item, demo_file, demo, self.options, demo_file.env_refused)
        err = ep.metadata["max_qpos_error"]
        self.stats["max_state_error"] = max(self.stats["max_state_error"], err)
        self.stats["per_demo"].append((item.key, err))
        return ep

    # ------------------------------------------------------------------ report and teardown
    def summary(self) -> str:
        s = self.stats
        if not s["demos"]:
            return ""
        sec = max(s["seconds"], 1e-9)
        mode = "generate" if self.options["generate"] else "replay"
        parts = [
            f"robosuite ({mode}): {s['demos']} episodes in {s['seconds']:.1f} s ({s['steps'] / sec:.1f} steps/s with "
            f"{len(self.options['cameras'])} camera(s) at {self.options['size']} px)",
            f"{s['succeeded']} successful",
        ]
        if s["failed"]:
            parts.append(f"{len(s['failed'])} not successful (stored with success=false): " + ", ".join(s["failed"]))
        unknown = s["demos"] - s["errors"] - s["succeeded"] - len(s["failed"])
        if unknown:
            parts.append(f"{unknown} with no recorded success (stored with success=null)")
        if s["per_demo"]:
            parts.append("one-step replay qpos error " + ", ".join(f"{k} {e:.2g}" for k, e in s["per_demo"]))
        if s["errors"]:
            parts.append(f"{s['errors']} could not be converted (listed above)")
        return "; ".join(parts)

    def close(self) -> None:
        if self._env is not None:
            env = self._env[1] if isinstance(self._env, tuple) else self._env
            try:
                env.close()
            except Exception:
                pass
            self._env = None
