"""Robot masks in the store: the schema's optional camera array ``robot_mask`` end to end.

The masks are rendered by MuJoCo in the same state as the frames: the real Meta-world converter
(``MetaworldConverter``) runs with a simulator that also renders MuJoCo's segmentation pass of each camera
whenever it observes, labelled from the Sawyer's bodies (the subtree of body ``hand`` = gripper 2, the rest of
the subtree of ``base`` = arm 1, everything else scene 0). Nothing of the store side is replaced: the
episodes go through ``run_conversion`` and the writer, and are read, validated, listed in SQL, curated,
merged, deleted, compacted, exported to LeRobot and shown by ``e2data view`` by the real commands.

The views are MuJoCo's raw ones (``upright=False``: ``corner`` is upside down), so ``curate --upright`` has
a camera to turn. The property that ties a mask to its frame: the stored end-effector position projected
through the stored K and T_base_cam lands on gripper pixels of the stored mask, which fails for a mask
flipped or transposed.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

import e2data
from e2data import geometry
from e2data.cli import app
from e2data.episode import ARM, GRIPPER, ROBOT_MASK_LABELS, SCENE
from e2data.errors import EpisodeError
from e2data.schemas import array_fields
from e2data.validate import validate_episode

pytest.importorskip("metaworld")
mujoco = pytest.importorskip("mujoco")

from e2data.converters.metaworld import MetaworldConverter  # noqa: E402
from e2data.pipeline import run_conversion  # noqa: E402
from e2data.sim.metaworld import MetaworldSim  # noqa: E402

runner = CliRunner()
SIZE = 64
CAMERAS = ("corner3", "corner4", "gripperPOV")
FIXED = "corner3"  # upside down in MuJoCo's raw view, as corner4
# the end-effector's projection moves about the image centre: in corner3 it lies below the centre, in corner4
# left of it, so a flipped mask puts the gripper elsewhere in one of the two
FIXED_CAMERAS = ("corner3", "corner4")
NEAR_PX = 2.5  # the projected end-effector (between the fingertips) lies this close to gripper pixels


# --------------------------------------------------------------------------- masks rendered with the frames
def _geom_labels(model) -> np.ndarray:
    """(ngeom,) uint8: gripper for the subtree of body 'hand', arm for the rest of the subtree of 'base'."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)]
    body = np.zeros(model.nbody, np.uint8)
    for b in range(model.nbody):
        a = b
        while a > 0 and names[a] not in ("hand", "base"):
            a = int(model.body_parentid[a])
        body[b] = {"hand": GRIPPER, "base": ARM}.get(names[a], SCENE)
    return body[model.geom_bodyid]


