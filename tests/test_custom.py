"""Custom-robot converter on a real simulated UR5e (robosuite 1.4) logged in the UR5 lab layout, plus the same
recordings re-logged in other labs' conventions; spec and calibration parsing errors.

The end-effector check is against the simulator's own segmentation: the converted TCP must project inside the
gripper's pixels in the fixed camera, and the cube must project onto its pixels in the wrist camera (which is
placed through the converted TCP orientation). Each convention is then flipped in the spec to show the check fails.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from e2data import geometry, open_store
from e2data.converters import make_converter
from e2data.converters.camera_info import load_calibration
from e2data.converters.custom import SPECS_DIR
from e2data.converters.custom_spec import load_spec, parse_spec
from e2data.converters.spec_vocabulary import SpecError
from e2data.errors import E2DataError
from e2data.pipeline import run_conversion
from e2data.validate import validate_store

SHIPPED = SPECS_DIR / "ur5_robotiq.yaml"
CUBE_PX = 5.0  # cube centre projection vs the centroid of its visible pixels (wrist camera)


@pytest.fixture(scope="session")
def ur5_root(tmp_path_factory):
    pytest.importorskip("robosuite", reason="the UR5e simulation needs robosuite (the libero extra)")
    import ur5_fixtures

    root = tmp_path_factory.mktemp("ur5") / "recordings"
    ur5_fixtures.write_ur5_recordings(root, episodes=2, steps=20)
    return root


def convert(root, spec, out, **kw):
    conv = make_converter("custom", input=str(root), spec=str(spec), **kw)
    report = run_conversion(conv, str(out))
    return report, open_store(str(out))


def checks(store, root) -> dict:
    """Worst values over all episodes: pose errors vs the simulator, EE-in-gripper fraction, cube pixel error."""
    import ur5_fixtures

    out = {
        "ee_pos": 0.0,
        "ee_rot": 0.0,
        "front_pose": 0.0,
        "wrist_pose": 0.0,
        "front_in_gripper": 1.0,
        "cube_px": 0.0,
        "gripper": 0.0,
        "time": 0.0,
    }
    for i in range(len(store)):
        ep = store.episode(i)
        tr = ur5_fixtures.load_truth(root, Path(ep.metadata["episode_dir"]).name.replace("run_", "episode_"))
        out["ee_pos"] = max(out["ee_pos"], float(np.abs(ep.ee_pose[:, :3, 3] - tr["T_base_tcp"][:, :3, 3]).max()))
        out["ee_rot"] = max(
            out["ee_rot"], float(geometry.rotation_angle(ep.ee_pose[:, :3, :3], tr["T_base_tcp"][:, :3, :3]).max())
        )
        fc, wc = ep.cameras["front"], ep.cameras["wrist"]
        out["front_pose"] = max(out["front_pose"], float(np.abs(fc.pose - tr["T_base_front"]).max()))
        out["wrist_pose"] = max(out["wrist_pose"], float(np.abs(wc.pose - tr["T_base_wrist"]).max()))
        out["gripper"] = max(out["gripper"], float(np.abs(ep.gripper - tr["openness"]).max()))
        out["time"] = max(out["time"], float(np.abs(ep.timestamps - np.arange(len(ep)) / ur5_fixtures.HZ).max()))
        mask_h, mask_w = tr["seg_front_gripper"].shape[1:]
        inside = []
        for t in range(len(ep)):
            m = tr["seg_front_gripper"][t]
            if m.sum() > 50:
                uv, z = geometry.project(fc.K[t], fc.pose[t], ep.ee_pose[t, :3, 3])
                uv = (uv + 0.5) * np.array([mask_w / fc.width, mask_h / fc.height]) - 0.5  # stored size -> mask size
                ys, xs = np.nonzero(m)
                inside.append(bool(z > 0 and xs.min() <= uv[0] <= xs.max() and ys.min() <= uv[1] <= ys.max()))
            c = tr["seg_wrist_cube"][t]
            if c.sum() > 100:
                uv, z = geometry.project(wc.K[t], wc.pose[t], tr["cube"][t])
                ys, xs = np.nonzero(c)
                err = np.linalg.norm(uv - [xs.mean(), ys.mean()]) if z > 0 else np.inf
                out["cube_px"] = max(out["cube_px"], float(err))
        out["front_in_gripper"] = min(out["front_in_gripper"], float(np.mean(inside)))
    return out


def assert_good(c: dict, pose_tol=1e-6):
    assert c["ee_pos"] < pose_tol and c["ee_rot"] < pose_tol, c
    assert c["front_pose"] < pose_tol and c["wrist_pose"] < pose_tol, c
    assert c["front_in_gripper"] == 1.0 and c["cube_px"] < CUBE_PX, c
    assert c["gripper"] < 1e-6 and c["time"] < 1e-6, c


# ----------------------------------------------------------------------------------------- the shipped spec
@pytest.fixture(scope="module")
def ur5_store(ur5_root, tmp_path_factory):
    report, store = convert(ur5_root, "ur5_robotiq", tmp_path_factory.mktemp("ur5out") / "store.zarr")
    assert report.written == 2, report.failed
    return store


def test_shipped_spec_converts_the_ur5_layout(ur5_store, ur5_root):
    import ur5_fixtures

    assert_good(checks(ur5_store, ur5_root), pose_tol=1e-9)
    for i in range(2):
        ep = ur5_store.episode(i)
        tr = ur5_fixtures.load_truth(ur5_root, f"episode_{i:06d}")
        assert ep.robot == "ur5e_robotiq_2f85" and ep.task == "lift_cube" and ep.language == ["pick up the red cube"]
        assert ep.success is True  # from meta.json: the scripted pick lifts the cube
        np.testing.assert_allclose(ep.cameras["front"].K[0], tr["K_front"])
        np.testing.assert_allclose(ep.cameras["wrist"].K[0], tr["K_wrist"])
        nxt = np.minimum(np.arange(len(ep)) + 1, len(ep) - 1)
        np.testing.assert_allclose(ep.ee_pose_cmd, tr["T_base_tcp"][nxt], atol=1e-9)  # action/tcp_pose, same convention
        assert set(np.unique(ep.gripper_cmd)) <= {0.0, 1.0} and ep.gripper_cmd[0] == 1.0 and ep.gripper_cmd[-1] == 0.0
        assert ep.joints.shape == (len(ep), 6)
        assert ep.cameras["front"].calibration["undistorted"] is True
        assert ep.cameras["front"].calibration["distortion_model"] == "plumb_bob"
        assert ep.cameras["wrist"].calibration["undistorted"] is False
        assert ep.cameras["wrist"].wrist and not ep.cameras["front"].wrist
        assert ep.metadata["start_time_s"] == pytest.approx(1712345678.25 + 100 * i)
    assert validate_store(ur5_store, decode_frames="all") == []


def _edge_errors(store, root):
    """Mean |stored - pinhole| and |distorted - pinhole| on the pinhole image's edges (front camera)."""
    import ur5_fixtures

    und, dist = [], []
    for i in range(len(store)):
        ep = store.episode(i)
        tr = ur5_fixtures.load_truth(root, f"episode_{i:06d}")
        frames = ep.cameras["front"].rgb.astype(float)
        for t in range(0, len(ep), 4):
            pin, d = tr["pin_front"][t].astype(float), tr["dist_front"][t].astype(float)
            edges = (
                cv2.dilate(cv2.Canny(tr["pin_front"][t].mean(-1).astype(np.uint8), 40, 120), np.ones((3, 3), np.uint8))
                > 0
            )
            m = edges & (frames[t].sum(-1) > 0) & (d.sum(-1) > 0)
            und.append(np.abs(frames[t] - pin)[m].mean())
            dist.append(np.abs(d - pin)[m].mean())
    return float(np.mean(und)), float(np.mean(dist))


