"""The vectorised target chunks (all cameras and steps in one call) against a step-by-step reference.

The reference is the paper's equation "D design stable" written out one (camera, step, future step) at a
time with general matrix inverses: ``[R_{c<-e} t_{e<-e*}, rot6d(R_{c<-e*} R_{e<-c}), gripper]``.
"""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from e2data import action_spaces, geometry, targets


def rand_poses(rng, n):
    return geometry.make_pose(Rotation.random(n, random_state=rng).as_matrix(), rng.normal(size=(n, 3)))


def reference(cams, ee, grip, spec):
    C, T = cams.shape[:2]
    out = np.zeros((C, T, spec.horizon, 10))
    for c in range(C):
        for t in range(T):
            for k in range(spec.horizon):
                f = min(t + (k + 1) * spec.stride, T - 1)
                T_ce, T_e_ef = np.linalg.inv(cams[c, t]) @ ee[t], np.linalg.inv(ee[t]) @ ee[f]
                R = (np.linalg.inv(cams[c, t]) @ ee[f])[:3, :3] @ (np.linalg.inv(ee[t]) @ cams[c, t])[:3, :3]
                out[c, t, k] = np.concatenate([T_ce[:3, :3] @ T_e_ef[:3, 3], R[:2].ravel(), [2 * grip[f] - 1]])
    return out


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.integers(1, 12), st.integers(1, 5), st.integers(1, 3))
def test_all_cameras_at_once_match_the_step_by_step_reference(seed, C, T, H, stride):
    rng = np.random.default_rng(seed)
    cams, ee, grip = rand_poses(rng, C * T).reshape(C, T, 4, 4), rand_poses(rng, T), rng.uniform(size=T)
    spec = targets.TargetSpec(horizon=H, stride=stride)
    ref = reference(cams, ee, grip, spec)
    future, mask = targets.future_indices(T, spec)
    pose = action_spaces.encode(cams[:, :, None], ee[:, None], ee[future])  # float64, every camera at once
    np.testing.assert_allclose(pose, ref[..., :9], rtol=0, atol=1e-12)
    np.testing.assert_allclose(action_spaces.encode_steps(cams, ee, ee[future]), ref[..., :9], rtol=0, atol=1e-12)
    for space in action_spaces.ACTION_SPACES.values():  # every space's per-step form is its encoder over H
        np.testing.assert_allclose(
            space.encode_steps(cams, ee, ee[future]),
            space.encode(cams[:, :, None], ee[:, None], ee[future]),
            rtol=0,
            atol=1e-12,
        )
    some = rng.permutation(T)[: max(1, T // 2)]  # a subset of steps, in any order (the loader's longer horizons)
    np.testing.assert_allclose(targets.chunk(cams, ee, grip, spec, steps=some)[0], ref[:, some], rtol=0, atol=1e-6)
    y, m = targets.chunk(cams, ee, grip, spec)
    assert y.shape == (C, T, H, 10) and y.dtype == np.float32 and (m == mask).all()
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-6)  # float32 storage of O(1) numbers
    for c in range(C):  # the stacked call is exactly the per-camera one
        np.testing.assert_array_equal(targets.compute_targets(cams[c], ee, grip, spec), y[c])