class MaskingSim(MetaworldSim):
    """MetaworldSim whose ``observe`` also renders each camera's robot mask (same state, same orientation)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.labels = _geom_labels(self.model)
        self.masks = {c: [] for c in self.camera_ids}

    def reset(self, idx):
        self.masks = {c: [] for c in self.camera_ids}
        return super().reset(idx)

    def mask(self, cam: str) -> np.ndarray:
        self.renderer.enable_segmentation_rendering()
        try:
            self.renderer.update_scene(self.data, camera=self.camera_ids[cam])
            seg = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        objid, objtype = seg[..., 0], seg[..., 1]
        geom = (objtype == int(mujoco.mjtObj.mjOBJ_GEOM)) & (objid >= 0)
        out = np.zeros(objid.shape, np.uint8)
        out[geom] = self.labels[objid[geom]]
        return np.ascontiguousarray(out[::-1, ::-1]) if cam in self.turned else out

    def observe(self, obs):
        ob = super().observe(obs)
        for c in self.camera_ids:
            self.masks[c].append(self.mask(c))
        return ob


class MaskingConverter(MetaworldConverter):
    """The Meta-world converter with robot masks on every camera of the episodes in ``MASKED``."""

    MASKED = {0}

    def _make_env(self, task):
        o = self.options
        return MaskingSim(task, cameras=o["cameras"], size=o["size"], seed=o["seed"], upright=o["upright"])

    def _rollout(self, task, idx, sim):
        ep = super()._rollout(task, idx, sim)
        if idx in self.MASKED:
            for c, cam in ep.cameras.items():
                cam.robot_mask = np.stack(sim.masks[c])
        return ep


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    """Meta-world reach-v3, 2 episodes at 64 px: episode 0 with robot masks, episode 1 without."""
    path = tmp_path_factory.mktemp("masks") / "store.zarr"
    conv = MaskingConverter(
        tasks=["reach-v3"], episodes=2, cameras=list(CAMERAS), size=SIZE, max_steps=24, upright=False
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = run_conversion(conv, str(path))
    assert report.written == 2, report.failed
    return path


def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


def _masked(store):
    (ep,) = [ep for ep in store if ep.cameras[FIXED].robot_mask is not None]
    return ep


def _gripper_hits(masks: np.ndarray, uv: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per visible step: whether a gripper pixel of the mask lies within NEAR_PX of the projection uv."""
    hits = []
    for t in np.flatnonzero(visible):
        ys, xs = np.nonzero(masks[t] == GRIPPER)
        hits.append(len(xs) > 0 and np.min(np.hypot(xs - uv[t, 0], ys - uv[t, 1])) <= NEAR_PX)
    return np.array(hits)


def _projection(ep, cam):
    uv, z = geometry.project(cam.K, cam.pose, ep.ee_pose[:, :3, 3])
    return uv, geometry.visible(cam.K, cam.pose, ep.ee_pose[:, :3, 3], cam.width, cam.height)


# --------------------------------------------------------------------------- the schema and the Episode field
def test_the_schema_declares_robot_mask():
    f = array_fields("camera")["robot_mask"]
    assert f.optional and f.attribute == "robot_mask" and f.dtype == "uint8"
    assert f.shape == ("N", "Hpx", "Wpx") and f.image == "nearest" and f.check == "labels"
    assert f.labels == ROBOT_MASK_LABELS == {0: "scene", 1: "arm", 2: "gripper"}
    assert f.fill_value not in f.labels  # a missing chunk never reads back as a label
    assert f.lerobot is not None


def test_episode_normalise_checks_the_labels_and_the_shape():
    from synthetic import synthetic_episode

    def with_mask(mask):
        ep = synthetic_episode(T=4, size=(8, 6))
        ep.cameras["front"].robot_mask = mask
        return ep

    ok = np.zeros((4, 6, 8), np.int64)
    ok[:, 2:4, 3:5] = GRIPPER
    ep = with_mask(ok).normalise()
    assert ep.cameras["front"].robot_mask.dtype == np.uint8 and ep.cameras["front"].robot_mask.max() == GRIPPER
    bad = ok.copy()
    bad[2, 0, 0] = 3
    with pytest.raises(EpisodeError, match=r"cameras/front/robot_mask.*\{0 scene, 1 arm, 2 gripper\}; step 2 holds 3"):
        with_mask(bad).normalise()
    with pytest.raises(EpisodeError, match="cameras/front/robot_mask.*integer labels"):
        with_mask(ok.astype(np.float32)).normalise()
    with pytest.raises(EpisodeError, match=r"cameras/front/robot_mask.*shape \(4, 6, 8\)"):
        with_mask(ok[:, :, :7]).normalise()


