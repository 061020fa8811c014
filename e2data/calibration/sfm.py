"""One COLMAP (pycolmap 4.x) reconstruction per episode: wrist frames plus a few frames of each fixed camera.

One database per episode, one COLMAP camera per physical camera (PINHOLE, intrinsics from the store, held
fixed unless asked to refine), SIFT on the CPU, matching of wrist frames with their temporal neighbours
(overlap + quadratic overlap) plus every fixed x wrist pair, and incremental mapping. The wrist camera gets
a mask of the pixels that do not change over the episode (gripper fingers and other parts rigidly attached
to the camera), so no feature that moves with the camera enters the model.

Frames: SfM poses are ``T_cam_world`` (world -> camera, OpenCV axes) in COLMAP's arbitrary frame and
scale. Pixel convention: e2data's K puts pixel centres at integer coordinates; COLMAP puts them at +0.5,
so the principal point moves by 0.5 px at the boundary (both ways).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import geometry

SIFT_MAX_FEATURES = 4096
SEQUENTIAL_OVERLAP = 6


@dataclass
class SfmCamera:
    """A physical camera: K (3,3) px in e2data's convention at the stored size (with ``known=False`` only
    its principal point is trusted and K[0,0] is the initial focal length); ``mask`` (H,W) bool,
    True = use the pixel."""

    name: str
    K: np.ndarray
    width: int
    height: int
    wrist: bool = False
    mask: np.ndarray | None = None
    known: bool = True


@dataclass
class SfmView:
    camera: str
    step: int
    image: np.ndarray  # (H,W,3) uint8 RGB

    @property
    def name(self) -> str:
        return f"{self.camera}/{self.step:06d}.png"


@dataclass
class SfmModel:
    """A reconstruction: ``T_cam_world[(camera, step)]`` (4,4) for registered views, per-camera K
    (e2data convention), mean reprojection error (px) and per-view 3D-point counts."""

    T_cam_world: dict[tuple[str, int], np.ndarray]
    K: dict[str, np.ndarray]
    reproj_px: float
    num_points: int
    observations: dict[tuple[str, int], int]
    seed: int
    init_min_tri_angle: float
    seconds: float = 0.0


def static_mask(frames: np.ndarray, threshold: float = 4.0, dilate_px: int = 5) -> np.ndarray | None:
    """(H,W) bool, False where the wrist images hardly change over the episode (parts that move with the
    camera: gripper fingers, the camera's housing). None when nothing or too much would be masked."""
    import cv2

    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]).astype(np.float32)
    static = (grey.std(axis=0) < threshold).astype(np.uint8)
    static = cv2.morphologyEx(static, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    static = cv2.dilate(static, np.ones((2 * dilate_px + 1,) * 2, np.uint8)) > 0
    frac = static.mean()
    if frac < 0.002 or frac > 0.6:
        return None
    return ~static


def _colmap_camera(cam: SfmCamera, camera_id: int):
    import pycolmap

    K = np.asarray(cam.K, dtype=np.float64)
    if cam.known:  # PINHOLE fx, fy, cx, cy
        c = pycolmap.Camera.create_from_model_name(
            camera_id, "PINHOLE", float(K[0, 0]), int(cam.width), int(cam.height)
        )
        c.params = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
    else:  # SIMPLE_PINHOLE f, cx, cy: one focal length (square pixels) to estimate
        c = pycolmap.Camera.create_from_model_name(
            camera_id, "SIMPLE_PINHOLE", float(K[0, 0]), int(cam.width), int(cam.height)
        )
        c.params = [K[0, 0], K[0, 2] + 0.5, K[1, 2] + 0.5]
    c.has_prior_focal_length = bool(cam.known or cam.wrist)
    return c


def _K_from_colmap(cam) -> np.ndarray:
    p = [float(v) for v in cam.params]
    fx, fy, cx, cy = p[:4] if len(p) >= 4 else (p[0], p[0], p[1], p[2])
    return np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])


def _quiet() -> None:
    import pycolmap

    pycolmap.logging.minloglevel = 2  # warnings and errors only
    pycolmap.logging.stderrthreshold = 2


