"""Robot masks in the store: bytes per frame of the ``robot_mask`` array against the JPEG frame of the same
camera, for a few zstd levels and chunk lengths (frames per chunk). Sizes only: nothing is timed.

Masks are rendered by MuJoCo's segmentation pass in the same state as the frame, along a scripted expert's
episode: Meta-world ``reach-v3`` (Sawyer; ``corner`` fixed, ``gripperPOV`` on the hand) and robosuite
``Lift`` (Panda; ``agentview`` fixed, ``robot0_eye_in_hand`` on the hand). Labels as the schema declares
them: 0 scene, 1 arm (links, mount, base), 2 gripper (hand, fingers), by MuJoCo body: robosuite's
``robot0_*``/``mount0_*`` bodies are arm and ``gripper0_*`` gripper; Meta-world's subtree of body ``base`` is
arm and that of ``hand`` gripper. Each mask array is written with zarr in memory with the codec chain of the
store (``zstd`` at the level, then ``crc32c``); bytes per frame = the sum of its chunks' bytes / frames.
The JPEG column is the store's encoding of the RGB frame (quality 95, ``e2data.images.encode``).

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_mask_storage.py --steps 40 --sizes 128,256
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

LEVELS = (1, 3, 9)
CHUNKS = (1, 8, 32)
SCENE, ARM, GRIPPER = 0, 1, 2


def body_labels(model, rule) -> np.ndarray:
    """(nbody,) uint8: the label of the nearest of each body and its ancestors that ``rule(name)`` names."""
    import mujoco

    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)]
    out = np.zeros(model.nbody, np.uint8)
    for b in range(model.nbody):
        a = b
        while True:
            label = rule(names[a])
            if label is not None or a == 0:
                out[b] = label or SCENE
                break
            a = int(model.body_parentid[a])
    return out


def masks_from_segmentation(seg_type: np.ndarray, seg_id: np.ndarray, geom_labels: np.ndarray) -> np.ndarray:
    """(H, W) labels of a MuJoCo segmentation render: a geom's pixels take its body's label, the rest 0."""
    import mujoco

    is_geom = (seg_type == int(mujoco.mjtObj.mjOBJ_GEOM)) & (seg_id >= 0)
    out = np.zeros(seg_id.shape, np.uint8)
    out[is_geom] = geom_labels[seg_id[is_geom]]
    return out


def metaworld_episode(size: int, steps: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """camera -> (rgb (T,H,W,3), masks (T,H,W)) of Meta-world reach-v3, episode 0, the scripted expert."""
    from e2data.sim.metaworld import MetaworldSim

    cams = ("corner", "gripperPOV")
    with MetaworldSim("reach-v3", cameras=cams, size=size) as sim:
        labels = body_labels(sim.model, {"base": ARM, "hand": GRIPPER}.get)[sim.model.geom_bodyid]
        obs, policy = sim.reset(0), sim.expert()
        out = {c: ([], []) for c in cams}
        for _ in range(steps):
            for c in cams:
                out[c][0].append(sim.render(c))
                sim.renderer.enable_segmentation_rendering()
                sim.renderer.update_scene(sim.data, camera=sim.camera_ids[c])
                seg = sim.renderer.render()
                sim.renderer.disable_segmentation_rendering()
                mask = masks_from_segmentation(seg[..., 1], seg[..., 0], labels)
                out[c][1].append(mask[::-1, ::-1] if c in sim.turned else mask)
            obs, _ = sim.step(np.clip(policy.get_action(obs), -1, 1))
    return {c: (np.stack(r), np.stack(m)) for c, (r, m) in out.items()}


def robosuite_episode(size: int, steps: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """camera -> (rgb, masks) of robosuite Lift with the Panda, episode 0, the scripted expert."""
    from e2data.sim.robosuite_sim import RobosuiteSim

    def rule(name: str) -> int | None:
        if name.startswith("gripper0_"):
            return GRIPPER
        return ARM if name.startswith(("robot0_", "mount0_")) else None

    cams = ("agentview", "robot0_eye_in_hand")
    import mujoco

    with RobosuiteSim("Lift", "Panda", cameras=cams, size=size) as sim:
        sim.reset(0)
        expert = sim.expert(0)
        model, data = sim.env.sim.model._model, sim.env.sim.data._data
        labels = body_labels(model, rule)[model.geom_bodyid]
        # MuJoCo's own renderer (robosuite 1.4's segmentation read-out overflows uint8 under NumPy 2);
        # mujoco.Renderer's image is row 0 = top, as the recorder's frames
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        renderer = mujoco.Renderer(model, height=size, width=size)
        renderer.enable_segmentation_rendering()
        out = {c: ([], []) for c in cams}
        for _ in range(steps):
            obs = sim.observe()
            for c in cams:
                renderer.update_scene(data, camera=c)
                seg = renderer.render()
                out[c][0].append(obs.rgb[c])
                out[c][1].append(masks_from_segmentation(seg[..., 1], seg[..., 0], labels))
            sim.step(expert.act(sim.ee_world()))
        renderer.close()
    return {c: (np.stack(r), np.stack(m)) for c, (r, m) in out.items()}


def stored_bytes(masks: np.ndarray, frames_per_chunk: int, level: int) -> int:
    """Bytes of every chunk of ``masks`` (T,H,W) stored as the store stores a label image."""
    import zarr
    from zarr.codecs import Crc32cCodec, ZstdCodec
    from zarr.storage import MemoryStore

    docs: dict = {}
    a = zarr.create_array(
        MemoryStore(docs),
        shape=masks.shape,
        chunks=(frames_per_chunk,) + masks.shape[1:],
        dtype="uint8",
        compressors=[ZstdCodec(level=level), Crc32cCodec()],
        fill_value=255,
    )
    a[:] = masks
    return sum(len(v.to_bytes()) for k, v in docs.items() if not k.endswith("zarr.json"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=40, help="frames of each episode (consecutive steps)")
    p.add_argument("--sizes", default="128,256", help="square render sizes, px")
    p.add_argument("--sources", default="metaworld,robosuite")
    args = p.parse_args()
    import report  # benchmarks/report.py, beside this script

    from e2data.images import encode

    header = ["source", "camera", "px", "robot px %", "JPEG q95 B/frame"]
    header += [f"zstd {lv}, {k} fr/chunk" for k in CHUNKS for lv in LEVELS]
    rows = []
    for source in args.sources.split(","):
        make = {"metaworld": metaworld_episode, "robosuite": robosuite_episode}[source]
        for size in map(int, args.sizes.split(",")):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                episode = make(size, args.steps)
            for cam, (rgb, masks) in episode.items():
                T = len(masks)
                jpeg = np.mean([len(encode(f, "jpeg", 95)) for f in rgb])
                row = [source, cam, size, f"{100 * np.mean(masks > 0):.0f}", f"{jpeg:.0f}"]
                for k in CHUNKS:
                    for lv in LEVELS:
                        b = stored_bytes(masks, k, lv) / T
                        row.append(f"{b:.0f} ({100 * b / jpeg:.1f}%)")
                rows.append(row)
                print(" | ".join(map(str, row)), flush=True)
    print()
    print(report.table(header, rows))


if __name__ == "__main__":
    main()