# --------------------------------------------------------------------------- masks agree with the frames
def test_stored_masks_are_the_rendered_ones_and_agree_with_the_frame(store_path):
    store = e2data.open_store(store_path)
    ep = _masked(store)
    assert ep.recorded(f"cameras/{FIXED}/robot_mask") == (SIZE, SIZE)
    other = [e for e in store if e.index != ep.index][0]
    assert all(c.robot_mask is None for c in other.cameras.values())
    cam = ep.cameras[FIXED]
    masks = cam.robot_mask
    assert masks.dtype == np.uint8 and masks.shape == (len(ep), SIZE, SIZE)
    assert set(np.unique(masks).tolist()) == {SCENE, ARM, GRIPPER}
    # the wrist camera on the hand sees its own fingers in every frame
    assert all((m == GRIPPER).any() for m in ep.cameras["gripperPOV"].robot_mask)

    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    wrong = {
        "flipped": lambda m: m[:, ::-1],
        "mirrored": lambda m: m[:, :, ::-1],
        "transposed": lambda m: m.transpose(0, 2, 1),
        "turned": lambda m: m[:, ::-1, ::-1],
    }
    worst = dict.fromkeys(wrong, 1.0)
    for name in FIXED_CAMERAS:
        cam = ep.cameras[name]
        masks = cam.robot_mask
        uv, visible = _projection(ep, cam)
        assert visible.mean() > 0.8
        assert _gripper_hits(masks, uv, visible).all(), name
        # a strong test: few pixels of the image lie that close to the gripper
        for t in np.flatnonzero(visible)[::6]:
            ys, xs = np.nonzero(masks[t] == GRIPPER)
            near = np.min(np.hypot(xx[..., None] - xs, yy[..., None] - ys), axis=-1) <= NEAR_PX
            assert near.mean() < 0.1, (name, near.mean())
        for how, f in wrong.items():
            worst[how] = min(worst[how], _gripper_hits(f(masks), uv, visible).mean())
    # ... and it fails for a mask flipped, mirrored, transposed or turned
    assert max(worst.values()) < 0.5, worst


def test_validate_checks_the_labels_and_the_size(store_path, tmp_path):
    import shutil

    path = tmp_path / "s.zarr"
    shutil.copytree(store_path, path)
    ep = _masked(e2data.open_store(path))
    assert validate_episode(ep, checksums=True) == []
    where = f"segments/{ep.segment}/cameras/{FIXED}/robot_mask"
    a = zarr.open_array(str(path / where), mode="r+")
    a[ep.entry.start + 3, 5, 7] = 7
    res = runner.invoke(app, ["validate", "--store", str(path)])
    assert res.exit_code != 0
    want = (
        f"episode {ep.index} ({ep.source_id}): {FIXED}: robot_mask labels: labels in "
        f"{{0 scene, 1 arm, 2 gripper}}; 1 of {len(ep)} steps hold others (first: step 3, value 7)"
    )
    assert want in " ".join(res.output.split()), res.output

    # an array of another size than the camera's frames
    group = zarr.open_group(str(path / f"segments/{ep.segment}/cameras/{FIXED}"), mode="r+")
    rows = group["robot_mask"][:]
    del group["robot_mask"]
    group.create_array("robot_mask", data=np.ascontiguousarray(rows[:, :, :-1]), chunks=(8, SIZE, SIZE - 1))
    (fail,) = validate_episode(e2data.open_store(path).episode(ep.index))
    assert fail.check == "schema" and f"cameras/{FIXED}/robot_mask: shape" in fail.message
    assert f"'Hpx': {SIZE}, 'Wpx': {SIZE}" in fail.message


# --------------------------------------------------------------------------- info and SQL
def test_info_counts_the_episodes_and_cameras_with_masks(store_path):
    summary = json.loads(_cli("info", "--store", store_path, "--json").stdout)
    assert summary["robot_mask"] == {"episodes": 1, "cameras": {c: 1 for c in CAMERAS}}
    text = " ".join(_cli("info", "--store", store_path).output.split())
    assert "robot masks │ 1 of 2 episodes: corner3 (1), corner4 (1), gripperPOV" in text, text


def test_sql_selects_has_robot_mask(store_path):
    store = e2data.open_store(store_path)
    masked = _masked(store).index
    rows = json.loads(_cli("episodes", "--store", store_path, "--where", "has_robot_mask", "--json").stdout)
    assert [r["index"] for r in rows] == [masked]
    rows = json.loads(_cli("episodes", "--store", store_path, "--where", "NOT has_robot_mask", "--json").stdout)
    assert [r["index"] for r in rows] == [1 - masked]
    rows = json.loads(
        _cli(
            "query", "--store", store_path, "--json", "SELECT index, camera, has_robot_mask FROM cameras ORDER BY ALL"
        ).stdout
    )
    assert rows == [{"index": i, "camera": c, "has_robot_mask": i == masked} for i in (0, 1) for c in sorted(CAMERAS)]