class Database:
    """The COLMAP database of one episode in ``workdir``: images, features and verified matches."""

    def __init__(
        self,
        workdir: str | os.PathLike,
        cameras: dict[str, SfmCamera],
        views: list[SfmView],
        overlap: int = SEQUENTIAL_OVERLAP,
        max_features: int = SIFT_MAX_FEATURES,
    ):
        import cv2
        import pycolmap

        _quiet()
        self.dir = Path(workdir)
        self.images = self.dir / "images"
        self.path = self.dir / "database.db"
        self.cameras, self.views = cameras, views
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        for v in views:
            p = self.images / v.name
            p.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(p), cv2.cvtColor(v.image, cv2.COLOR_RGB2BGR))
        self.camera_ids: dict[str, int] = {}
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = max_features
        extraction.use_gpu = False
        for name, cam in cameras.items():
            names = [v.name for v in views if v.camera == name]
            if not names:
                continue
            with pycolmap.Database.open(str(self.path)) as db:
                cid = db.write_camera(_colmap_camera(cam, 0))
            self.camera_ids[name] = cid
            reader = pycolmap.ImageReaderOptions()
            reader.existing_camera_id = cid
            if cam.mask is not None:
                mpath = self.dir / f"mask-{name}.png"
                cv2.imwrite(str(mpath), cam.mask.astype(np.uint8) * 255)
                reader.camera_mask_path = str(mpath)
            pycolmap.extract_features(
                str(self.path),
                str(self.images),
                image_names=names,
                camera_mode=pycolmap.CameraMode.SINGLE,
                reader_options=reader,
                extraction_options=extraction,
                device=pycolmap.Device.cpu,
            )
        self.timings["extract"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        pairs = self.pairs(overlap)
        pairs_file = self.dir / "pairs.txt"
        pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
        pairing = pycolmap.ImportedPairingOptions()
        pairing.match_list_path = str(pairs_file)
        matching = pycolmap.FeatureMatchingOptions()
        matching.use_gpu = False
        pycolmap.match_image_pairs(
            str(self.path), matching_options=matching, pairing_options=pairing, device=pycolmap.Device.cpu
        )
        self.timings["match"] = time.perf_counter() - t0
        self.num_pairs = len(pairs)

    def pairs(self, overlap: int) -> list[tuple[str, str]]:
        """Wrist frames with their next ``overlap`` frames and with frames 2^k ahead; each fixed frame with
        every other wrist frame."""
        wrist = [v.name for v in self.views if self.cameras[v.camera].wrist]
        fixed = [v.name for v in self.views if not self.cameras[v.camera].wrist]
        out = set()
        n = len(wrist)
        for i in range(n):
            for k in list(range(1, overlap + 1)) + [2**j for j in range(int(np.log2(max(overlap, 1))) + 1, 12)]:
                if i + k < n:
                    out.add((wrist[i], wrist[i + k]))
        out.update((f, w) for f in fixed for w in wrist[::2])
        return sorted(out)

    def set_focal(self, camera: str, f: float) -> None:
        """Replace a camera's focal length (fx = fy = f, px) in the database, e.g. for a focal sweep."""
        import pycolmap

        with pycolmap.Database.open(str(self.path)) as db:
            c = db.read_camera(self.camera_ids[camera])
            p = list(c.params)
            p[0] = float(f)
            if len(p) == 4:  # PINHOLE: fy too
                p[1] = float(f)
            c.params = p
            db.update_camera(c)

    def map(
        self,
        seed: int = 0,
        init_min_tri_angle: float = 16.0,
        refine: tuple[str, ...] = (),
        images: list[str] | None = None,
        out_name: str = "sparse",
    ) -> SfmModel | None:
        """Incremental mapping; intrinsics of cameras not in ``refine`` stay fixed; ``images`` limits the
        reconstruction to those image names (None = all). Returns the largest model, or None when nothing
        was reconstructed."""
        import shutil

        import pycolmap

        t0 = time.perf_counter()
        pycolmap.set_random_seed(int(seed))
        opts = pycolmap.IncrementalPipelineOptions()
        opts.random_seed = int(seed)
        opts.mapper.random_seed = int(seed)
        opts.mapper.init_min_tri_angle = float(init_min_tri_angle)
        opts.min_model_size = 3
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        opts.ba_refine_focal_length = bool(refine)
        opts.constant_cameras = {cid for name, cid in self.camera_ids.items() if name not in refine}
        opts.mapper.abs_pose_refine_focal_length = bool(refine)
        if images is not None:
            opts.image_names = list(images)
        out = self.dir / out_name
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        recs = pycolmap.incremental_mapping(str(self.path), str(self.images), str(out), options=opts)
        if not recs:
            return None
        rec = max(recs.values(), key=lambda r: r.num_reg_images())
        by_id = {cid: name for name, cid in self.camera_ids.items()}
        poses, obs = {}, {}
        for im in rec.images.values():
            if not im.has_pose:
                continue
            cam, step = im.name.split("/")
            key = (cam, int(step.split(".")[0]))
            poses[key] = geometry.as_4x4(im.cam_from_world().matrix())
            obs[key] = int(im.num_points3D)
        K = {by_id[cid]: _K_from_colmap(c) for cid, c in rec.cameras.items() if cid in by_id}
        return SfmModel(
            T_cam_world=poses,
            K=K,
            reproj_px=float(rec.compute_mean_reprojection_error()),
            num_points=int(rec.num_points3D()),
            observations=obs,
            seed=int(seed),
            init_min_tri_angle=float(init_min_tri_angle),
            seconds=time.perf_counter() - t0,
        )