def test_distorted_camera_is_undistorted_to_the_pinhole(ur5_store, ur5_root, tmp_path):
    und, dist = _edge_errors(ur5_store, ur5_root)
    assert und < 0.5 * dist, (und, dist)
    # negative control: the same recordings with the distortion left out of the calibration stay distorted
    root = tmp_path / "nodist"
    shutil.copytree(ur5_root, root, ignore=shutil.ignore_patterns("truth"))
    (root / "truth").symlink_to(ur5_root / "truth")
    cal = yaml.safe_load((root / "calibration" / "front.yaml").read_text())
    cal["distortion_coefficients"]["data"] = [0.0] * 5
    (root / "calibration" / "front.yaml").write_text(yaml.safe_dump(cal))
    _, store = convert(root, SHIPPED, tmp_path / "nodist.zarr")
    und2, dist2 = _edge_errors(store, root)
    assert und2 > 0.9 * dist2, (und2, dist2)
    assert store.episode(0).cameras["front"].calibration["undistorted"] is False


def test_undistort_optimal_new_K(ur5_root, tmp_path):
    """undistort: optimal puts the frames on OpenCV's new K: the stored frame is then the pinhole render mapped
    by the pure intrinsic change K_new K^-1 (same camera pose)."""
    import ur5_fixtures

    spec = yaml.safe_load(SHIPPED.read_text())
    spec["undistort"] = "optimal"
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(spec))
    report, store = convert(ur5_root, p, tmp_path / "o.zarr")
    assert report.written == 2
    cam = store.episode(0).cameras["front"]
    K = load_calibration(ur5_root / "calibration" / "front.yaml", "fixed", load_spec(SHIPPED).frames).K
    assert "optimal" in cam.calibration["new_K"] and not np.allclose(cam.K[0], K)
    tr = ur5_fixtures.load_truth(ur5_root, "episode_000000")
    H = cam.K[0] @ np.linalg.inv(K)
    t = 10
    want = cv2.warpPerspective(tr["pin_front"][t], H, (cam.width, cam.height), flags=cv2.INTER_LINEAR)
    got, dist = cam.frame(t).astype(float), tr["dist_front"][t].astype(float)
    edges = cv2.dilate(cv2.Canny(want.mean(-1).astype(np.uint8), 40, 120), np.ones((3, 3), np.uint8)) > 0
    m = edges & (got.sum(-1) > 0) & (want.sum(-1) > 0) & (dist.sum(-1) > 0)
    assert np.abs(got - want)[m].mean() < 0.5 * np.abs(dist - want)[m].mean()


