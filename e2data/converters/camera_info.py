"""Camera calibration files: OpenCV/ROS ``camera_info`` YAML (ROS ``camera_calibration`` format, a ``rostopic echo``
of CameraInfo with K/D/width/height (ROS 1) or k/d (ROS 2), or an OpenCV FileStorage YAML), plus the camera's
extrinsic (``T_base_cam``, ``T_ee_cam`` or ``extrinsics: {parent_frame, ...}``).

Frames and units: K in pixels at the calibrated image size, camera axes OpenCV (x right, y down, z forward;
the ROS optical frame), ``T_parent_cam`` camera -> parent in metres. ``undistort_maps``/``undistort_frames``
take a calibrated camera's distorted frames to a pinhole image (OpenCV remap; the fisheye model for
``equidistant``), for every source that reads these files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import geometry
from .spec_vocabulary import (
    BASE_FRAMES,
    EE_FRAMES,
    FLANGE_FRAMES,
    Section,
    SpecError,
    load_yaml,
    read_text,
    rigid_value,
    spec_error,
)

MAX_IMAGE_SIDE = 1 << 15  # pixels; larger is not a camera image
DISTORTION_MODELS = {
    "plumb_bob": (4, 5, 8, 12, 14),
    "rational_polynomial": (8, 12, 14),
    "equidistant": (4,),
    "fisheye": (4,),
    "none": (0,),
}


@dataclass
class Calibration:
    """One camera's calibration: K (3,3) px at ``size`` (W,H), distortion, and the extrinsic.

    ``T_parent_cam`` maps camera (OpenCV axes) -> ``parent`` ('base', a named frame of the spec, 'ee' or 'flange').
    """

    path: str
    K: np.ndarray
    size: tuple[int, int]
    distortion_model: str
    D: np.ndarray
    parent: str
    T_parent_cam: np.ndarray

    @property
    def distorted(self) -> bool:
        return bool(np.any(np.abs(self.D) > 0))


def _matrix(v, src: str, key: str, shape: tuple[int, int]) -> np.ndarray:
    """A {rows, cols, data} block, a flat list or nested lists -> array of ``shape``."""
    if isinstance(v, dict):
        if "data" not in v:
            raise spec_error(src, key, "{rows, cols, data: [...]}")
        v = v["data"]
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise spec_error(src, key, f"numbers forming a {shape[0]}x{shape[1]} matrix") from None
    if a.size != shape[0] * shape[1]:
        raise spec_error(src, key, f"{shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), got {a.size}")
    return a.reshape(shape)


def _load_yaml_like(p: Path) -> dict:
    text = read_text(p, str(p))
    if text.lstrip().startswith("%YAML:1.0") or "!!opencv-matrix" in text:
        import cv2

        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        out: dict = {}
        for k in fs.root().keys():
            n = fs.getNode(k)
            if n.isMap():  # !!opencv-matrix
                m = n.mat()
                out[k] = None if m is None else m.tolist()
            elif n.isSeq():
                out[k] = [n.at(i).real() for i in range(n.size())]
            elif n.isInt():
                out[k] = int(n.real())
            elif n.isReal():
                out[k] = n.real()
            elif n.isString():
                out[k] = n.string()
        fs.release()
        return out
    d = load_yaml(text, str(p))
    if not isinstance(d, dict):
        raise SpecError(f"{p}: expected a camera_info mapping (image_width, image_height, camera_matrix, ...)")
    return d


def load_calibration(path: str | Path, mount: str, frames: dict[str, np.ndarray]) -> Calibration:
    """Read an OpenCV/ROS camera_info YAML (ROS camera_calibration format, a ``rostopic echo`` of CameraInfo
    with K/D/width/height (ROS 1) or k/d (ROS 2), or an OpenCV FileStorage YAML) plus the extrinsic.

    Extrinsic keys: ``T_base_cam`` (fixed cameras: camera -> robot base), ``T_ee_cam`` (wrist cameras: camera ->
    the recorded end-effector frame), or ``extrinsics: {parent_frame, T_parent_cam | translation +
    rotation_quat_xyzw | rotation_rotvec}``; camera axes are OpenCV (optical frame).
    """
    p = Path(path)
    src = str(p)
    if not p.is_file():
        raise SpecError(f"{src}: calibration file not found (spec cameras.<name>.calibration, relative to --input)")
    d = _load_yaml_like(p)

    def first(*keys):
        for k in keys:
            if d.get(k) is not None:
                return k, d[k]
        return None, None

    kk, Kv = first("camera_matrix", "K", "k")
    if Kv is None:
        raise spec_error(
            src, "camera_matrix", "the 3x3 intrinsics (camera_matrix: {rows: 3, cols: 3, data: [...]}, or K / k)"
        )
    K = _matrix(Kv, src, kk, (3, 3))
    wk, W = first("image_width", "width")
    hk, H = first("image_height", "height")
    if (
        isinstance(W, bool)
        or isinstance(H, bool)
        or not isinstance(W, (int, float))
        or not isinstance(H, (int, float))
        or not (0 < W <= MAX_IMAGE_SIDE and 0 < H <= MAX_IMAGE_SIDE)
        or W != int(W)
        or H != int(H)
    ):
        raise spec_error(
            src, "image_width, image_height", f"the calibrated image size in whole pixels (1..{MAX_IMAGE_SIDE})"
        )
    problem = geometry.pinhole_problem(K, int(W), int(H))
    if problem:
        raise spec_error(src, kk, f"{geometry.PINHOLE_EXPECTED} for the {int(W)}x{int(H)} image; {problem}", K.tolist())
    model = d.get("distortion_model") or "plumb_bob"
    if model not in DISTORTION_MODELS:
        raise spec_error(src, "distortion_model", f"one of {', '.join(DISTORTION_MODELS)}", model)
    dk, Dv = first("distortion_coefficients", "D", "d")
    if Dv is None:
        D = np.zeros(0 if model == "none" else DISTORTION_MODELS[model][0])
    else:
        try:
            D = np.asarray(Dv["data"] if isinstance(Dv, dict) else Dv, dtype=np.float64).ravel()
        except (TypeError, ValueError, KeyError):
            raise spec_error(src, dk, f"a list of numbers (the {model} coefficients)", Dv) from None
        if len(D) not in DISTORTION_MODELS[model] and not (len(D) == 0):
            raise spec_error(
                src, dk, f"{' or '.join(map(str, DISTORTION_MODELS[model]))} coefficients for {model}", len(D)
            )
        if not np.all(np.isfinite(D)):
            raise spec_error(src, dk, "finite distortion coefficients (no NaN or infinity)", D.tolist())
    parent, T = _extrinsic(d, src, mount, frames)
    return Calibration(path=src, K=K, size=(int(W), int(H)), distortion_model=model, D=D, parent=parent, T_parent_cam=T)


def _extrinsic(d: dict, src: str, mount: str, frames: dict) -> tuple[str, np.ndarray]:
    fixed_names = BASE_FRAMES + tuple(frames)
    wrist_names = EE_FRAMES + FLANGE_FRAMES
    if d.get("T_base_cam") is not None:
        parent, T = "base", rigid_value(_matrix(d["T_base_cam"], src, "T_base_cam", (4, 4)), src, "T_base_cam")
    elif d.get("T_ee_cam") is not None:
        parent, T = "ee", rigid_value(_matrix(d["T_ee_cam"], src, "T_ee_cam", (4, 4)), src, "T_ee_cam")
    elif d.get("extrinsics") is not None:
        e = Section(
            d["extrinsics"],
            src,
            "extrinsics",
            (
                "parent_frame",
                "child_frame",
                "T_parent_cam",
                "translation",
                "rotation_quat_xyzw",
                "rotation_rotvec",
                "eye_on_hand",
            ),
        )
        parent = e.str_("parent_frame", "the frame the camera pose is given in", required=True)
        if e.get("T_parent_cam") is not None:
            T = rigid_value(
                _matrix(e.get("T_parent_cam"), src, "extrinsics.T_parent_cam", (4, 4)), src, "extrinsics.T_parent_cam"
            )
        else:
            t = _matrix(
                e.req("translation", "[x, y, z] metres (or T_parent_cam)"), src, "extrinsics.translation", (1, 3)
            )[0]
            if e.get("rotation_quat_xyzw") is not None:
                q = _matrix(e.get("rotation_quat_xyzw"), src, "extrinsics.rotation_quat_xyzw", (1, 4))[0]
                if not abs(np.linalg.norm(q) - 1) <= 1e-3:
                    raise spec_error(
                        src,
                        "extrinsics.rotation_quat_xyzw",
                        "a unit quaternion [qx, qy, qz, qw]",
                        e.get("rotation_quat_xyzw"),
                    )
                T = rigid_value(geometry.pose_from_pos_quat_xyzw(t, q), src, "extrinsics.translation")
            elif e.get("rotation_rotvec") is not None:
                r = _matrix(e.get("rotation_rotvec"), src, "extrinsics.rotation_rotvec", (1, 3))[0]
                T = rigid_value(geometry.pose_from_pos_rotvec(t, r), src, "extrinsics.translation")
            else:
                raise spec_error(
                    src, "extrinsics", "rotation_quat_xyzw [qx, qy, qz, qw] or rotation_rotvec [rx, ry, rz] (missing)"
                )
    else:
        want = "T_base_cam (camera -> robot base)" if mount == "fixed" else "T_ee_cam (camera -> end-effector)"
        raise spec_error(
            src, want.split()[0], f"the camera extrinsic: {want}, or extrinsics: {{parent_frame, ...}} (missing)"
        )
    if mount == "fixed" and parent not in fixed_names:
        raise spec_error(
            src,
            "extrinsics.parent_frame" if parent not in ("ee",) else "T_ee_cam",
            f"a fixed camera's pose relative to the base ({', '.join(fixed_names)}); "
            f"this one is relative to {parent!r} (set mount: wrist for a camera on the hand)",
        )
    if mount == "wrist" and parent not in wrist_names:
        raise spec_error(
            src,
            "T_base_cam" if parent == "base" else "extrinsics.parent_frame",
            f"a wrist camera's pose relative to the hand ({', '.join(wrist_names)}); "
            f"this one is relative to {parent!r} (set mount: fixed for a camera that does not move with the hand)",
        )
    return parent, T


def undistort_maps(calib: Calibration, size: tuple[int, int], K: np.ndarray, mode: str):
    """Remap tables (map_x, map_y) that take a distorted image of ``size`` to a pinhole image with ``K_new``;
    returns (map_x, map_y, K_new). ``K`` is the intrinsics at ``size``."""
    import cv2

    W, H = size
    D = calib.D.astype(np.float64)
    if calib.distortion_model in ("equidistant", "fisheye"):
        newK = (
            K.copy()
            if mode == "same_K"
            else cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, D[:4], (W, H), np.eye(3), balance=0.0)
        )
        mx, my = cv2.fisheye.initUndistortRectifyMap(K, D[:4], np.eye(3), newK, (W, H), cv2.CV_32FC1)
    else:
        newK = K.copy() if mode == "same_K" else cv2.getOptimalNewCameraMatrix(K, D, (W, H), 0.0, (W, H))[0]
        mx, my = cv2.initUndistortRectifyMap(K, D, None, newK, (W, H), cv2.CV_32FC1)
    return mx, my, np.asarray(newK, dtype=np.float64)


def undistort_frames(frames: np.ndarray, mx, my, nearest: bool = False) -> np.ndarray:
    import cv2

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return np.stack([cv2.remap(f, mx, my, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0) for f in frames])
