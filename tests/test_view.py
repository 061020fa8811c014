"""`e2data view`: recordings written with --save are read back with rerun's own reader and compared with
the store; the --snapshot overlay is checked against independent projections and MuJoCo segmentation."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import cv2
import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.viewer import overlay, paths

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

runner = CliRunner()
FINGER_BODIES = ("rightclaw", "rightpad", "leftclaw", "leftpad")


# --------------------------------------------------------------------------- helpers
def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    return res


class Rec:
    """A recording read back with rerun.chunk.RrdReader: entity -> list of record batches."""

    def __init__(self, path):
        reader = RrdReader(path)
        self.recordings, self.blueprints = reader.recordings(), reader.blueprints()
        self.chunks: dict[str, list] = {}
        for ch in reader.stream().collect().stream():
            self.chunks.setdefault(ch.entity_path, []).append((ch.is_static, ch.to_record_batch()))
        self.blueprint_views = []
        if self.blueprints:
            for ch in reader.stream(store=self.blueprints[0]).collect().stream():
                rb = ch.to_record_batch()
                if "ViewBlueprint:class_identifier" in rb.schema.names:
                    origin = (
                        rb.column("ViewBlueprint:space_origin").to_pylist()[0][0]
                        if "ViewBlueprint:space_origin" in rb.schema.names
                        else None
                    )
                    self.blueprint_views.append((rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0], origin))

    def entities(self) -> set[str]:
        return {e.lstrip("/") for e in self.chunks}

    def column(self, entity, name, static=None):
        """(values per row, steps or None, times in s or None) over all chunks holding the column, by step."""
        rows, steps, times = [], [], []
        for is_static, rb in self.chunks.get("/" + entity, []):
            if name not in rb.schema.names or (static is not None and is_static != static):
                continue
            rows += rb.column(name).to_pylist()
            if not is_static and "step" in rb.schema.names:
                steps += rb.column("step").to_pylist()
                times += [t.total_seconds() for t in rb.column("time").to_pylist()]
        if steps:
            order = np.argsort(steps, kind="stable")
            return [rows[i] for i in order], np.array(steps)[order], np.array(times)[order]
        return rows, None, None

    def archetypes(self, entity) -> set[str]:
        out = set()
        for _, rb in self.chunks.get("/" + entity, []):
            for f in rb.schema:
                a = (f.metadata or {}).get(b"rerun:archetype")
                if a:
                    out.add(a.decode())
        return out


def _mat(col_major) -> np.ndarray:
    """rerun stores 3x3 matrices column-major."""
    return np.asarray(col_major, dtype=np.float64).reshape(3, 3).T


def _project_cv2(K, T_base_cam, p_base) -> np.ndarray:
    """Independent of e2data.geometry: OpenCV's projectPoints with the inverted pose."""
    T_cam_base = np.linalg.inv(T_base_cam)
    rvec, _ = cv2.Rodrigues(T_cam_base[:3, :3])
    uv, _ = cv2.projectPoints(np.asarray(p_base, dtype=np.float64).reshape(-1, 1, 3), rvec, T_cam_base[:3, 3], K, None)
    return uv.reshape(-1, 2)


