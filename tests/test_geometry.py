"""Property tests of the geometry core over random poses (hypothesis)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from e2data import geometry

seeds = st.integers(0, 2**32 - 1)


def rand_pose(rng, n=None, scale=1.0):
    shape = () if n is None else (n,)
    R = Rotation.random(int(np.prod(shape)) or 1, random_state=rng).as_matrix().reshape(shape + (3, 3))
    return geometry.make_pose(R, rng.normal(size=shape + (3,)) * scale)


def close(a, b, tol=1e-9):
    np.testing.assert_allclose(a, b, atol=tol, rtol=0)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_rot6d_rows_roundtrip_and_gram_schmidt(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(5, random_state=rng).as_matrix()
    d6 = geometry.rot6d_from_matrix(R)
    close(d6, R[:, :2, :].reshape(5, 6))  # first two ROWS
    close(geometry.matrix_from_rot6d(d6), R)
    noisy = d6 * rng.uniform(0.5, 2.0, size=(5, 1)) + rng.normal(size=(5, 6)) * 1e-3
    M = geometry.matrix_from_rot6d(noisy)
    err, det = geometry.rotation_errors(M)
    assert (err < 1e-12).all() and np.allclose(det, 1)


def test_quaternion_orders():
    rng = np.random.default_rng(2)
    r = Rotation.random(random_state=rng)
    x, y, z, w = r.as_quat()
    p = np.array([0.1, 0.2, 0.3])
    close(geometry.pose_from_pos_quat_wxyz(p, [w, x, y, z])[:3, :3], r.as_matrix())
    close(geometry.pose_from_pos_quat_xyzw(p, [x, y, z, w])[:3, :3], r.as_matrix())
    with pytest.raises(AssertionError):  # the wrong order would be caught
        close(geometry.pose_from_pos_quat_wxyz(p, [x, y, z, w])[:3, :3], r.as_matrix())


def test_euler_xyz_is_extrinsic():
    a, b, c = 0.3, -0.4, 1.1
    R = geometry.pose_from_pos_euler(np.zeros(3), [a, b, c], "xyz")[:3, :3]
    Rx = Rotation.from_rotvec([a, 0, 0]).as_matrix()
    Ry = Rotation.from_rotvec([0, b, 0]).as_matrix()
    Rz = Rotation.from_rotvec([0, 0, c]).as_matrix()
    close(R, Rz @ Ry @ Rx)  # extrinsic x, then y, then z about fixed axes


def test_rotvec_and_inverse():
    rng = np.random.default_rng(3)
    T = geometry.pose_from_pos_rotvec(rng.normal(size=(4, 3)), rng.normal(size=(4, 3)))
    close(T @ geometry.inv(T), np.broadcast_to(np.eye(4), (4, 4, 4)))
    p, rv = geometry.pose_to_pos_rotvec(T)
    close(geometry.pose_from_pos_rotvec(p, rv), T)


def test_opengl_to_opencv_and_projection():
    # A GL camera at z=2 looking down -z at the origin; a point at the origin projects to the centre,
    # a point at +y (world up) projects above the centre (smaller v) in OpenCV pixels.
    T_gl = geometry.make_pose(np.eye(3), [0, 0, 2.0])
    T_cv = geometry.opengl_to_opencv(T_gl)
    K = geometry.K_from_fovy(60, 64, 48)
    uv, z = geometry.project(K, T_cv, np.array([[0, 0, 0.0], [0, 0.2, 0.0], [0.2, 0, 0]]))
    assert (z > 0).all()
    close(uv[0], [31.5, 23.5])
    assert uv[1, 1] < 23.5 and uv[2, 0] > 31.5
    uv_wrong, z_wrong = geometry.project(K, T_gl, np.zeros((1, 3)))
    assert z_wrong[0] < 0  # without the axis change the point would be behind the camera
    close(geometry.opencv_to_opengl(T_cv), T_gl)


def test_extrinsic_3x4_world_to_cam():
    rng = np.random.default_rng(4)
    T_wc = rand_pose(rng)
    ext = geometry.inv(T_wc)[:3]
    close(geometry.world_to_cam_to_cam_to_world(ext), T_wc)
    close(geometry.world_to_cam_to_cam_to_world(geometry.inv(T_wc)), T_wc)


def test_K_scale_pixel_centre_exact():
    K = np.array([[522.4, 0, 653.9], [0, 522.4, 358.8], [0, 0, 1]])
    Ks = geometry.K_scale(K, 0.25, 0.25)
    # the pixel centre (u+0.5) scales exactly: the continuous point u=-0.5 (left image edge) stays the edge
    pt = np.array([100.0, 50.0, 1.0])
    u_big = K @ pt
    u_small = Ks @ pt
    close((u_big[:2] + 0.5) * 0.25 - 0.5, u_small[:2])


def test_rotate_180_keeps_projection_consistent():
    rng = np.random.default_rng(5)
    W, H = 64, 48
    K = geometry.K_from_fovy(50, W, H)
    T = geometry.make_pose(np.eye(3), [0, 0, -2.0])
    p = rng.uniform(-0.3, 0.3, size=(10, 3))
    uv, _ = geometry.project(K, T, p)
    uv2, _ = geometry.project(geometry.K_rotate_180(K, W, H), geometry.rotate_image_180(T), p)
    close(uv2, np.stack([W - 1 - uv[:, 0], H - 1 - uv[:, 1]], axis=1))


@pytest.mark.parametrize("size", [(320, 240), (97, 61)])
def test_K_from_fovy_matches_a_real_mujoco_render(size):
    """A small emissive sphere rendered by MuJoCo: its pixel centroid equals its projection with
    K_from_fovy and mujoco_cam_to_opencv to a small fraction of a pixel (W/2 would be 0.5 px off)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    W, H = size
    p = np.array([0.131, 0.071, -1.0])
    xml = f"""<mujoco><visual><global offwidth="400" offheight="400"/></visual>
    <asset><material name="m" emission="1"/></asset><worldbody>
    <camera name="c" pos="0 0 0" xyaxes="0.9950042 0.0998334 0 -0.0998334 0.9950042 0" fovy="50"/>
    <geom type="sphere" size="{0.006 * 320 / W}" pos="{p[0]} {p[1]} {p[2]}" rgba="1 1 1 1" material="m"/>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    r = mujoco.Renderer(m, H, W)
    r.update_scene(d, camera="c")
    img = r.render().astype(float)[..., 0]
    r.close()
    ys, xs = np.mgrid[0:H, 0:W]
    w = img / img.sum()
    centroid = np.array([(w * xs).sum(), (w * ys).sum()])
    uv, z = geometry.project(
        geometry.K_from_fovy(50, W, H), geometry.mujoco_cam_to_opencv(d.cam_xpos[0], d.cam_xmat[0]), p
    )
    assert z > 0
    assert np.abs(centroid - uv).max() < 0.2, (centroid, uv)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_rigid_check_accepts_poses_and_rejects_each_defect(seed):
    rng = np.random.default_rng(seed)
    T = rand_pose(rng, 6, scale=2.0)
    assert geometry.is_rigid(T).all() and geometry.rigid_problem(T) is None
    assert geometry.is_rigid(T.astype(np.float32)).all()  # float32 storage passes
    defects = {
        "mirror": lambda M: M @ np.diag([1.0, 1.0, -1.0, 1.0]),
        "scale": lambda M: M @ np.diag([1.01, 1.01, 1.01, 1.0]),
        "shear": lambda M: M @ np.array([[1, 0.01, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]),
        "zero": lambda M: np.zeros((4, 4)),
        "bottom row": lambda M: M + np.array([[0, 0, 0, 0]] * 3 + [[0, 0, 0.01, 0]]),
        "nan": lambda M: np.where(np.eye(4, dtype=bool), np.nan, M),
    }
    words = {
        "mirror": "mirror",
        "scale": "orthonormal",
        "shear": "orthonormal",
        "zero": "bottom row",
        "bottom row": "bottom row",
        "nan": "not finite",
    }
    for name, bend in defects.items():
        bad = T.copy()
        bad[3] = bend(T[3])
        ok = geometry.is_rigid(bad)
        assert ok.tolist() == [True, True, True, False, True, True], name
        problem = geometry.rigid_problem(bad)
        assert problem.startswith("at index 3: ") and words[name] in problem, (name, problem)
        assert geometry.rigid_problem(bad[3]) == problem[len("at index 3: ") :]


def test_in_image_is_the_pixel_centre_convention():
    W, H = 64, 48
    # pixel centres are integers: (0,0) and (W-1,H-1) are the corner pixels' centres, +-0.5 their edges
    inside = np.array([[0, 0], [W - 1, H - 1], [-0.5, -0.5], [W - 0.5001, H - 0.5001], [(W - 1) / 2, (H - 1) / 2]])
    outside = np.array([[-0.5001, 0], [0, -0.5001], [W - 0.5, 0], [0, H - 0.5], [np.nan, 1], [np.inf, 1]])
    assert geometry.in_image(inside, W, H).all()
    assert not geometry.in_image(outside, W, H).any()
    # the image centre of K_from_fovy is the centre of that range, so a point on the optical axis is centred
    K = geometry.K_from_fovy(60, W, H)
    lo, hi = np.array([-0.5, -0.5]), np.array([W - 0.5, H - 0.5])
    np.testing.assert_allclose(K[:2, 2], (lo + hi) / 2)


def test_visible_needs_front_and_inside():
    K = geometry.K_from_fovy(60, 64, 48)
    cam = np.eye(4)  # camera at the base origin looking along +z (OpenCV axes)
    pts = np.array([[0, 0, 1.0], [0, 0, -1.0], [10.0, 0, 1.0]])
    assert geometry.visible(K, cam, pts, 64, 48).tolist() == [True, False, False]