# --------------------------------------------------------------------------- curate: upright, resize
def test_curate_turns_masks_with_the_frame_and_resizes_them_nearest(store_path, tmp_path):
    src = e2data.open_store(store_path)
    ep = _masked(src)
    original = ep.cameras[FIXED].robot_mask
    up = tmp_path / "up.zarr"
    _cli("curate", "--store", store_path, "--out", up, "--upright")
    turned = _masked(e2data.open_store(up))
    cam = turned.cameras[FIXED]
    assert np.array_equal(cam.robot_mask, original[:, ::-1, ::-1])  # turned exactly with the frame
    assert np.array_equal(turned.cameras["gripperPOV"].robot_mask, ep.cameras["gripperPOV"].robot_mask)
    uv, visible = _projection(turned, cam)  # and still where the turned K and pose project the gripper
    assert _gripper_hits(cam.robot_mask, uv, visible).all()

    small = tmp_path / "small.zarr"
    _cli("curate", "--store", store_path, "--out", small, "--resize", 40)
    resized = _masked(e2data.open_store(small)).cameras[FIXED].robot_mask
    assert resized.shape == (len(ep), 40, 40) and resized.dtype == np.uint8
    assert set(np.unique(resized).tolist()) <= set(np.unique(original).tolist())  # only labels that were there
    # nearest neighbour: each pixel's label is one of the original's within one pixel of its scaled centre
    s = SIZE / 40
    for t in range(0, len(ep), 5):
        for y in range(40):
            for x in range(40):
                cy, cx = (y + 0.5) * s - 0.5, (x + 0.5) * s - 0.5
                ys = slice(max(0, int(np.floor(cy - 1))), int(np.ceil(cy + 1)) + 1)
                xs = slice(max(0, int(np.floor(cx - 1))), int(np.ceil(cx + 1)) + 1)
                assert resized[t, y, x] in original[t, ys, xs], (t, y, x)
    # ... and they are not blurred: the gripper keeps its area, scaled
    area = (original == GRIPPER).sum(axis=(1, 2)) / SIZE**2
    assert np.allclose((resized == GRIPPER).sum(axis=(1, 2)) / 40**2, area, atol=0.01)


# --------------------------------------------------------------------------- merge, delete, compact
def test_merge_delete_and_compact_carry_the_masks(store_path, tmp_path):
    import shutil

    src = e2data.open_store(store_path)
    want = {c: _masked(src).cameras[c].robot_mask for c in CAMERAS}
    _cli("merge", "--out", tmp_path / "ref.zarr", store_path)
    _cli("merge", "--copy", "--out", tmp_path / "copy.zarr", store_path)
    for name in ("ref.zarr", "copy.zarr"):
        merged = e2data.open_store(tmp_path / name)
        assert len(merged) == 2
        for c in CAMERAS:
            assert np.array_equal(_masked(merged).cameras[c].robot_mask, want[c])
        assert json.loads(_cli("info", "--store", tmp_path / name, "--json").stdout)["robot_mask"]["episodes"] == 1

    path = tmp_path / "s.zarr"
    shutil.copytree(store_path, path)
    masked = _masked(src).index
    _cli("delete", "--store", path, "--episodes", 1 - masked)
    _cli("compact", "--store", path, "--min-age", 0)
    kept = e2data.open_store(path)
    assert len(kept) == 1
    for c in CAMERAS:
        assert np.array_equal(kept.episode(0).cameras[c].robot_mask, want[c])
    assert validate_episode(kept.episode(0), checksums=True) == []
    _cli("delete", "--store", path, "--episodes", 0)
    _cli("delete", "--store", path, "--undo")
    assert np.array_equal(e2data.open_store(path).episode(0).cameras[FIXED].robot_mask, want[FIXED])