@pytest.fixture(scope="module")
def saved(metaworld_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "ep0.rrd"
    res = _cli("view", "episode", 0, "--store", metaworld_store, "--save", out)
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output
    return Rec(out), e2data.open_store(metaworld_store).episode(0)


# --------------------------------------------------------------------------- recordings
def test_saved_recording_has_the_entities_types_and_timelines(saved):
    rec, ep = saved
    T = len(ep)
    assert len(rec.recordings) == 1 and rec.recordings[0].application_id == "e2data"
    ents = rec.entities()
    for c in ep.cameras:
        for e in (
            paths.camera(c),
            paths.image(c),
            paths.overlay(c, "ee"),
            paths.overlay(c, "targets"),
            paths.overlay(c, "target_path"),
            paths.overlay(c, "off_image"),
            paths.targets_plot(c, "translation"),
            paths.targets_plot(c, "rotation"),
            paths.targets_plot(c, "gripper"),
            paths.visible_plot(c),
        ):
            assert e in ents, e
        assert {"rerun.archetypes.Pinhole", "rerun.archetypes.Transform3D"} <= rec.archetypes(paths.camera(c))
        assert rec.archetypes(paths.image(c)) == {"rerun.archetypes.EncodedImage"}
        assert "rerun.archetypes.Points2D" in rec.archetypes(paths.overlay(c, "targets"))
    for e in (
        paths.EE,
        paths.EE_GRIPPER,
        paths.TRAJ_FULL,
        paths.TRAJ_PAST,
        paths.TRAJ_FUTURE,
        paths.GRIPPER_MEASURED,
        paths.GRIPPER_COMMANDED,
        paths.FAILING,
        paths.INFO,
    ):
        assert e in ents, e
    assert "rerun.archetypes.TransformAxes3D" in rec.archetypes(paths.EE)
    assert "rerun.archetypes.Scalars" in rec.archetypes(paths.GRIPPER_COMMANDED)
    assert rec.archetypes(paths.INFO) == {"rerun.archetypes.TextDocument"}
    checks = [e for e in ents if e.startswith(paths.CHECKS + "/")]
    assert len(checks) >= 10 and all("rerun.archetypes.StateChange" in rec.archetypes(e) for e in checks)

    # timelines: steps and seconds, one row per step
    for c, cam in ep.cameras.items():
        blobs, steps, times = rec.column(paths.image(c), "EncodedImage:blob")
        np.testing.assert_array_equal(steps, np.arange(T))
        np.testing.assert_allclose(times, ep.timestamps, atol=1e-9)
        media, _, _ = rec.column(paths.image(c), "EncodedImage:media_type")
        assert {m[0] for m in media} == {"image/jpeg"}
        for t in (0, T // 2, T - 1):  # the stored bytes, not re-encoded
            assert bytes(blobs[t][0]) == cam.encoded(t)
        assert sum(len(b[0]) for b in blobs) == sum(len(cam.encoded(t)) for t in range(T))
    g, steps, _ = rec.column(paths.GRIPPER_COMMANDED, "Scalars:scalars")
    np.testing.assert_allclose([x[0] for x in g], ep.gripper_cmd, atol=1e-6)

    # the blueprint lays out 3D, one 2D view per camera, plots, checks and text
    views = rec.blueprint_views
    assert ("3D", "world") in views
    assert {o for k, o in views if k == "2D"} == {paths.camera(c) for c in ep.cameras}
    assert {"TimeSeries", "StateTimeline", "TextDocument"} <= {k for k, _ in views}


def test_pinholes_and_transforms_equal_the_store(saved):
    rec, ep = saved
    for c, cam in ep.cameras.items():
        (K_col,), _, _ = rec.column(paths.camera(c), "Pinhole:image_from_camera", static=True)
        K = _mat(K_col[0])
        np.testing.assert_allclose(K[[0, 1], [0, 1]], cam.K[0][[0, 1], [0, 1]], rtol=1e-6)  # focal lengths
        np.testing.assert_allclose(K[:2, 2], cam.K[0][:2, 2] + 0.5, atol=1e-5)  # rerun: pixel centres at +0.5
        (res,), _, _ = rec.column(paths.camera(c), "Pinhole:resolution", static=True)
        assert res[0] == [cam.width, cam.height]
        (xyz,), _, _ = rec.column(paths.camera(c), "Pinhole:camera_xyz", static=True)
        assert xyz[0] == [3, 2, 5]  # Right, Down, Forward: OpenCV axes
        rows, steps, _ = rec.column(paths.camera(c), "Transform3D:translation")
        mats, _, _ = rec.column(paths.camera(c), "Transform3D:mat3x3")
        if cam.wrist:  # moves with the hand: one transform per step
            np.testing.assert_array_equal(steps, np.arange(len(ep)))
            want = cam.pose
        else:  # a fixed camera: logged once, static
            assert steps is None and len(rows) == 1
            np.testing.assert_allclose(cam.pose, np.broadcast_to(cam.pose[0], cam.pose.shape))
            want = cam.pose[:1]
        np.testing.assert_allclose([r[0] for r in rows], want[:, :3, 3], atol=2e-6)
        np.testing.assert_allclose([_mat(m[0]) for m in mats], want[:, :3, :3], atol=2e-6)
    rows, steps, _ = rec.column(paths.EE, "Transform3D:translation")
    mats, _, _ = rec.column(paths.EE, "Transform3D:mat3x3")
    np.testing.assert_allclose([r[0] for r in rows], ep.ee_pose[:, :3, 3], atol=2e-6)
    np.testing.assert_allclose([_mat(m[0]) for m in mats], ep.ee_pose[:, :3, :3], atol=2e-6)


def test_2d_overlay_and_text_in_the_recording(saved):
    rec, ep = saved
    cam = ep.cameras["corner"]
    pts, steps, _ = rec.column(paths.overlay("corner", "ee"), "Points2D:positions")
    want = _project_cv2(cam.K[0], cam.pose[0], ep.ee_pose[:, :3, 3]) + 0.5  # rerun pixel convention
    got = np.array([p[0] for p in pts])
    assert all(len(p) == 1 for p in pts)  # the EE is in the corner camera's image at every step
    np.testing.assert_allclose(got, want, atol=1e-3)
    tg, _, _ = rec.column(paths.overlay("corner", "targets"), "Points2D:positions")
    t = 5
    fut = [t + k for k in range(1, ep.target_spec["horizon"] + 1) if t + k < len(ep)]
    np.testing.assert_allclose(
        np.array(tg[t]), _project_cv2(cam.K[t], cam.pose[t], ep.ee_pose[fut, :3, 3]) + 0.5, atol=1e-2
    )
    (text,), _, _ = rec.column(paths.INFO, "TextDocument:text")
    text = text[0]
    for needle in (
        "reach the goal position",
        "metaworld",
        "reach-v3",
        "| success | true |",
        "cam_fovy",
        "simulator cam_xpos/cam_xmat",
        "calibrated",
        "gripperPOV | 64x64 | jpeg q95 | yes | yes",
    ):
        assert needle in text, needle
    states, steps, _ = rec.column(paths.check("corner: targets match poses"), "StateChange:state")
    assert [s[0] for s in states] == ["ok"] and list(steps) == [0]


def test_every_and_cameras(metaworld_store, tmp_path):
    out = tmp_path / "sub.rrd"
    res = _cli(
        "view", "episode", 1, "--store", metaworld_store, "--save", out, "--every", 7, "--cameras", "corner,gripperPOV"
    )
    assert res.exit_code == 0, res.output
    rec = Rec(out)
    ep = e2data.open_store(metaworld_store).episode(1)
    blobs, steps, times = rec.column(paths.image("corner"), "EncodedImage:blob")
    np.testing.assert_array_equal(steps, np.arange(0, len(ep), 7))
    np.testing.assert_allclose(times, ep.timestamps[::7], atol=1e-9)
    assert bytes(blobs[2][0]) == ep.cameras["corner"].encoded(14)
    assert not any(e.startswith(paths.camera("corner2")) for e in rec.entities())
    assert not any("corner2" in e for e in rec.entities() if e.startswith(paths.CHECKS))
    assert {o for k, o in rec.blueprint_views if k == "2D"} == {paths.camera("corner"), paths.camera("gripperPOV")}


# --------------------------------------------------------------------------- the overlay
def _finger_mask(sim, cam, seg):
    import mujoco

    model = sim.model
    bodies = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in FINGER_BODIES}
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]
    return np.isin(seg, geoms)