# ----------------------------------------------------------------------------------------- other conventions
@pytest.fixture(scope="module")
def variants(ur5_root, tmp_path_factory):
    import ur5_fixtures

    base = tmp_path_factory.mktemp("variants")
    out = {}
    for v in ur5_fixtures.POSE_VARIANTS:
        spec = ur5_fixtures.write_variant(ur5_root, base / v, v)
        (base / v / "truth").symlink_to(ur5_root / "truth")
        out[v] = (base / v, spec)
    return out


@pytest.mark.parametrize("variant", ["quat_xyzw", "quat_wxyz", "euler_ZYX_deg", "matrix_mm"])
def test_other_layouts_and_conventions_convert_to_the_same_geometry(variants, variant, tmp_path):
    """NPZ, PNG files resized to half size (K scaled), MP4, ns timestamps, gripper gap in mm, joints in degrees,
    wrist camera calibrated against the flange (tcp_offset), and four pose conventions."""
    root, spec = variants[variant]
    report, store = convert(root, spec, tmp_path / "s.zarr")
    assert report.written == 2, report.failed
    assert_good(checks(store, root))
    cam = store.episode(0).cameras["front"]
    assert (cam.width, cam.height) == (80, 60) and "scaled to 80x60" in cam.calibration["K"]
    assert "inv(T_flange_tcp)" in store.episode(0).cameras["wrist"].calibration["pose"]
    np.testing.assert_allclose(
        np.rad2deg(store.episode(0).joints), np.load(root / "run_000000" / "episode.npz")["q_deg"]
    )
    assert validate_store(store) == []