# --------------------------------------------------------------------------- export lerobot
def test_export_lerobot_writes_the_labels_exactly(store_path, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    src = e2data.open_store(store_path)
    ep = _masked(src)
    out = tmp_path / "lerobot"
    _cli("export", "lerobot", "--store", store_path, "--out", out, "--video", "none", "--episodes", ep.index)
    features = json.loads((out / "meta" / "info.json").read_text())["features"]
    for c in CAMERAS:
        ft = features[f"observation.cameras.{c}.robot_mask"]
        assert (ft["dtype"], ft["shape"], ft["names"]) == ("uint8", [SIZE, SIZE], ["height", "width"])
        assert "0 scene, 1 arm" in ft["description"]
    (data,) = sorted(out.glob("data/*/*.parquet"))
    table = pq.read_table(data)
    for c in CAMERAS:
        labels = np.array(table[f"observation.cameras.{c}.robot_mask"].to_pylist(), dtype=np.uint8)
        assert np.array_equal(labels, ep.cameras[c].robot_mask)  # exact: no video, no JPEG
    # an export of episodes of which one has no masks has no mask feature (every episode must have it)
    both = tmp_path / "both"
    _cli("export", "lerobot", "--store", store_path, "--out", both, "--video", "none")
    features = json.loads((both / "meta" / "info.json").read_text())["features"]
    assert not any(k.endswith(".robot_mask") for k in features)


# --------------------------------------------------------------------------- e2data view
def test_view_shows_the_mask_as_a_segmentation_image(store_path, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from e2data.viewer import paths

    ep = _masked(e2data.open_store(store_path))
    out = tmp_path / "ep.rrd"
    _cli("view", "episode", ep.index, "--store", store_path, "--save", out, "--every", 5)
    chunks: dict[str, list] = {}
    for ch in RrdReader(out).stream().collect().stream():
        chunks.setdefault(ch.entity_path.lstrip("/"), []).append(ch.to_record_batch())
    (text,) = [rb.column("TextDocument:text").to_pylist()[0][0] for rb in chunks[paths.INFO]]
    for c in CAMERAS:
        assert any(line.startswith(f"| {c} |") and line.endswith("| yes |") for line in text.splitlines()), text
        batches = chunks[paths.robot_mask(c)]
        names = {n for rb in batches for n in rb.schema.names}
        archetypes = {(f.metadata or {}).get(b"rerun:archetype", b"").decode() for rb in batches for f in rb.schema}
        assert {"rerun.archetypes.SegmentationImage", "rerun.archetypes.AnnotationContext"} <= archetypes, archetypes
        (context,) = [rb.column(n).to_pylist() for rb in batches for n in rb.schema.names if "context" in n.lower()]
        infos = [cls["class_description"]["info"] for row in context for ctx in row for cls in ctx]
        classes = {info["id"]: info["label"] for info in infos}
        assert {info["id"]: info["color"] for info in infos}[SCENE] == 0  # scene transparent: the frame shows
        (fmt,) = [rb.column(n).to_pylist() for rb in batches for n in rb.schema.names if n.endswith(":format")]
        assert (fmt[0][0]["width"], fmt[0][0]["height"]) == (SIZE, SIZE)
        assert classes == ROBOT_MASK_LABELS
        buffers, steps = [], []
        for rb in batches:
            col = [n for n in rb.schema.names if n.endswith("buffer")]
            if col and "step" in rb.schema.names:
                buffers += rb.column(col[0]).to_pylist()
                steps += rb.column("step").to_pylist()
        assert steps == list(range(0, len(ep), 5)), (steps, names)
        stored = ep.cameras[c].robot_mask
        for t, buf in zip(steps, buffers):
            assert np.array_equal(np.asarray(buf[0], np.uint8).reshape(SIZE, SIZE), stored[t])