def test_snapshot_ee_lands_on_the_gripper(metaworld_store, tmp_path):
    """The magenta end-effector cross in the --snapshot PNG sits where OpenCV projects the stored pose, and
    there MuJoCo's segmentation of the same state (replayed from the stored seed) shows the fingers."""
    import warnings

    from e2data.sim.metaworld import MetaworldSim

    t = 24
    png = tmp_path / "frame.png"
    res = _cli("view", "episode", 0, "--store", metaworld_store, "--snapshot", png, "--frame", t)
    assert res.exit_code == 0, res.output
    img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
    ep = e2data.open_store(metaworld_store).episode(0)
    tiles, (H, W) = overlay.snapshot_layout(ep, list(ep.cameras))
    assert img.shape == (H, W, 3)
    fixed = [c for c in ep.cameras if not ep.cameras[c].wrist]
    sim = MetaworldSim("reach-v3", cameras=fixed, size=64)
    obs = sim.reset(0)
    assert sim.episode_seed(0) == ep.metadata["seed"]
    policy = sim.expert()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(t):
            obs, _ = sim.step(np.clip(policy.get_action(obs), -1, 1))
    for tile in tiles:
        cam = ep.cameras[tile.camera]
        region = img[tile.y0 : tile.y0 + tile.height, tile.x0 : tile.x0 + tile.width]
        ys, xs = np.nonzero(np.all(region == overlay.EE_COLOR, axis=-1))
        assert len(xs) > 10, f"{tile.camera}: no end-effector marker drawn"
        drawn = np.array([xs.mean(), ys.mean()])
        uv = _project_cv2(cam.K[t], cam.pose[t], ep.ee_pose[t, :3, 3])[0]
        want = (uv + 0.5) * tile.scale - 0.5  # the tile enlarges the image `scale` times, pixel centres kept
        assert np.linalg.norm(drawn - want) < 1.5, (tile.camera, drawn, want)
        if cam.wrist:
            continue
        rgb = sim.render(tile.camera)
        assert np.abs(rgb.astype(int) - cam.frame(t)).mean() < 6  # the replay is the stored state
        sim.renderer.enable_segmentation_rendering()
        sim.renderer.update_scene(sim.data, camera=sim.camera_ids[tile.camera])
        seg = sim.renderer.render()[..., 0].copy()  # MuJoCo's raw view: turned like the stored frames
        sim.renderer.disable_segmentation_rendering()
        if tile.camera in sim.turned:
            seg = np.ascontiguousarray(seg[::-1, ::-1])
        ys, xs = np.nonzero(_finger_mask(sim, tile.camera, seg))
        u, v = drawn_orig = (drawn + 0.5) / tile.scale - 0.5
        assert len(xs) and np.min(np.hypot(xs - u, ys - v)) <= 2.5, (
            f"{tile.camera}: marker {drawn_orig} is not on the fingers"
        )
        # ...which is a strong test: few pixels of the image lie that close to the fingers
        yy, xx = np.mgrid[0 : seg.shape[0], 0 : seg.shape[1]]
        near = np.min(np.hypot(xx[..., None] - xs, yy[..., None] - ys), axis=-1) <= 2.5
        assert near.mean() < 0.1, near.mean()
    sim.close()