def _flip(spec_path: Path, tmp_path: Path, edit) -> Path:
    spec = yaml.safe_load(spec_path.read_text())
    edit(spec)
    p = tmp_path / "flipped.yaml"
    p.write_text(yaml.safe_dump(spec))
    return p


FLIPS = {  # name: (variant, spec edit, the check that must fail)
    "quaternion order": ("quat_xyzw", lambda s: s["ee_pose"].update(format="quat_wxyz"), "cube_px"),
    "euler order": ("euler_ZYX_deg", lambda s: s["ee_pose"].update(euler_order="XYZ"), "cube_px"),
    "euler intrinsic vs extrinsic": ("euler_ZYX_deg", lambda s: s["ee_pose"].update(euler_order="zyx"), "cube_px"),
    "angle unit": ("euler_ZYX_deg", lambda s: s["ee_pose"].update(angle_unit="rad"), "cube_px"),
    "position unit": ("matrix_mm", lambda s: s["ee_pose"].update(position_unit="m"), "front_in_gripper"),
    "rotation vector read as euler": (
        "shipped",
        lambda s: s["ee_pose"].update(format="euler", euler_order="xyz"),
        "cube_px",
    ),
    "tcp offset ignored": ("quat_wxyz", lambda s: s["ee_pose"].update(tcp_offset=[0, 0, 0, 0, 0, 0]), "cube_px"),
    "ROS base_link taken as the UR base": (
        "shipped",
        lambda s: s["frames"]["base_link"].update(pose=[0, 0, 0, 0, 0, 0]),
        "front_in_gripper",
    ),
    "fixed camera pose inverted": ("shipped", "invert_front", "front_in_gripper"),
    "gripper direction": ("shipped", lambda s: s["gripper"].update(open=255, closed=0), "gripper"),
    "time unit": ("quat_wxyz", lambda s: s["timestamps"].update(unit="us"), "time"),
}


@pytest.mark.parametrize("flip", list(FLIPS))
def test_flipped_convention_fails_the_check(flip, variants, ur5_root, tmp_path):
    variant, edit, check = FLIPS[flip]
    root, spec = (ur5_root, SHIPPED) if variant == "shipped" else variants[variant]
    if edit == "invert_front":  # a calibration that stores base->camera where camera->base is expected
        root = tmp_path / "inv"
        shutil.copytree(ur5_root, root, ignore=shutil.ignore_patterns("truth"))
        (root / "truth").symlink_to(ur5_root / "truth")
        f = root / "calibration" / "front.yaml"
        cal = yaml.safe_load(f.read_text())
        e = cal.pop("extrinsics")
        T = geometry.pose_from_pos_quat_xyzw(np.array(e["translation"]), np.array(e["rotation_quat_xyzw"]))
        cal["extrinsics"] = {"parent_frame": "base_link", "T_parent_cam": geometry.inv(T).tolist()}
        f.write_text(yaml.safe_dump(cal))
        flipped = spec
    else:
        flipped = _flip(spec, tmp_path, edit)
    report, store = convert(root, flipped, tmp_path / "f.zarr")
    assert report.written == 2, report.failed
    c = checks(store, root)
    bad = {
        "cube_px": c["cube_px"] > 3 * CUBE_PX,
        "front_in_gripper": c["front_in_gripper"] < 0.5,
        "gripper": c["gripper"] > 0.5,
        "time": c["time"] > 1.0,
    }
    assert bad[check], (flip, c)


# ----------------------------------------------------------------------------------------- spec errors
def _spec():
    return yaml.safe_load(SHIPPED.read_text())


