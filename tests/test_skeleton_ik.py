import numpy as np
import pytest
import torch

from scenemi.core import rotations as r
from scenemi.errors import InputError
from scenemi.core.ik import fit_skeleton, inverse_kinematics
from scenemi.core.skeleton import (JOINT_INDEX, JOINT_NAMES, MIRROR, NUM_JOINTS, PARENTS, Skeleton,
                              fk_numpy, forward_kinematics)


def random_motion(rng, T=200, scale=0.4):
    R = r.axis_angle_to_matrix(rng.normal(scale=scale, size=(T, NUM_JOINTS, 3)))
    return R, rng.normal(size=(T, 3))


def test_tree_is_smpl22():
    assert len(JOINT_NAMES) == NUM_JOINTS == 22
    assert JOINT_NAMES[:3] == ("pelvis", "l_hip", "r_hip") and JOINT_NAMES[-1] == "r_wrist"
    assert all(p < j for j, p in enumerate(PARENTS))
    assert JOINT_NAMES[MIRROR[JOINT_INDEX["l_wrist"]]] == "r_wrist"


def test_default_skeleton_is_adult_and_left_is_plus_x():
    sk = Skeleton.default()
    assert 1.6 < sk.height() < 1.8
    rest = sk.rest_joints()
    for name in JOINT_NAMES:
        if name.startswith("l_"):
            assert rest[JOINT_INDEX[name], 0] > 0, name
    assert rest[JOINT_INDEX["head"], 1] > 0.5 and rest[JOINT_INDEX["l_ankle"], 1] < -0.8


def test_fk_identity_is_rest_pose():
    sk = Skeleton.default()
    T = 3
    R = np.broadcast_to(np.eye(3), (T, NUM_JOINTS, 3, 3))
    J = fk_numpy(R, np.zeros((T, 3)), sk)
    assert np.allclose(J, sk.rest_joints())


def test_fk_matches_between_torch_batch_shapes(rng):
    sk = Skeleton.default()
    R, tr = random_motion(rng, 12)
    J = fk_numpy(R, tr, sk)
    Jt, G = forward_kinematics(torch.from_numpy(R).reshape(3, 4, 22, 3, 3), torch.from_numpy(tr).reshape(3, 4, 3),
                               torch.from_numpy(sk.offsets))
    assert np.allclose(Jt.reshape(12, 22, 3).numpy(), J)
    # bone lengths are preserved
    d = np.linalg.norm(J[:, 1:] - J[:, list(PARENTS[1:])], axis=-1)
    assert np.allclose(d, sk.bone_lengths[1:])


def test_ik_of_fk_recovers_joints_within_1mm(rng):
    sk = Skeleton.default()
    R, tr = random_motion(rng)
    J = fk_numpy(R, tr, sk)
    L, t2 = inverse_kinematics(J, sk)
    assert np.abs(fk_numpy(L, t2, sk) - J).max() < 1e-3
    assert np.abs(fk_numpy(L, t2, sk) - J).max() < 1e-9  # analytic: float precision in fact


def test_ik_on_a_subject_skeleton_fitted_from_positions(rng):
    off = Skeleton.default().offsets * rng.uniform(0.85, 1.15, (22, 1)) + rng.normal(scale=0.015, size=(22, 3))
    off[0] = 0
    true = Skeleton(off)
    R, tr = random_motion(rng, 150, 0.3)
    J = fk_numpy(R, tr, true)
    fitted = fit_skeleton(J)
    assert np.allclose(fitted.bone_lengths, true.bone_lengths, atol=1e-6)
    L, t2 = inverse_kinematics(J, fitted)
    assert np.abs(fk_numpy(L, t2, fitted) - J).max() < 1e-6


def test_ik_recovers_rotations_of_hinged_limbs():
    # a bent knee and elbow about their anatomical hinge: IK gives back exactly those rotations
    sk = Skeleton.default()
    R = np.broadcast_to(np.eye(3), (1, NUM_JOINTS, 3, 3)).copy()
    R[0, JOINT_INDEX["l_knee"]] = r.axis_angle_to_matrix(np.array([1.2, 0, 0]))
    R[0, JOINT_INDEX["l_elbow"]] = r.axis_angle_to_matrix(np.array([0, -1.0, 0]))
    R[0, JOINT_INDEX["l_hip"]] = r.axis_angle_to_matrix(np.array([-0.8, 0, 0]))
    J = fk_numpy(R, np.zeros((1, 3)), sk)
    L, _ = inverse_kinematics(J, sk)
    for name in ("l_hip", "l_knee", "l_elbow"):
        i = JOINT_INDEX[name]
        err = np.degrees(np.linalg.norm(r.matrix_to_axis_angle(L[0, i].T @ R[0, i])))
        assert err < 3.0, (name, err)  # the rest limbs are not perfectly straight: nearly exact


def test_ik_is_smooth_in_time():
    # a leg straightening and bending again: rotations change continuously (no twist flips)
    sk = Skeleton.default()
    T = 60
    R = np.broadcast_to(np.eye(3), (T, NUM_JOINTS, 3, 3)).copy()
    bend = 1.2 * np.abs(np.sin(np.linspace(0, 2 * np.pi, T)))
    R[:, JOINT_INDEX["r_knee"]] = r.axis_angle_to_matrix(np.stack([bend, 0 * bend, 0 * bend], -1))
    R[:, 0] = r.axis_angle_to_matrix(np.array([np.pi / 2, 0, 0]))
    J = fk_numpy(R, np.zeros((T, 3)), sk)
    L, _ = inverse_kinematics(J, sk)
    def step_deg(A):
        d = np.swapaxes(A[:-1], -1, -2) @ A[1:]
        return np.degrees(np.linalg.norm(r.matrix_to_axis_angle(d), axis=-1)).max(0)

    # no joint turns faster than in the true motion (plus 1 degree a frame): no twist pops
    assert (step_deg(L) <= step_deg(R) + 1.0).all()


def test_ik_bad_input():
    sk = Skeleton.default()
    with pytest.raises(InputError, match=r"\(T, 22, 3\)"):
        inverse_kinematics(np.zeros((5, 21, 3)), sk)
    J = np.zeros((5, 22, 3))
    J[2, 3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        inverse_kinematics(J, sk)


def test_skeleton_rejects_bad_offsets():
    with pytest.raises(ValueError):
        Skeleton(np.zeros((21, 3)))
