"""Curation transforms: the idle rule, exact K under resize, and 180-degree upright rotation (never a mirror).

Each geometric property is checked so that it fails when the convention is flipped (edge instead of
pixel-centre scaling, a mirror instead of a rotation, an unadjusted principal point)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from synthetic import synthetic_episode

from e2data import geometry as geom
from e2data.converters import transforms


def _dot_image(W, H, u, v):
    img = np.zeros((H, W, 3), dtype=np.uint8)
    img[int(round(v)), int(round(u))] = 255
    return img


def test_idle_rule_removes_long_idle_runs_and_short_kept_runs():
    T = 80
    t = np.arange(T) * 0.1
    q = np.zeros((T, 2))
    moving = np.r_[0:20, 30:34, 50:80]  # 20 moving, 10 still, 4 moving (too short), 16 still, 30 moving
    speed = np.zeros(T)
    speed[moving] = 1.0
    speed = speed * (1 + 0.3 * np.sin(np.arange(T)))  # changing velocity while moving
    q[:, 0] = np.cumsum(speed) * 0.1
    keep = transforms.idle_keep_mask(q, t)
    runs = transforms._runs(keep)
    assert all(b - a >= transforms.MIN_KEPT for a, b in runs)
    assert keep[:19].all() and not keep[22:49].any() and keep[52:].all()
    # a still robot with 6 idle steps (below the run length) keeps them
    q2 = q.copy()
    short = transforms.idle_keep_mask(
        np.concatenate(
            [
                q2[:20],
                np.repeat(q2[19:20], 6, 0),
                q2[19:20] + np.cumsum(np.ones((20, 2)) * 0.1 * (1 + np.arange(20)[:, None] % 3), 0),
            ]
        ),
        np.arange(46) * 0.1,
    )
    assert short.all()


def test_trim_idle_episode_and_droid_keep_ranges():
    ep = synthetic_episode(T=60, seed=1)
    j = ep.joints.copy()
    j[20:40] = j[20]  # the arm stops for 20 steps
    ep.joints = j
    out = transforms.trim_idle(ep)
    assert len(out) < len(ep) and out.metadata["trim_idle"]["removed"] == len(ep) - len(out)
    kept = np.concatenate([np.arange(a, b) for a, b in out.metadata["trim_idle"]["kept_ranges"]])
    np.testing.assert_array_equal(out.ee_pose, ep.ee_pose[kept])
    np.testing.assert_array_equal(out.cameras["front"].rgb, ep.cameras["front"].rgb[kept])
    np.testing.assert_array_equal(out.timestamps, ep.timestamps[kept])
    assert not set(range(22, 39)) & set(kept.tolist())
    droid = synthetic_episode(T=30, seed=2, metadata={"keep_ranges": [[0, 30]]})
    assert transforms.trim_idle(droid) is droid and droid.metadata["trim_idle"]["removed"] == 0


@settings(max_examples=40, deadline=None)
@given(W=st.integers(16, 400), H=st.integers(16, 400), size=st.integers(8, 300))
def test_resized_K_projects_where_the_resized_image_shows_the_point(W, H, size):
    K = np.array([[0.9 * W, 0, 0.47 * (W - 1)], [0, 0.9 * W, 0.53 * (H - 1)], [0, 0, 1.0]])
    nw, nh = transforms.fitted_size(W, H, size)
    K2 = geom.K_scale(K, nw / W, nh / H)
    # pixel-centre exact: the pixel centre u maps to (u + 0.5) * s - 0.5 (cv2.resize's sampling)
    for u, v in ((0.0, 0.0), (W - 1.0, H - 1.0), (W / 3, H / 5)):
        p = np.linalg.solve(K, [u, v, 1.0])
        uv2 = (K2 @ p)[:2]
        assert uv2 == pytest.approx([(u + 0.5) * nw / W - 0.5, (v + 0.5) * nh / H - 0.5], abs=1e-9)


def test_resize_episode_scales_K_exactly_on_real_pixels():
    ep = synthetic_episode(T=3, seed=0, size=(64, 48))
    W, H = 64, 48
    rgb = np.zeros((3, H, W, 3), dtype=np.uint8)
    rgb[:, 8:24, 16:48] = 200  # a block whose centre is at (31.5, 15.5)
    ep.cameras["front"].rgb = rgb
    out = transforms.resize(ep, 32)
    c = out.cameras["front"]
    assert (c.width, c.height) == (32, 24) and c.rgb.shape == (3, 24, 32, 3)
    assert c.calibration["resized"] == {"from": [64, 48], "to": [32, 24], "K": "geometry.K_scale (pixel-centre exact)"}
    ys, xs = np.nonzero(c.rgb[0, :, :, 0] > 100)
    centre = np.array([xs.mean(), ys.mean()])
    p = np.linalg.solve(ep.cameras["front"].K, [31.5, 15.5, 1.0])
    assert (c.K @ p)[:2] == pytest.approx(centre, abs=1e-6)  # (31.5+.5)/2-.5 = 15.5, (15.5+.5)/2-.5 = 7.5
    edge = np.array([31.5 / 2, 15.5 / 2])  # the edge convention (c' = c s) would be half a pixel off
    assert np.abs(edge - centre).max() > 0.2


@settings(max_examples=30, deadline=None)
@given(u=st.floats(0, 63), v=st.floats(0, 47), z=st.floats(0.3, 5.0))
def test_upright_rotation_projects_points_onto_the_rotated_image(u, v, z):
    W, H = 64, 48
    ep = synthetic_episode(T=2, seed=0, size=(W, H), cams=("front",))
    c = ep.cameras["front"]
    c.rgb = np.stack([_dot_image(W, H, u, v)] * 2)
    K, T = np.asarray(c.K, dtype=np.float64), np.asarray(c.T_base_cam)
    p_cam = z * np.linalg.solve(K, [u, v, 1.0])
    p_base = (T @ np.r_[p_cam, 1.0])[:3]
    r = transforms.rotate_camera_180(c)
    uv2, z2 = geom.project(r.K, r.T_base_cam, p_base)
    assert z2 == pytest.approx(z) and uv2 == pytest.approx([W - 1 - u, H - 1 - v], abs=1e-6)
    ys, xs = np.nonzero(r.rgb[0, :, :, 0])
    assert (xs[0], ys[0]) == (W - 1 - int(round(u)), H - 1 - int(round(v)))  # the image shows it there
    R = np.asarray(r.T_base_cam)[:3, :3]
    assert np.linalg.det(R) == pytest.approx(1.0)  # a rotation, never a mirror
    np.testing.assert_allclose(R[:, 2], np.asarray(T)[:3, 2])  # about the optical axis


def test_upright_turns_only_upside_down_cameras():
    ep = synthetic_episode(T=2, seed=0, cams=("front", "wrist"))
    front = ep.cameras["front"]
    assert not transforms.upside_down(front.T_base_cam)
    ep.cameras["front"] = transforms.rotate_camera_180(front)  # now upside down: "down" points up
    assert transforms.upside_down(ep.cameras["front"].T_base_cam)
    out = transforms.upright(ep)
    assert out.metadata["upright"] == ["front"] and "upright" in out.cameras["front"].calibration
    np.testing.assert_allclose(out.cameras["front"].T_base_cam, front.T_base_cam)
    np.testing.assert_allclose(out.cameras["front"].K, front.K)
    np.testing.assert_array_equal(out.cameras["front"].rgb, front.rgb)