SPEC_ERRORS = [
    (
        lambda s: s["ee_pose"].pop("format"),
        "ee_pose.format: expected one of rotvec, quat_xyzw, quat_wxyz, euler, matrix (missing)",
    ),
    (lambda s: s["ee_pose"].update(format="quat"), "ee_pose.format: expected one of rotvec"),
    (lambda s: s["ee_pose"].update(format="euler"), "ee_pose.euler_order: expected a scipy Euler sequence"),
    (lambda s: s["ee_pose"].update(format="euler", euler_order="xyx"), None),
    (lambda s: s["ee_pose"].update(format="euler", euler_order="xYz"), "ee_pose.euler_order: expected 3 letters"),
    (lambda s: s["ee_pose"].update(position_unit="inch"), "ee_pose.position_unit: expected one of m, cm, mm"),
    (
        lambda s: s["ee_pose"].update(format="quat_xyzw"),
        "ee_pose.angle_unit: expected no angle_unit for format quat_xyzw",
    ),
    (lambda s: s["ee_pose"].update(pos_key="x"), "ee_pose.pos_key: expected one of the keys"),
    (lambda s: s.pop("gripper"), "gripper: expected a mapping with key, open, closed (missing)"),
    (lambda s: s["gripper"].update(closed=0), "gripper.closed: expected a value different from open"),
    (lambda s: s["gripper"].update(open="wide"), "gripper.open: expected the raw value when fully open"),
    (lambda s: s["timestamps"].update(unit="min"), "timestamps.unit: expected one of s, ms, us, ns"),
    (lambda s: s["timestamps"].update(rate_hz=10), "timestamps: expected exactly one of key"),
    (lambda s: s["cameras"]["front"].pop("mount"), "cameras.front.mount: expected one of fixed, wrist (missing)"),
    (
        lambda s: s["cameras"]["front"].update(image={"key": "a", "video": "b.mp4"}),
        "cameras.front.image: expected exactly one of key",
    ),
    (
        lambda s: s["cameras"]["front"].pop("calibration"),
        "cameras.front.calibration: expected the camera's calibration YAML",
    ),
    (lambda s: s.update(cameras={}), "cameras: expected a non-empty mapping"),
    (
        lambda s: s["episodes"].update(data="data.csv"),
        "episodes.data: expected an HDF5 (.h5, .hdf5) or NPZ (.npz) file",
    ),
    (
        lambda s: s["frames"].update(base={"pose": [0] * 6}),
        "frames.base: expected a name other than the built-in frames",
    ),
    (
        lambda s: s["frames"]["base_link"].update(pose=[0, 0, 0]),
        "frames.base_link.pose: expected [x, y, z, rx, ry, rz]",
    ),
    (lambda s: s["ee_pose"].update(recorded="flange", tcp_offset=None), "ee_pose.tcp_offset: expected T_flange_tcp"),
    (lambda s: s.update(spec_version=2), "spec_version: expected 1"),
    (lambda s: s.update(robots="x"), "robots: expected one of the keys"),
]


@pytest.mark.parametrize("edit,message", SPEC_ERRORS)
def test_spec_errors_name_the_key(edit, message):
    s = _spec()
    edit(s)
    if message is None:  # valid (proper Euler sequences like xyx are allowed)
        assert parse_spec(s, "robot.yaml").ee_pose.euler_order == "xyx"
        return
    with pytest.raises(SpecError) as exc:
        parse_spec(s, "robot.yaml")
    assert str(exc.value).startswith("robot.yaml: ") and message in str(exc.value), str(exc.value)


