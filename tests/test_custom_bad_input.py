"""Bad input to `convert custom` is refused at conversion, with one short line naming the file, key and
expectation: non-rigid poses, mirrored TCP offsets, NaN distortion, skewed K, absurd positions, text
timestamps, non-standard JSON, YAML alias bombs and paths that leave --input.

The recordings are small NPZ episodes written here in the layout docs/sources/custom.md describes (a camera looking
at the workspace, a UR-style rotation-vector TCP pose); nothing is simulated, so every case runs in seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from e2data import geometry, open_store
from e2data.converters import make_converter
from e2data.converters.spec_vocabulary import SpecError
from e2data.pipeline import run_conversion

T, W, H = 5, 64, 48
K = [[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]]


def _look_at(eye, target) -> np.ndarray:
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return geometry.make_pose(np.stack([x, np.cross(z, x), z], axis=1), eye)


def _spec(**changes) -> dict:
    spec = {
        "spec_version": 1,
        "robot": "test_arm",
        "episodes": {"glob": "episode_*", "data": "data.npz", "meta": "meta.json"},
        "timestamps": {"key": "timestamps", "unit": "s"},
        "ee_pose": {"key": "tcp_pose", "format": "rotvec"},
        "gripper": {"key": "gripper", "open": 0, "closed": 1},
        "language": {"value": "pick up the block"},
        "cameras": {"front": {"image": {"key": "front"}, "calibration": "calibration/front.yaml", "mount": "fixed"}},
    }
    for path, value in changes.items():
        d = spec
        *parents, last = path.split(".")
        for k in parents:
            d = d[k]
        d[last] = value
    return spec


def _camera(root: Path, **changes) -> None:
    cam = {
        "image_width": W,
        "image_height": H,
        "camera_matrix": {"rows": 3, "cols": 3, "data": sum(K, [])},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5},
        "T_base_cam": _look_at([1.2, 0.0, 0.6], [0.4, 0.0, 0.1]).tolist(),
    }
    cam.update(changes)
    (root / "calibration").mkdir(parents=True, exist_ok=True)
    (root / "calibration" / "front.yaml").write_text(yaml.safe_dump(cam))


def _episode(root: Path, name: str = "episode_000", meta: str = '{"task": "pick"}', **arrays) -> None:
    d = root / name
    d.mkdir(parents=True)
    data = {
        "tcp_pose": np.column_stack(
            [np.linspace(0.35, 0.45, T), np.zeros(T), np.full(T, 0.2), np.tile([np.pi, 0.0, 0.0], (T, 1))]
        ),
        "gripper": np.linspace(0.0, 1.0, T),
        "timestamps": np.arange(T) / 10.0,
        "front": np.full((T, H, W, 3), 128, np.uint8),
    }
    data.update(arrays)
    np.savez(d / "data.npz", **data)
    (d / "meta.json").write_text(meta)


def _write(tmp_path: Path, spec: dict | str | None = None, camera: dict | None = None, **episode) -> tuple[Path, Path]:
    root = tmp_path / "recordings"
    _camera(root, **(camera or {}))
    _episode(root, **episode)
    path = tmp_path / "specs" / "spec.yaml"  # the spec's folder is next to --input, not above it
    path.parent.mkdir(exist_ok=True)
    path.write_text(spec if isinstance(spec, str) else yaml.safe_dump(spec or _spec()))
    return root, path


def _convert(root, spec, out):
    return run_conversion(make_converter("custom", input=str(root), spec=str(spec)), str(out))


def _matrix_poses(edit) -> np.ndarray:
    P = np.tile(geometry.pose_from_pos_rotvec(np.array([0.4, 0.0, 0.2]), np.array([np.pi, 0, 0])), (T, 1, 1))
    P[2] = edit(P[2].copy())
    return P.reshape(T, 16)


def test_the_good_recording_converts(tmp_path):
    root, spec = _write(tmp_path)
    report = _convert(root, spec, tmp_path / "s.zarr")
    assert report.written == 1, report.failed


NON_RIGID = {
    "scaled": lambda M: np.diag([2.0, 2.0, 2.0, 1.0]) @ M,
    "mirrored": lambda M: M @ np.diag([1.0, 1.0, -1.0, 1.0]),
    "sheared": lambda M: M @ np.array([[1.0, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    "zero": lambda M: np.zeros((4, 4)),
    "bad bottom row": lambda M: M + np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0.1, 0, 0, 0]]),
}


@pytest.mark.parametrize("kind", list(NON_RIGID))
def test_non_rigid_poses_in_the_data_are_refused(tmp_path, kind):
    spec = _spec(**{"ee_pose": {"key": "pose", "format": "matrix"}})
    root, spec_path = _write(tmp_path, spec, pose=_matrix_poses(NON_RIGID[kind]))
    report = _convert(root, spec_path, tmp_path / "s.zarr")
    assert report.written == 0
    ((key, msg),) = report.failed
    assert "data.npz:pose" in msg and "rigid 4x4" in msg and "at index 2" in msg, msg


@pytest.mark.parametrize("kind", list(NON_RIGID))
def test_non_rigid_camera_poses_stop_the_run(tmp_path, kind):
    good = _look_at([1.2, 0.0, 0.6], [0.4, 0.0, 0.1])
    root, spec = _write(tmp_path, camera={"T_base_cam": NON_RIGID[kind](good).tolist()})
    with pytest.raises(SpecError) as exc:
        _convert(root, spec, tmp_path / "s.zarr")
    assert "front.yaml: T_base_cam: expected a rigid 4x4" in str(exc.value), str(exc.value)


def test_a_mirrored_tcp_offset_is_refused(tmp_path):
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    mirrored[2, 3] = 0.15
    root, spec = _write(tmp_path, _spec(**{"ee_pose.tcp_offset": mirrored.tolist(), "ee_pose.recorded": "flange"}))
    with pytest.raises(SpecError, match=r"ee_pose.tcp_offset: expected a rigid 4x4 .*mirror"):
        make_converter("custom", input=str(root), spec=str(spec))


def test_nan_distortion_is_refused_and_no_store_json_holds_nan(tmp_path):
    root, spec = _write(tmp_path, camera={"distortion_coefficients": [0.1, float("nan"), 0, 0, 0]})
    with pytest.raises(SpecError, match="distortion_coefficients: expected finite distortion coefficients"):
        _convert(root, spec, tmp_path / "s.zarr")
    # NaN in an episode's own metadata (json.loads accepts it) is refused too: attributes stay standard JSON
    root, spec = _write(tmp_path / "b", meta='{"task": "pick", "score": NaN}')
    report = _convert(root, spec, tmp_path / "b.zarr")
    assert report.written == 0 and "metadata: standard JSON values" in report.failed[0][1]
    for f in (tmp_path / "b.zarr").rglob("zarr.json"):
        json.loads(f.read_text(), parse_constant=lambda c: pytest.fail(f"{f} holds {c}"))


@pytest.mark.parametrize(
    "K_bad,message",
    [
        ([[60.0, 2.0, 31.5], [0, 60, 23.5], [0, 0, 1]], "skew K[0,1] = 2"),
        ([[60.0, 0, 31.5], [1.5, 60, 23.5], [0, 0, 1]], "skew K[0,1] = 0, K[1,0] = 1.5"),
        ([[60.0, 0, 31.5], [0, -60, 23.5], [0, 0, 1]], "focal lengths"),
        ([[60.0, 0, 310.0], [0, 60, 23.5], [0, 0, 1]], "principal point (310, 23.5) outside the 64x48 image"),
    ],
)
def test_skewed_or_broken_K_is_refused(tmp_path, K_bad, message):
    root, spec = _write(tmp_path, camera={"camera_matrix": sum(K_bad, [])})
    with pytest.raises(SpecError) as exc:
        _convert(root, spec, tmp_path / "s.zarr")
    assert "camera_matrix: expected a pinhole K" in str(exc.value) and message in str(exc.value), str(exc.value)


def test_absurd_positions_are_refused(tmp_path):
    tcp = np.column_stack([np.full(T, 1e200), np.zeros((T, 2)), np.tile([np.pi, 0.0, 0.0], (T, 1))])
    root, spec = _write(tmp_path, tcp_pose=tcp)
    report = _convert(root, spec, tmp_path / "s.zarr")
    assert report.written == 0 and "data.npz:tcp_pose: positions within 1000 m" in report.failed[0][1], report.failed


def test_text_timestamps_name_the_key(tmp_path):
    root, spec = _write(tmp_path, timestamps=np.array(["0.0", "0.1", "0.2", "0.3", "0.4"]))
    report = _convert(root, spec, tmp_path / "s.zarr")
    assert report.written == 0
    msg = report.failed[0][1]
    assert "data.npz:timestamps" in msg and "numeric timestamps in s" in msg, msg


BOMB = (
    "\n".join(
        ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
        + [f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")]
    )
    + "\n"
)


def test_a_billion_laughs_spec_fails_fast_with_a_short_line(tmp_path):
    assert len(BOMB) < 400  # 9 levels of 9 aliases: 9**9 = 387 million strings once expanded
    root, spec = _write(tmp_path, spec=BOMB)
    with pytest.raises(SpecError) as exc:
        make_converter("custom", input=str(root), spec=str(spec))
    assert len(str(exc.value)) < 200 and "aliases expand" in str(exc.value), str(exc.value)[:300]
    # the same bound protects calibration files
    (root / "calibration" / "front.yaml").write_text(BOMB)
    _, spec = _write(tmp_path / "b")
    with pytest.raises(SpecError, match="aliases expand"):
        _convert(root, spec, tmp_path / "s.zarr")


@pytest.mark.parametrize(
    "key,value",
    [
        ("cameras.front.calibration", "../../../../../../etc/passwd"),
        ("episodes.glob", "../*"),
        ("episodes.data", "../../outside.npz"),
        ("episodes.meta", "../../../meta.json"),
        ("cameras.front.image", {"files": "../../*.png"}),
    ],
)
def test_spec_paths_stay_inside_the_input_and_spec_folders(tmp_path, key, value):
    root, spec = _write(tmp_path, _spec(**{key: value}))
    with pytest.raises(SpecError) as exc:
        make_converter("custom", input=str(root), spec=str(spec))
    assert "expected a path inside --input" in str(exc.value) or "expected a pattern relative" in str(exc.value)
    assert key.rsplit(".", 1)[0] in str(exc.value), str(exc.value)


def test_an_explicit_absolute_calibration_path_is_allowed(tmp_path):
    elsewhere = tmp_path / "lab_calibrations"
    _camera(elsewhere)
    root, spec = _write(tmp_path, _spec(**{"cameras.front.calibration": str(elsewhere / "calibration" / "front.yaml")}))
    report = _convert(root, spec, tmp_path / "s.zarr")
    assert report.written == 1, report.failed
    assert (
        open_store(str(tmp_path / "s.zarr")).episode(0).cameras["front"].calibration["file"].startswith(str(elsewhere))
    )
