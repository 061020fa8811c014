"""LIBERO source: regenerate the released HDF5 demos in the real simulator and record what they lack.

LIBERO scenes are robosuite 1.4 environments: the replay records through the robosuite replay core
(``e2data.sim.robosuite``: cameras, poses, grip site, gripper; its docstring states the conventions) and
the action conventions of ``e2data.sim.robosuite_control``. Two modes:

``sim`` (default, needs the ``libero`` extra): per demo, seed the env (``env.seed(seed)`` fixes the fixture
placements a hard reset re-samples), reset, ``set_init_state(states[0])``, settle ``settle_steps`` steps of
``[0,0,0,0,0,0,-1]`` (gripper open), then replay the actions, skipping no-ops (OpenVLA's
``regenerate_libero_dataset.py`` rule: ``||a[:6]|| < 1e-4`` and the gripper command equal to the previous
*kept* action's). Step t of the episode is the observation before kept action t; one last step holds the
observation after the last action. The demo is kept only if the task reports success after the last action
(otherwise ``success=False``: the command drops it unless ``--keep-failures``). Replay fidelity: after
original action j the replayed ``qpos`` is compared with the recorded ``states[j+1]``; the maximum goes into
the metadata and ``max_state_error`` drops drifting demos.

``direct`` (no simulator, ``libero_direct``): the file's own ``obs/*``; cameras uncalibrated.

Robot masks (``robot_mask``, sim mode only): each camera's mask rendered by the replay core in the same
instant as its frame (``SceneRecorder(robot_mask=True)``); direct mode has no simulator to render them, so
asking for them there is an E2DataError.

Commands (OSC_POSE delta, robosuite 1.4): p* = p + s_p a[:3], R* = Exp(s_r a[3:6]) R with the env
controller's scales; gripper command a[6] in [-1 open, +1 close] -> openness (1 - a[6]) / 2. The last step
holds (p*, R* = p, R). Timestamps: step * control period (1/20 s). Files: ``libero_files``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .. import geometry
from ..episode import Episode
from ..errors import Dropped, E2DataError, EpisodeError
from ..sim.robosuite_control import OscMap, gripper_cmd_openness
from .base import Converter, Item
from .libero_direct import OBS_KEYS as DIRECT_OBS_KEYS
from .libero_direct import direct_episode
from .libero_files import FileInfo, list_demo_files, read_file_info, task_name_of
from .libero_options import LiberoOptions
from .robosuite_hdf5 import demo_items, read_dataset

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
MODES = ("sim", "direct")
SETTLE_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
NOOP_NORM = 1e-4


def is_noop(action: np.ndarray, prev_kept: np.ndarray | None, threshold: float = NOOP_NORM) -> bool:
    """OpenVLA's no-op rule: no movement (||a[:6]|| < threshold) and the gripper command unchanged from the
    previous *kept* action (any still action is a no-op when nothing was kept yet)."""
    a = np.asarray(action, dtype=np.float64)
    if np.linalg.norm(a[:6]) >= threshold:
        return False
    return prev_kept is None or float(a[-1]) == float(prev_kept[-1])


class LiberoConverter(Converter):
    """Options: ``LiberoOptions``. ``step_hook(env, key, t)`` (API only) is called after step t of a replay is
    recorded."""

    name = "libero"

    def __init__(self, step_hook=None, **options):
        o = LiberoOptions.of(options)
        if not o.input:
            raise E2DataError("--input is required: a LIBERO *_demo.hdf5 file or a folder of them")
        if o.mode not in MODES:
            raise E2DataError(f"--mode {o.mode!r}: expected one of {', '.join(MODES)}")
        if o.suite is not None and o.suite not in SUITES:
            raise E2DataError(f"--suite {o.suite!r}: expected one of {', '.join(SUITES)}")
        cameras = list(o.cameras)
        if not cameras:
            raise E2DataError("--cameras: name at least one camera (agentview, robot0_eye_in_hand)")
        if o.mode == "direct":
            unknown = [c for c in cameras if c not in DIRECT_OBS_KEYS]
            if unknown:
                raise E2DataError(f"--cameras {unknown[0]!r}: direct mode has only {', '.join(DIRECT_OBS_KEYS)}")
        if int(o.size) < 16 or int(o.settle_steps) < 0:
            raise E2DataError("--size must be >= 16 and --settle-steps >= 0")
        if o.max_state_error is not None and not o.max_state_error > 0:
            raise E2DataError("--max-state-error must be > 0")
        if o.robot_mask and o.mode == "direct":
            raise E2DataError(
                "--robot-mask needs the simulator (--mode sim): direct mode stores the files' own frames, "
                "which have no robot masks"
            )
        super().__init__(
            input=str(o.input),
            suite=o.suite,
            size=int(o.size),
            cameras=cameras,
            mode=o.mode,
            keep_noops=bool(o.keep_noops),
            keep_failures=bool(o.keep_failures),
            max_state_error=None if o.max_state_error is None else float(o.max_state_error),
            seed=int(o.seed),
            settle_steps=int(o.settle_steps),
            **({"robot_mask": True} if o.robot_mask else {}),  # only when asked: run keys stay as they were
        )
        self.step_hook = step_hook
        self._files = list_demo_files(o.input)
        self._env = None  # (file path, env, context)
        self.stats = {
            "demos": 0,
            "kept": 0,
            "failed_replay": [],
            "drifted": [],
            "errors": 0,
            "noops_removed": 0,
            "actions": 0,
            "steps": 0,
            "seconds": 0.0,
            "max_state_error": 0.0,
            "reset_seconds": 0.0,
            "replay_seconds": 0.0,
            "replayed_steps": 0,
        }

    def input_description(self) -> str:
        return ";".join(str(p.resolve()) for p in self._files)

    def run_options(self) -> dict:
        o = {k: v for k, v in self.options.items() if k != "input"}
        if o["mode"] == "direct":  # rendering options do not change a direct conversion
            for k in ("size", "seed", "settle_steps", "max_state_error", "keep_failures", "suite"):
                o.pop(k, None)
        return o

    def items(self) -> list[Item]:
        return demo_items(self._files, task_name_of, layout="LIBERO")

    # ------------------------------------------------------------------ sequential conversion
    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        info = None
        for item in items:
            path, demo = item.payload
            t0 = time.perf_counter()
            try:
                if info is None or str(info.path) != path:
                    info = read_file_info(Path(path))
                if self.options["mode"] == "sim":
                    ep = self._replay(item, info, demo)
                else:
                    ep = direct_episode(
                        item.key, info, demo, self.options["cameras"], self.options["keep_noops"], is_noop, self.stats
                    )
            except E2DataError as exc:
                if not isinstance(exc, EpisodeError):
                    raise  # bad options or input: stop the run with one line
                if not isinstance(exc, Dropped):
                    self.stats["errors"] += 1
                yield item, exc
            except Exception as exc:
                self.stats["errors"] += 1
                yield item, exc
            else:
                self.stats["kept"] += 1 if ep.success is not False else 0
                self.stats["steps"] += len(ep)
                yield item, ep
            finally:
                self.stats["demos"] += 1
                self.stats["seconds"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ simulator
    def _resolve_bddl(self, info: FileInfo) -> str:
        from libero.libero import benchmark, get_libero_path

        bd = benchmark.get_benchmark_dict()
        suites = [self.options["suite"]] if self.options["suite"] else list(SUITES)
        for s in suites:
            suite = bd[s]()
            for i in range(suite.n_tasks):
                t = suite.get_task(i)
                if t.name == info.task:
                    return os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
        if info.bddl_content:  # a task outside the released suites: use the file's own BDDL text
            from .libero_setup import _default_config_dir

            d = _default_config_dir() / "bddl"
            d.mkdir(parents=True, exist_ok=True)
            p = d / f"{info.task}.bddl"
            p.write_text(info.bddl_content)
            return str(p)
        where = f"suite {self.options['suite']}" if self.options["suite"] else "any LIBERO suite"
        raise E2DataError(
            f"{info.path}: task {info.task!r} (from the file name) is not in {where} and the file "
            "has no bddl_file_content attribute; pass the right --suite"
        )

    def _env_for(self, info: FileInfo):
        if self._env is not None and self._env[0] == str(info.path):
            return self._env[1], self._env[2]
        self._close_env()
        from .libero_setup import ensure_libero

        ensure_libero()
        bddl = self._resolve_bddl(info)
        from libero.libero.envs import OffScreenRenderEnv

        from ..sim.robosuite import camera_names

        o = self.options
        env = OffScreenRenderEnv(
            bddl_file_name=bddl,
            camera_heights=o["size"],
            camera_widths=o["size"],
            camera_names=list(o["cameras"]),
            ignore_done=True,
        )
        names = camera_names(env.env.sim)
        missing = [c for c in o["cameras"] if c not in names]
        if missing:
            env.close()
            raise E2DataError(f"--cameras {missing[0]!r}: unknown camera; this scene has {', '.join(names)}")
        ctrl = env.env.robots[0].controller
        osc = OscMap.from_limits(ctrl.input_max, ctrl.input_min, ctrl.output_max, ctrl.output_min)
        ctx = {"bddl": bddl, "osc": osc, "dt": float(env.env.control_timestep), "controller": type(ctrl).__name__}
        self._env = (str(info.path), env, ctx)
        return env, ctx

    def _replay(self, item: Item, info: FileInfo, demo: str) -> Episode:
        import h5py

        from ..sim.robosuite import BASE_BODY, GRIP_SITE, SceneRecorder, hide_camera_observables, state_error

        eid = f"libero:{item.key}"
        with h5py.File(info.path, "r") as f:
            g = f["data"][demo]
            actions = read_dataset(g, "actions", eid, 2, 7, layout="LIBERO")
            states = read_dataset(g, "states", eid, 2, layout="LIBERO")
        if len(states) != len(actions):
            raise EpisodeError(eid, "states", f"one state per action ({len(actions)}), got {len(states)}")
        env, ctx = self._env_for(info)
        o, scene = self.options, env.env
        nq, nv = scene.sim.model.nq, scene.sim.model.nv
        if states.shape[1] != 1 + nq + nv:
            raise EpisodeError(
                eid,
                "states",
                f"flattened MuJoCo states of length 1+nq+nv = {1 + nq + nv} for task "
                f"{info.task}, got {states.shape[1]}",
            )
        osc: OscMap = ctx["osc"]
        t_reset = time.perf_counter()
        env.seed(o["seed"])
        env.reset()  # a hard reset rebuilds the model and the observables: take sim and ids only after it
        hide_camera_observables(scene, o["cameras"])
        env.set_init_state(states[0])
        recorder = SceneRecorder(scene, o["cameras"], o["size"], robot_mask=o.get("robot_mask", False))
        for _ in range(o["settle_steps"]):
            env.step(SETTLE_ACTION)
        recorder.sync()
        T_base_world = geometry.inv(recorder.T_world_base())
        rec = recorder.recording
        ee_cmd_world, grip_cmd = [], []

        def record():
            recorder.record()
            if self.step_hook is not None:
                self.step_hook(env, item.key, len(rec) - 1)

        t_replay = time.perf_counter()
        self.stats["reset_seconds"] += t_replay - t_reset
        record()
        prev, kept, noops = None, [], 0
        err_q, err_v, err_step = 0.0, 0.0, None
        for j, a in enumerate(actions):
            if not o["keep_noops"] and is_noop(a, prev):
                noops += 1
                continue
            ee_cmd_world.append(osc.commanded_pose(rec.ee_world[-1], a))
            grip_cmd.append(gripper_cmd_openness(a))
            env.step(a)
            prev = a
            kept.append(j)
            if j + 1 < len(states):
                dq, dv = state_error(scene.sim, states[j + 1])
                if dq > err_q:
                    err_q, err_step = dq, len(kept)
                err_v = max(err_v, dv)
            record()
        if not kept:
            raise EpisodeError(eid, "actions", f"at least one action that is not a no-op (all {len(actions)} are)")
        success = bool(env.check_success())
        self.stats["replay_seconds"] += time.perf_counter() - t_replay
        self.stats["replayed_steps"] += len(kept)
        self.stats["noops_removed"] += noops
        self.stats["actions"] += len(actions)
        self.stats["max_state_error"] = max(self.stats["max_state_error"], err_q)
        threshold = o["max_state_error"]
        if threshold is not None and err_q > threshold:
            self.stats["drifted"].append(item.key)
            raise Dropped(
                eid,
                "states",
                f"replayed qpos within {threshold:g} of the recorded states (--max-state-error); "
                f"max deviation {err_q:.4g} at step {err_step}",
            )
        if not success:
            self.stats["failed_replay"].append(item.key)
            if not o["keep_failures"]:
                raise Dropped(
                    eid,
                    "success",
                    "the task done after the last replayed action (failed on replay; "
                    "--keep-failures keeps such demos, flagged success=false)",
                )
        # the last step holds: commanded = measured
        ee_cmd_world.append(rec.ee_world[-1])
        grip_cmd.append(grip_cmd[-1])
        T = len(rec)
        return Episode(
            source="libero",
            source_id=item.key,
            ee_pose=T_base_world @ np.stack(rec.ee_world),
            gripper=np.array(rec.gripper),
            gripper_cmd=np.array(grip_cmd),
            ee_pose_cmd=T_base_world @ np.stack(ee_cmd_world),
            timestamps=np.arange(T) * ctx["dt"],
            cameras=recorder.episode_cameras(T_base_world),
            language=[info.language],
            task=info.task,
            robot="panda",
            success=success,
            joints=np.stack(rec.joints),
            metadata={
                "mode": "sim",
                "file": info.path.name,
                "demo": demo,
                "seed": o["seed"],
                "settle_steps": o["settle_steps"],
                "replay_success": success,
                "actions": int(len(actions)),
                "noops_removed": noops,
                "kept_action_indices": kept,
                "max_qpos_error": err_q,
                "max_qpos_error_step": err_step,
                "max_qvel_error": err_v,
                "fps": 1.0 / ctx["dt"],
                "base_frame": BASE_BODY,
                "T_world_base": geometry.inv(T_base_world).tolist(),
                "ee_frame": GRIP_SITE,
                "controller": ctx["controller"],
                "osc": osc.as_dict(),
                "bddl": os.path.basename(ctx["bddl"]),
                "problem_info": info.problem_info,
                "last_step": "observation after the last action; its command holds the measured pose",
            },
        )

    # ------------------------------------------------------------------ teardown and report
    def summary(self) -> str:
        s = self.stats
        if not s["demos"]:
            return ""
        sec = max(s["seconds"], 1e-9)
        parts = [
            f"libero ({self.options['mode']}): {s['demos']} demos in {s['seconds']:.1f} s "
            f"({s['demos'] / sec:.2f} demos/s, {s['steps'] / sec:.1f} steps/s)"
        ]
        if self.options["mode"] == "sim":
            n = max(s["demos"], 1)
            parts[0] += (
                f" = {s['reset_seconds'] / n:.1f} s/demo to reset, set and settle + replay at "
                f"{s['replayed_steps'] / max(s['replay_seconds'], 1e-9):.1f} steps/s with "
                f"{len(self.options['cameras'])} camera(s) at {self.options['size']} px"
            )
            parts.append(f"{s['kept']} succeeded on replay")
            if s["failed_replay"]:
                verb = "kept, flagged success=False (--keep-failures)" if self.options["keep_failures"] else "dropped"
                parts.append(
                    f"{len(s['failed_replay'])} failed on replay (task not done after the last action), {verb}: "
                    + ", ".join(s["failed_replay"])
                )
            if s["drifted"]:
                parts.append(
                    f"{len(s['drifted'])} dropped for drift "
                    f"(replayed qpos off by > {self.options['max_state_error']:g}): " + ", ".join(s["drifted"])
                )
            parts.append(f"max replay qpos error {s['max_state_error']:.3g}")
        if s["errors"]:
            parts.append(f"{s['errors']} could not be converted (listed above)")
        verb = "kept (--keep-noops)" if self.options["keep_noops"] else "removed"
        parts.append(f"{s['noops_removed']} of {s['actions']} actions were no-ops, {verb}")
        return "; ".join(parts)

    def _close_env(self):
        if self._env is not None:
            try:
                self._env[1].close()
            except Exception:
                pass
            self._env = None

    def close(self) -> None:
        self._close_env()