def test_overlay_decodes_the_stored_targets(metaworld_store, tmp_path):
    """The future points come from the stored targets through D_r: they sit on the projections of the
    future poses, and perturbing a stored target (not the poses) moves exactly that point."""
    ep = e2data.open_store(metaworld_store).episode(0)
    cam = ep.cameras["corner"]
    ov = overlay.camera_overlay(ep, cam)
    H = ep.target_spec["horizon"]
    for t in (0, 10, len(ep) - 5):
        for k in range(H):
            f = t + k + 1
            assert ov.tgt_valid[t, k] == (f < len(ep))
            if f < len(ep):
                np.testing.assert_allclose(
                    ov.tgt_uv[t, k], _project_cv2(cam.K[t], cam.pose[t], ep.ee_pose[f, :3, 3])[0], atol=1e-2
                )
    # a copy of the store with target k=3 of step 10 moved 5 cm along the camera's x axis (image right)
    copy = tmp_path / "perturbed.zarr"
    shutil.copytree(metaworld_store, copy)
    seg = ep.segment
    arr = zarr.open_array(str(copy / "segments" / seg / "cameras" / "corner" / "targets"), mode="r+")
    row = ep.record["start"] + 10
    y = arr[row]
    y[3, 0] += 0.05
    arr[row] = y
    ep2 = e2data.open_store(copy).episode(0)
    ov2 = overlay.camera_overlay(ep2, ep2.cameras["corner"])
    du = ov2.tgt_uv[10, 3] - ov.tgt_uv[10, 3]
    z = ov.tgt_z[10, 3]
    np.testing.assert_allclose(du, [cam.K[10][0, 0] * 0.05 / z, 0.0], atol=1e-3)
    np.testing.assert_allclose(np.delete(ov2.tgt_uv[10], 3, axis=0), np.delete(ov.tgt_uv[10], 3, axis=0))
    # the recording shows the moved point and the failed check at that step
    out = tmp_path / "p.rrd"
    assert _cli("view", "episode", 0, "--store", copy, "--save", out, "--cameras", "corner").exit_code == 0
    rec = Rec(out)
    tg, _, _ = rec.column(paths.overlay("corner", "targets"), "Points2D:positions")
    np.testing.assert_allclose(np.array(tg[10])[3], ov2.tgt_uv[10, 3] + 0.5, atol=1e-3)
    states, steps, _ = rec.column(paths.check("corner: targets match poses"), "StateChange:state")
    assert [s[0] for s in states] == ["ok", "FAIL", "ok"] and list(steps) == [0, 10, 11]


