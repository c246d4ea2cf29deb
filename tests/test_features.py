import numpy as np

from scenemi.core import features as F
from scenemi.core import rotations as r
from scenemi.core.skeleton import JOINT_INDEX, MIRROR, NUM_JOINTS, Skeleton, fk_numpy


def motion(rng, T=40):
    R = r.axis_angle_to_matrix(rng.normal(scale=0.4, size=(T, NUM_JOINTS, 3)))
    tr = rng.normal(size=(T, 3))
    sk = Skeleton.default()
    return R, tr, sk, fk_numpy(R, tr, sk)


def test_feature_is_201_and_round_trips(rng):
    R, tr, sk, J = motion(rng)
    x = F.encode(R, tr, J)
    assert x.shape == (40, 201) and F.FEATURE_DIM == 201
    assert np.allclose(x[:, F.SL_TRANSL], tr) and np.allclose(x[:, F.SL_JOINTS].reshape(40, 22, 3), J)
    R2, t2, J2 = F.decode(x)
    assert np.allclose(R2, R, atol=1e-12) and np.allclose(t2, tr) and np.allclose(J2, J)
    _, _, J3 = F.decode(x, sk.offsets)  # positions re-derived by FK
    assert np.allclose(J3, J, atol=1e-12)


def test_shape_feature_of_default_skeleton():
    sk = Skeleton.default()
    b = F.shape_feature(sk)
    assert b.shape == (7,)
    rest = sk.rest_joints()
    assert np.isclose(b[1], np.linalg.norm(rest[JOINT_INDEX["l_shoulder"]] - rest[JOINT_INDEX["r_shoulder"]]))
    assert np.isclose(b[2], 0.14)  # hip width of the default skeleton
    # scaling the skeleton scales b
    assert np.allclose(F.shape_feature(Skeleton(sk.offsets * 1.1)), 1.1 * b)


def test_canonicalize_puts_root_above_origin_facing_plus_y(rng):
    R, tr, sk, J = motion(rng)
    (Rc, tc, Jc), (M, t) = F.canonicalize(R, tr, J, frame=0)
    assert np.allclose(tc[0, :2], 0) and np.isclose(tc[0, 2], tr[0, 2])
    assert np.isclose(F.heading_angle(Rc[0, 0]), np.pi / 2)
    assert np.allclose(fk_numpy(Rc, tc, sk), Jc, atol=1e-12)  # rigid: still consistent
    # inverse brings it back
    Ri, ti, Ji = F.apply_transform(*F.invert_transform(M, t), Rc, tc, Jc)
    assert np.allclose(Ri, R) and np.allclose(ti, tr) and np.allclose(Ji, J)


def test_mirror_swaps_sides_and_flips_x(rng):
    R, tr, sk, J = motion(rng)
    Rm, tm, skm = F.mirror(R, tr, sk)
    Jm = fk_numpy(Rm, tm, skm)
    assert np.allclose(Jm, J[:, list(MIRROR)] * [-1, 1, 1], atol=1e-12)
    assert np.allclose(np.linalg.det(Rm), 1.0)