def test_shipped_spec_is_valid_and_documented():
    s = load_spec(SHIPPED)
    assert s.ee_pose.format == "rotvec" and s.gripper.open == 0 and s.gripper.closed == 255
    assert set(s.cameras) == {"front", "wrist"} and s.cameras["wrist"].mount == "wrist"
    np.testing.assert_allclose(s.frames["base_link"][:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)


def _camera_yaml(tmp_path, **extra):
    import ur5_fixtures

    d = ur5_fixtures.camera_info(
        "c", np.array([[100.0, 0, 31.5], [0, 101.0, 23.5], [0, 0, 1]]), (64, 48), [0.1, -0.02, 0, 0, 0], extra
    )
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_calibration_formats(tmp_path):
    K = np.array([[100.0, 0, 31.5], [0, 101.0, 23.5], [0, 0, 1]])
    D = [0.1, -0.02, 0.0, 0.0, 0.0]
    T = geometry.pose_from_pos_rotvec(np.array([0.5, 0.1, 0.6]), np.array([2.0, 0.3, 0.1]))
    ref = load_calibration(_camera_yaml(tmp_path, T_base_cam=T.tolist()), "fixed", {})
    np.testing.assert_allclose(ref.K, K)
    np.testing.assert_allclose(ref.D, D)
    assert ref.size == (64, 48) and ref.parent == "base" and ref.distorted
    np.testing.assert_allclose(ref.T_parent_cam, T)
    # ROS 1 `rostopic echo` of CameraInfo, and ROS 2 lowercase fields
    for k, d in (("K", "D"), ("k", "d")):
        p = tmp_path / f"ros_{k}.yaml"
        p.write_text(
            yaml.safe_dump(
                {
                    "width": 64,
                    "height": 48,
                    "distortion_model": "plumb_bob",
                    d: D,
                    k: K.ravel().tolist(),
                    "T_base_cam": T.tolist(),
                }
            )
        )
        c = load_calibration(p, "fixed", {})
        np.testing.assert_allclose(c.K, K)
        np.testing.assert_allclose(c.D, D)
    # OpenCV FileStorage YAML
    p = tmp_path / "cv.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 64)
    fs.write("image_height", 48)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.array(D)[None])
    fs.write("T_base_cam", T)
    fs.release()
    c = load_calibration(p, "fixed", {})
    np.testing.assert_allclose(c.K, K)
    np.testing.assert_allclose(c.D, D)
    np.testing.assert_allclose(c.T_parent_cam, T)
    # extrinsics block with a quaternion and a named frame
    q = geometry.pose_to_pos_quat_xyzw(T)[1]
    frames = {"base_link": geometry.pose_from_pos_rotvec(np.zeros(3), np.array([0, 0, np.pi]))}
    c = load_calibration(
        _camera_yaml(
            tmp_path,
            extrinsics={
                "parent_frame": "base_link",
                "translation": T[:3, 3].tolist(),
                "rotation_quat_xyzw": q.tolist(),
            },
        ),
        "fixed",
        frames,
    )
    assert c.parent == "base_link"
    np.testing.assert_allclose(c.T_parent_cam, T, atol=1e-12)


@pytest.mark.parametrize(
    "extra,mount,message",
    [
        ({}, "fixed", "T_base_cam: expected the camera extrinsic: T_base_cam (camera -> robot base)"),
        (
            {"T_base_cam": np.eye(4).tolist()},
            "wrist",
            "T_base_cam: expected a wrist camera's pose relative to the hand",
        ),
        ({"T_ee_cam": np.eye(4).tolist()}, "fixed", "T_ee_cam: expected a fixed camera's pose relative to the base"),
        ({"T_base_cam": (2 * np.eye(4)).tolist()}, "fixed", "T_base_cam: expected a rigid 4x4 transform"),
        ({"extrinsics": {"parent_frame": "world", "T_parent_cam": np.eye(4).tolist()}}, "fixed", "relative to 'world'"),
        (
            {"extrinsics": {"parent_frame": "base", "translation": [0, 0, 1]}},
            "fixed",
            "extrinsics: expected rotation_quat_xyzw",
        ),
        (
            {"T_base_cam": np.eye(4).tolist(), "camera_matrix": {"rows": 3, "cols": 3, "data": [1, 2, 3]}},
            "fixed",
            "camera_matrix: expected 9 numbers (3x3), got 3",
        ),
        (
            {"T_base_cam": np.eye(4).tolist(), "distortion_model": "kannala"},
            "fixed",
            "distortion_model: expected one of plumb_bob",
        ),
    ],
)
def test_calibration_errors_name_the_key(tmp_path, extra, mount, message):
    p = _camera_yaml(tmp_path, **extra)
    with pytest.raises(SpecError) as exc:
        load_calibration(p, mount, {})
    assert message in str(exc.value) and str(p) in str(exc.value), str(exc.value)


