import numpy as np
import pytest

from scenemi.core import rotations as r
from scenemi.core.baselines import interpolate, noisy_keys
from scenemi.errors import InputError
from scenemi.core.motion import Motion
from scenemi.core.skeleton import NUM_JOINTS, Skeleton


def motion(rng, T=31):
    L = r.axis_angle_to_matrix(rng.normal(scale=0.4, size=(T, NUM_JOINTS, 3)))
    return Motion(L, rng.normal(size=(T, 3)), Skeleton.default())


def test_interpolation_meets_keys_and_is_halfway_between(rng):
    m = motion(rng)
    keys = [0, 10, 30]
    out = interpolate(m, keys)
    assert np.allclose(out.local_rotmats[keys], m.local_rotmats[keys], atol=1e-9)
    assert np.allclose(out.transl[5], 0.5 * (m.transl[0] + m.transl[10]))
    # halfway rotation: the same angle to both keys
    Rm, R0, R1 = out.local_rotmats[5, 3], m.local_rotmats[0, 3], m.local_rotmats[10, 3]
    a0 = np.linalg.norm(r.matrix_to_axis_angle(R0.T @ Rm))
    a1 = np.linalg.norm(r.matrix_to_axis_angle(Rm.T @ R1))
    assert np.isclose(a0, a1, atol=1e-6)


def test_interpolation_of_a_constant_velocity_root_is_exact(rng):
    m = motion(rng)
    m.transl[:] = np.arange(len(m))[:, None] * [0.03, 0.0, 0.0]
    out = interpolate(m, [0, 15, 30])
    assert np.allclose(out.transl, m.transl)


def test_interpolation_needs_two_keys(rng):
    with pytest.raises(InputError, match="at least two keys"):
        interpolate(motion(rng), [3])


def test_noisy_keys_have_the_level_and_clean_ends(rng):
    m = motion(rng, 301)
    keys = np.arange(0, 301, 3)
    n = noisy_keys(m, keys, level=1.0, seed=0)
    inner = keys[1:-1]
    d = np.linalg.norm(n.transl[inner] - m.transl[inner], axis=-1)
    assert 0.01 < np.sqrt((d ** 2).mean() / 3) < 0.0125 * 1.2  # per-axis std ~ 1 cm
    ang = np.degrees(np.linalg.norm(r.matrix_to_axis_angle(
        np.swapaxes(m.local_rotmats[inner], -1, -2) @ n.local_rotmats[inner]), axis=-1))
    assert 1.3 < ang.mean() < 1.9  # |N(0, 1 deg) in 3D| has mean 1.6 deg
    assert np.allclose(n.transl[[0, 300]], m.transl[[0, 300]])
    others = np.setdiff1d(np.arange(301), inner)
    assert np.allclose(n.local_rotmats[others], m.local_rotmats[others])