def _offscreen_store(path):
    """A synthetic store whose fixed camera turns away: EE in view (steps 0-3), behind it (4-7), beside it (8-11)."""
    from scipy.spatial.transform import Rotation

    from e2data import geometry
    from e2data.store.writer import RunInfo, StoreWriter

    sys.path.insert(0, os.path.dirname(__file__))
    from synthetic import synthetic_episode

    ep = synthetic_episode(T=12, cams=("front", "wrist"))
    front = ep.cameras["front"]
    pose0 = np.asarray(front.T_base_cam, dtype=np.float64)
    poses = []
    for t in range(12):
        yaw = 0.0 if t < 4 else (np.pi if t < 8 else np.deg2rad(60))
        R = Rotation.from_euler("z", yaw).as_matrix() @ pose0[:3, :3]
        poses.append(geometry.make_pose(R, pose0[:3, 3]))
    front.T_base_cam = np.stack(poses)
    StoreWriter(path, RunInfo(source="synthetic", input="test_view")).write(ep, "ep0", 0)
    return e2data.open_store(path).episode(0)


def test_markers_for_projections_behind_or_outside(tmp_path):
    ep = _offscreen_store(tmp_path / "off.zarr")
    cam = ep.cameras["front"]
    ov = overlay.camera_overlay(ep, cam)
    assert ov.ee_inside[:4].all() and not ov.ee_inside[4:].any()
    assert (ov.ee_z[4:8] < 0).all() and (ov.ee_z[8:] > 0).all()
    edge = ov.ee_edge()
    on_border = (
        np.isclose(edge[:, 0], 0)
        | np.isclose(edge[:, 0], cam.width - 1)
        | np.isclose(edge[:, 1], 0)
        | np.isclose(edge[:, 1], cam.height - 1)
    )
    assert on_border[4:].all()
    out = tmp_path / "off.rrd"
    res = _cli("view", "episode", 0, "--store", tmp_path / "off.zarr", "--save", out)
    assert res.exit_code == 0, res.output
    rec = Rec(out)
    labels, steps, _ = rec.column(paths.overlay("front", "off_image"), "Points2D:labels")
    pos, _, _ = rec.column(paths.overlay("front", "off_image"), "Points2D:positions")
    ee_pts, _, _ = rec.column(paths.overlay("front", "ee"), "Points2D:positions")
    for t in range(12):
        lab = labels[t] or []
        if t < 4:
            assert "EE behind camera" not in lab and "EE off-image" not in lab and len(ee_pts[t]) == 1
        else:
            assert lab[0] == ("EE behind camera" if t < 8 else "EE off-image") and len(ee_pts[t]) == 0
            np.testing.assert_allclose(pos[t][0], edge[t] + 0.5, atol=1e-4)
    states, steps, _ = rec.column(paths.check("front: ee projects into image"), "StateChange:state")
    assert [s[0] for s in states] == ["ok", "FAIL"] and list(steps) == [0, 4]
    # the snapshot marks it too: no end-effector cross, a red marker on the border
    for t, magenta in ((1, True), (5, False), (9, False)):
        img, tiles = overlay.snapshot(ep, t, ["front"])
        tile = tiles[0]
        region = img[tile.y0 : tile.y0 + tile.height, tile.x0 : tile.x0 + tile.width]
        assert np.all(region == overlay.EE_COLOR, axis=-1).any() == magenta
        if not magenta:
            assert np.all(region == overlay.OFF_COLOR, axis=-1).sum() > 10