# ----------------------------------------------------------------------------------------- episode errors / CLI
def test_bad_episodes_are_reported_with_the_field(ur5_root, tmp_path):
    import h5py

    root = tmp_path / "bad"
    shutil.copytree(ur5_root, root, ignore=shutil.ignore_patterns("truth"))
    with h5py.File(root / "episode_000000" / "data.h5", "a") as f:
        f["gripper_position"][3] = [0]
        g = f["gripper_position"][()].astype(np.int32)
        g[3] = 400  # outside 0..255
        del f["gripper_position"]
        f["gripper_position"] = g
    with h5py.File(root / "episode_000001" / "data.h5", "a") as f:
        del f["tcp_pose"]
    report, _ = convert(root, SHIPPED, tmp_path / "b.zarr")
    assert report.written == 0
    msgs = dict(report.failed)
    assert "data.h5:gripper_position" in msgs["episode_000000"] and "open=0 and closed=255" in msgs["episode_000000"]
    assert "data.h5:tcp_pose" in msgs["episode_000001"] and "[x, y, z, rx, ry, rz]" in msgs["episode_000001"]
    with pytest.raises(E2DataError, match="stopped: --strict"):
        run_conversion(
            make_converter("custom", input=str(root), spec=str(SHIPPED)), str(tmp_path / "c.zarr"), strict=True
        )


def test_missing_tcp_offset_stops_the_run(variants, tmp_path):
    root, spec = variants["quat_wxyz"]
    p = _flip(spec, tmp_path, lambda s: s["ee_pose"].pop("tcp_offset"))
    with pytest.raises(SpecError, match=r"ee_pose\.tcp_offset: expected T_flange_tcp .*relative to 'tool0'"):
        run_conversion(make_converter("custom", input=str(root), spec=str(p)), str(tmp_path / "x.zarr"))


def test_cli(ur5_root, tmp_path):
    from typer.testing import CliRunner

    from e2data.cli import app

    out = tmp_path / "cli.zarr"
    r = CliRunner().invoke(
        app,
        [
            "convert",
            "custom",
            "--input",
            str(ur5_root),
            "--spec",
            "ur5_robotiq",
            "--out",
            str(out),
            "--instruction",
            "lift the red cube",
        ],
    )
    assert r.exit_code == 0, r.output
    assert open_store(str(out)).episode(1).language == ["lift the red cube"]
    r = CliRunner().invoke(app, ["validate", "--store", str(out), "--decode-frames", "all"])
    assert r.exit_code == 0, r.output
    bad = tmp_path / "bad.yaml"
    s = _spec()
    s["ee_pose"]["format"] = "axis_angle"
    bad.write_text(yaml.safe_dump(s))
    r = CliRunner().invoke(
        app, ["convert", "custom", "--input", str(ur5_root), "--spec", str(bad), "--out", str(tmp_path / "x.zarr")]
    )
    assert (
        r.exit_code == 1
        and "bad.yaml: ee_pose.format: expected one of rotvec" in r.output
        and "Traceback" not in r.output
    )
    r = CliRunner().invoke(app, ["convert", "custom", "--help"])
    assert r.exit_code == 0 and "Example:" in r.output


