import itertools

import numpy as np
import pytest
import torch

from scenemi.core import rotations as r


def random_rotmats(rng, n):
    aa = rng.normal(size=(n, 3))
    return r.axis_angle_to_matrix(aa)


def test_matrices_are_rotations(rng):
    R = random_rotmats(rng, 500)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, np.pi / 2, np.pi - 1e-6, np.pi])
def test_axis_angle_round_trip_edge_angles(rng, angle):
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    aa = axis * angle
    R = r.axis_angle_to_matrix(aa)
    aa2 = r.matrix_to_axis_angle(R)
    # near pi the axis sign is ambiguous: compare matrices
    assert np.allclose(r.axis_angle_to_matrix(aa2), R, atol=1e-9)
    assert np.allclose(np.linalg.norm(aa2, axis=1), angle, atol=1e-6)
    if angle < 3.0:
        assert np.allclose(aa2, aa, atol=1e-8)


def test_quaternion_round_trip(rng):
    R = random_rotmats(rng, 300)
    q = r.matrix_to_quaternion(R)
    assert np.allclose(np.linalg.norm(q, axis=1), 1)
    assert (q[:, 0] >= 0).all()
    assert np.allclose(r.quaternion_to_matrix(q), R, atol=1e-12)
    aa = r.quaternion_to_axis_angle(q)
    assert np.allclose(r.axis_angle_to_quaternion(aa), q, atol=1e-10)


def test_rot6d_round_trip_and_gram_schmidt(rng):
    R = random_rotmats(rng, 300)
    d6 = r.matrix_to_rot6d(R)
    assert d6.shape == (300, 6)
    assert np.allclose(d6[:, :3], R[:, :, 0]) and np.allclose(d6[:, 3:], R[:, :, 1])
    assert np.allclose(r.rot6d_to_matrix(d6), R, atol=1e-12)
    noisy = d6 + rng.normal(scale=0.05, size=d6.shape)
    Rn = r.rot6d_to_matrix(noisy)
    assert np.allclose(Rn @ np.swapaxes(Rn, -1, -2), np.eye(3), atol=1e-10)


def test_axis_angle_gradient_finite_at_zero():
    aa = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    r.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()


@pytest.mark.parametrize("order", ["".join(p) for p in itertools.permutations("XYZ")])
def test_euler_round_trip_including_gimbal_lock(rng, order):
    a = rng.uniform(-1.5, 1.5, (200, 3))
    R = r.euler_to_matrix(a, order)
    assert np.allclose(r.euler_to_matrix(r.matrix_to_euler(R, order), order), R, atol=1e-12)
    a[:, 1] = np.pi / 2
    R = r.euler_to_matrix(a, order)
    assert np.allclose(r.euler_to_matrix(r.matrix_to_euler(R, order), order), R, atol=1e-9)


def test_euler_is_intrinsic_product():
    R = r.euler_to_matrix(np.array([0.3, 0.2, 0.1]), "ZXY")
    Rz = r.euler_to_matrix(np.array([0.3, 0, 0]), "ZXY")
    Rx = r.euler_to_matrix(np.array([0.2]), "X")
    Ry = r.euler_to_matrix(np.array([0.1]), "Y")
    assert np.allclose(R, Rz @ Rx @ Ry)


def test_rotation_between_including_opposite(rng):
    a = rng.normal(size=(100, 3))
    b = rng.normal(size=(100, 3))
    b[:10] = -a[:10]
    b[10:20] = a[10:20] * 3.0
    R = r.rotation_between(a, b)
    an = a / np.linalg.norm(a, axis=1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=1, keepdims=True)
    assert np.allclose((R @ an[..., None])[..., 0], bn, atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[10:20], np.eye(3), atol=1e-9)  # already aligned: identity
