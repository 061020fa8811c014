"""Property tests of the seed paper's action spaces over random poses (hypothesis): decode(encode(x)) = x in
every space, invariance of y_r under a change of base frame and an end-effector rotation, equivariance of the
decoders, and the paper's formula."""

import numpy as np
from hypothesis import given, settings
from scipy.spatial.transform import Rotation
from test_geometry import close, rand_pose, seeds

from e2data import action_spaces, geometry


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_decode_encode_roundtrip(seed):
    rng = np.random.default_rng(seed)
    cam, ee, fut = rand_pose(rng, 8), rand_pose(rng, 8), rand_pose(rng, 8)
    y = action_spaces.encode(cam, ee, fut)
    assert y.shape == (8, 9)
    close(action_spaces.decode(cam, ee, y), fut)
    for space in action_spaces.ACTION_SPACES.values():
        close(space.decode(cam, ee, space.encode(cam, ee, fut)), fut)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_targets_invariant_to_base_frame_and_ee_rotation(seed):
    rng = np.random.default_rng(seed)
    cam, ee, fut = rand_pose(rng, 4), rand_pose(rng, 4), rand_pose(rng, 4)
    g = rand_pose(rng)  # change of base frame: T_b'b
    y = action_spaces.encode(cam, ee, fut)
    close(action_spaces.encode(g @ cam, g @ ee, g @ fut), y)
    # rotate the end-effector frame definition: T_e e' = pure rotation, applied to current and future
    h = geometry.make_pose(Rotation.random(random_state=rng).as_matrix(), np.zeros(3))
    close(action_spaces.encode(cam, ee @ h, fut @ h), y)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_decoder_equivariance(seed):
    rng = np.random.default_rng(seed)
    cam, ee = rand_pose(rng, 4), rand_pose(rng, 4)
    y = action_spaces.encode(cam, ee, rand_pose(rng, 4))
    g = rand_pose(rng)
    close(
        action_spaces.decode(g @ cam, g @ ee, y), g @ action_spaces.decode(cam, ee, y)
    )  # D_r(g.m, y) = g.D_r(m, y), base changes
    h = geometry.make_pose(Rotation.random(random_state=rng).as_matrix(), np.zeros(3))
    close(action_spaces.decode(cam, ee @ h, y), action_spaces.decode(cam, ee, y) @ h)  # ee frame rotations
    # the full variant is equivariant to both, including any rigid ee change
    yf = action_spaces.encode_full(cam, ee, rand_pose(rng, 4))
    close(action_spaces.decode_full(g @ cam, g @ ee, yf), g @ action_spaces.decode_full(cam, ee, yf))


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_pure_ee_translation_breaks_stable_decoder_but_not_full(seed):
    rng = np.random.default_rng(seed)
    cam, ee = rand_pose(rng), rand_pose(rng)
    h = geometry.make_pose(np.eye(3), rng.normal(size=3) * 0.2 + 0.1)  # pure ee translation T_e e'
    # a target with a real rotation, so the lever arm matters
    fut = ee @ geometry.make_pose(
        Rotation.from_rotvec(rng.normal(size=3) * 0.5 + 0.3).as_matrix(), rng.normal(size=3) * 0.05
    )
    y = action_spaces.encode(cam, ee, fut)
    lhs, rhs = action_spaces.decode(cam, ee @ h, y), action_spaces.decode(cam, ee, y) @ h
    assert np.abs(lhs - rhs).max() > 1e-4  # D_r is not equivariant to pure ee translations (the paper says so)
    yf = action_spaces.encode_full(cam, ee, fut)
    close(action_spaces.decode_full(cam, ee @ h, yf), action_spaces.decode_full(cam, ee, yf) @ h)


def test_target_ignores_camera_translation():
    rng = np.random.default_rng(0)
    cam, ee, fut = rand_pose(rng, 3), rand_pose(rng, 3), rand_pose(rng, 3)
    moved = cam.copy()
    moved[:, :3, 3] += 5.0
    close(action_spaces.encode(moved, ee, fut), action_spaces.encode(cam, ee, fut))


def test_target_matches_paper_formula():
    rng = np.random.default_rng(1)
    cam, ee, fut = rand_pose(rng), rand_pose(rng), rand_pose(rng)
    T_ce, T_ee_fut = geometry.inv(cam) @ ee, geometry.inv(ee) @ fut
    R_c_efut = (geometry.inv(cam) @ fut)[:3, :3]
    R_e_c = (geometry.inv(ee) @ cam)[:3, :3]
    y = action_spaces.encode(cam, ee, fut)
    close(y[:3], T_ce[:3, :3] @ T_ee_fut[:3, 3])  # R_{c<-e} t_{e<-e*}
    close(geometry.matrix_from_rot6d(y[3:]), R_c_efut @ R_e_c)  # R_{c<-e*} R_{e<-c}