def test_markup_in_paths_and_messages_prints_verbatim(ur5_root, tmp_path):
    """Folders and episodes named like rich markup ([/], [bold]) convert, and every line naming them is verbatim."""
    from typer.testing import CliRunner

    from e2data.cli import app

    root = tmp_path / "in[/]put [bold]x"
    shutil.copytree(ur5_root, root, ignore=shutil.ignore_patterns("truth"))
    (root / "episode_000000").rename(root / "episode_000000[bold]")
    import h5py

    with h5py.File(root / "episode_000000[bold]" / "data.h5", "a") as f:
        del f["tcp_pose"]  # this episode is skipped with a message naming it
    out = tmp_path / "m[red]x[/red].zarr"
    r = CliRunner().invoke(app, ["convert", "custom", "--input", str(root), "--spec", "ur5_robotiq", "--out", str(out)])
    assert r.exit_code == 3, r.output  # the bad episode reported, the good one after it written
    text = " ".join(r.output.split())
    assert "episode_000000[bold]: data.h5:tcp_pose: (T,6) [x, y, z, rx, ry, rz]" in text, r.output
    assert f"{out}:1episodeswritten" in "".join(r.output.split()) and "Traceback" not in r.output  # (lines wrap)
    assert [e.source_id for e in open_store(str(out))] == ["episode_000001"]


def test_depth_bgr_frame_index_and_attr(ur5_root, variants, tmp_path):
    """Less common spec paths: depth in mm (undistorted with the frames), BGR arrays, a frame_index into a video,
    and the language from an HDF5 attribute."""
    import h5py

    root = tmp_path / "more"
    shutil.copytree(ur5_root, root, ignore=shutil.ignore_patterns("truth"))
    for ep in sorted(root.glob("episode_*")):
        with h5py.File(ep / "data.h5", "a") as f:
            T = len(f["tcp_pose"])
            f["depth/front"] = np.full((T, 120, 160), 1234, np.uint16)
            f["images/wrist_bgr"] = f["images/wrist"][()][..., ::-1]
            f.attrs["instruction"] = "lift the cube from the table"
    spec = _spec()
    spec["cameras"]["front"]["depth"] = {"key": "depth/front", "unit": "mm"}
    spec["cameras"]["wrist"]["image"] = {"key": "images/wrist_bgr"}
    spec["cameras"]["wrist"]["color"] = "bgr"
    spec["language"] = {"attr": "instruction"}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(spec))
    report, store = convert(root, p, tmp_path / "d.zarr")
    assert report.written == 2, report.failed
    ep = store.episode(0)
    d = ep.cameras["front"].depth
    assert np.isclose(d[0, 60, 80], 1.234)  # mm -> metres
    u = np.unique(d)
    assert np.all(np.isclose(u, 1.234) | (u == 0)), u  # nearest-neighbour remap: no blended depths
    with h5py.File(ur5_root / "episode_000000" / "data.h5") as f:
        wrist = f["images/wrist"][()]
    assert np.abs(ep.cameras["wrist"].frame(5).astype(int) - wrist[5]).mean() < 3  # BGR -> RGB (JPEG in the store)
    assert ep.language == ["lift the cube from the table"]
    # frame_index: the wrist video is read through a per-step index (here: every step shows frame 0)
    vroot, vspec = variants["quat_wxyz"]
    root2 = tmp_path / "idx"
    shutil.copytree(vroot, root2, symlinks=True)
    for ep_dir in sorted(root2.glob("run_*")):
        z = dict(np.load(ep_dir / "episode.npz"))
        z["wrist_idx"] = np.zeros(len(z["t_ns"]), np.int64)
        np.savez(ep_dir / "episode.npz", **z)
    p2 = _flip(vspec, tmp_path, lambda s: s["cameras"]["wrist"]["image"].update(frame_index="wrist_idx"))
    report, store = convert(root2, p2, tmp_path / "i.zarr")
    assert report.written == 2, report.failed
    cam = store.episode(0).cameras["wrist"]
    assert np.abs(cam.frame(0).astype(int) - cam.frame(len(cam) - 1).astype(int)).mean() < 1.0