# --------------------------------------------------------------------------- store summary, CLI
def test_view_store(metaworld_store, tmp_path):
    out = tmp_path / "store.rrd"
    res = _cli("view", "store", "--store", metaworld_store, "--save", out)
    assert res.exit_code == 0, res.output
    rec = Rec(out)
    s = e2data.open_store(metaworld_store)
    strips, _, _ = rec.column(paths.STORE_EPISODE_PATH, "LineStrips3D:strips")
    assert len(strips) == 2
    for i, ep in enumerate(s):
        np.testing.assert_allclose(np.array(strips[i][0]), ep.ee_pose[:, :3, 3], atol=2e-6)
    rows, eps, _ = _episode_column(rec, paths.camera("corner2"), "Transform3D:translation")
    np.testing.assert_array_equal(eps, [0, 1])
    np.testing.assert_allclose([r[0] for r in rows], [ep.cameras["corner2"].pose[0, :3, 3] for ep in s], atol=2e-6)
    steps, _, _ = _episode_column(rec, f"{paths.STORE_PLOTS}/steps", "Scalars:scalars")
    assert [x[0] for x in steps] == [len(ep) for ep in s]
    fails, _, _ = _episode_column(rec, f"{paths.STORE_PLOTS}/failed_checks", "Scalars:scalars")
    assert [x[0] for x in fails] == [0.0, 0.0]
    (text,), _, _ = rec.column("store_info", "TextDocument:text")
    assert "2 episodes shown" in text[0] and "metaworld (2)" in text[0]
    assert ("3D", "world") in rec.blueprint_views
    res = _cli("view", "store", "--store", metaworld_store, "--where", "source_id LIKE '%00001'", "--save", out)
    assert res.exit_code == 0 and "with 1 episodes of" in " ".join(res.output.split()), res.output
    strips, _, _ = Rec(out).column(paths.STORE_EPISODE_PATH, "LineStrips3D:strips")
    np.testing.assert_allclose(np.array(strips[0][0]), s.episode(1).ee_pose[:, :3, 3], atol=2e-6)


def _episode_column(rec, entity, name):
    rows, eps = [], []
    for is_static, rb in rec.chunks.get("/" + entity, []):
        if name in rb.schema.names and not is_static:
            rows += rb.column(name).to_pylist()
            eps += rb.column("episode").to_pylist()
    order = np.argsort(eps, kind="stable")
    return [rows[i] for i in order], np.array(eps)[order], None


@pytest.mark.parametrize(
    "args,message",
    [
        (["episode", "7"], "episode 7 does not exist: the store"),
        (["episode", "0", "--cameras", "nope"], "--cameras 'nope': expected one of corner, corner2, gripperPOV"),
        (["episode", "0", "--snapshot", "x.png", "--frame", "500"], "--frame 500: expected a step in 0..58"),
        (["episode", "0", "--snapshot", "x.jpg"], "expected a .png file name"),
        (["store", "--episodes", "5:9"], "selects no episode"),
        (["store", "--where", "NOT success"], "selects no episode"),
    ],
)
def test_cli_errors_are_one_line(metaworld_store, tmp_path, args, message):
    res = _cli("view", *args, "--store", metaworld_store, "--save", tmp_path / "x.rrd")
    assert res.exit_code == 1
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "x.rrd").exists()


def test_missing_store_and_no_screen(metaworld_store, tmp_path, monkeypatch):
    res = _cli("view", "episode", "0", "--store", tmp_path / "none.zarr")
    assert res.exit_code == 1 and "no store at" in res.output
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    res = _cli("view", "episode", "0", "--store", metaworld_store)
    assert res.exit_code == 1 and "no screen here" in res.output and "--save FILE.rrd or --serve" in res.output
    assert _cli("view", "episode", "--help").exit_code == 0
    assert "Example: e2data view episode 1" in _cli("view", "episode", "--help").output


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_starts_the_web_viewer(metaworld_store):
    web, grpc = _free_port(), _free_port()
    exe = [sys.executable, "-m", "e2data.cli"]
    proc = subprocess.Popen(
        exe
        + [
            "view",
            "episode",
            "0",
            "--store",
            str(metaworld_store),
            "--serve",
            "--web-port",
            str(web),
            "--grpc-port",
            str(grpc),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        # started with SIGINT ignored, as the children of some test runners' workers are:
        # Ctrl-C must still stop it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        line, t0 = "", time.time()
        while "ready" not in line and time.time() - t0 < 90:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "the command ended early"
        assert "ready" in line and f"http://127.0.0.1:{web}/?url=" in line, line
        page = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10).read().decode()
        assert "Rerun" in page or "rerun" in page
        with socket.create_connection(("127.0.0.1", grpc), timeout=5):
            pass  # the data server listens
    finally:
        proc.send_signal(2)  # Ctrl-C
        try:
            proc.wait(timeout=90)  # on a loaded CI machine the shutdown once took over 20 s
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, proc.stdout.read()[-2000:]


@pytest.mark.skipif(
    not __import__("e2data.viewer.screenshot", fromlist=["x"]).vulkan_available(),
    reason="no Vulkan driver for the headless rerun viewer (apt-get install mesa-vulkan-drivers)",
)
def test_the_viewer_shows_every_view_without_errors(saved, tmp_path):
    """The real rerun viewer (headless) opens the saved recording with the blueprint's views and none of
    them reports an error (a pinhole without resolution next to its K, for one, is reported)."""
    from e2data.viewer.screenshot import open_headless

    rec, ep = saved
    path = tmp_path / "again.rrd"
    assert _cli("view", "episode", 0, "--store", ep.store.path, "--save", path).exit_code == 0
    png = tmp_path / "shot.png"
    views = open_headless(path, png, time_value=20, settle_s=1.5)
    kinds = [v.view_class for v in views]
    assert kinds.count("2D") == 3 and "3D" in kinds and "StateTimeline" in kinds and "TextDocument" in kinds
    assert [(v.name, r) for v in views for r in v.reports] == []
    shot = cv2.imread(str(png))
    assert shot is not None and shot.shape[0] >= 600 and shot.std() > 10
