"""Inverse kinematics: joint positions (T, 22, 3) -> SMPL-22 local rotations + pelvis translation.

Analytic and batched over frames (one pass over the tree, no optimisation loop):

1. Joints with several children (pelvis, spine3): the global rotation is the Kabsch fit of
   the rest offsets of the children onto their observed offsets.
2. Joints with one child: the smallest rotation ("swing") that turns the bone as carried by the
   parent onto the observed bone, so the twist is inherited from the parent and varies smoothly.
3. Hips and shoulders add a twist about the bone so that the knee / elbow bends about its
   anatomical hinge axis (knees about +x, elbows about -+y in the rest frame). The twist is
   faded out as the limb straightens (where the hinge is undefined) and for implausible bends.
4. Leaves (head, feet, wrists) keep the parent's orientation (local identity): joint positions
   say nothing about them.

With a skeleton whose offsets match the data (e.g. joints from FK), FK of the result reproduces
the joints to float precision.
"""
from __future__ import annotations

import numpy as np
import torch

from scenemi.core import rotations as rot
from scenemi.errors import InputError
from scenemi.core.skeleton import CHILDREN, JOINT_INDEX, NUM_JOINTS, PARENTS, Skeleton

# hinge: (joint whose twist is set, child, grandchild, hinge axis in the rest frame)
_HINGES = {
    JOINT_INDEX["l_hip"]: (JOINT_INDEX["l_knee"], JOINT_INDEX["l_ankle"], (1.0, 0.0, 0.0)),
    JOINT_INDEX["r_hip"]: (JOINT_INDEX["r_knee"], JOINT_INDEX["r_ankle"], (1.0, 0.0, 0.0)),
    JOINT_INDEX["l_shoulder"]: (JOINT_INDEX["l_elbow"], JOINT_INDEX["l_wrist"], (0.0, -1.0, 0.0)),
    JOINT_INDEX["r_shoulder"]: (JOINT_INDEX["r_elbow"], JOINT_INDEX["r_wrist"], (0.0, 1.0, 0.0)),
}
# bend (radians, from the rest pose) below which the hinge is ignored, above which fully trusted
_BEND_LO, _BEND_HI = np.deg2rad(5.0), np.deg2rad(20.0)
# twist corrections beyond these (radians) are implausible (a hyper-extended limb, noise): faded out
_TWIST_LO, _TWIST_HI = np.deg2rad(100.0), np.deg2rad(150.0)


def _normalize(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def _kabsch(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Rotation R (T,3,3) minimising sum ||R src_i - dst_i||^2; src (K,3), dst (T,K,3)."""
    H = torch.einsum("ki,tkj->tij", src, dst)  # sum_k src_k dst_k^T
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return V @ D @ U.transpose(-1, -2)


def _axis_angle_rotation(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    return rot.axis_angle_to_matrix(axis * angle[..., None])


def inverse_kinematics(joints, skeleton: Skeleton, hinge_twist: bool = True):
    """Positions -> rotations.

    Args:
        joints: (T, 22, 3) world joint positions (metres), numpy or torch.
        skeleton: rest offsets to solve against (use the subject's bone lengths).
        hinge_twist: apply the knee/elbow hinge twist (step 3 above).
    Returns:
        local_rotmats (T, 22, 3, 3) and transl (T, 3), same array type as ``joints``.
    """
    is_np = isinstance(joints, np.ndarray)
    J = torch.as_tensor(np.asarray(joints, dtype=np.float64) if is_np else joints).to(torch.float64)
    if J.ndim != 3 or J.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(None, f"IK needs joints of shape (T, 22, 3), got {tuple(J.shape)}")
    if not torch.isfinite(J).all():
        raise InputError(None, "IK input joints contain NaN or infinite values")
    T = J.shape[0]
    off = torch.from_numpy(skeleton.offsets).to(J)
    glob: list[torch.Tensor | None] = [None] * NUM_JOINTS
    eye = torch.eye(3, dtype=J.dtype).expand(T, 3, 3)

    for j in range(NUM_JOINTS):  # parents come before children in SMPL order
        kids = CHILDREN[j]
        parent_R = eye if PARENTS[j] < 0 else glob[PARENTS[j]]
        if len(kids) == 0:
            glob[j] = parent_R
        elif len(kids) > 1:
            glob[j] = _kabsch(off[list(kids)], J[:, list(kids)] - J[:, j : j + 1])
        else:
            c = kids[0]
            carried = (parent_R @ off[c])  # (T,3): the bone as the parent holds it
            target = J[:, c] - J[:, j]
            R = rot.rotation_between(carried, target) @ parent_R
            if hinge_twist and j in _HINGES:
                R = _apply_hinge(R, J, j, _HINGES[j], off)
            glob[j] = R

    G = torch.stack(glob, 1)  # (T,22,3,3)
    local = G.clone()
    par = list(PARENTS[1:])
    local[:, 1:] = G[:, par].transpose(-1, -2) @ G[:, 1:]
    transl = J[:, 0].clone()
    if is_np:
        return local.numpy(), transl.numpy()
    return local, transl


def _apply_hinge(R, J, j, hinge, off):
    """Twist joint ``j`` about its bone so that its child's swing happens about the hinge axis."""
    c, g, axis0 = hinge
    d = _normalize(J[:, c] - J[:, j])  # the bone, already in place
    e = _normalize(J[:, g] - J[:, c])  # where the child bone must point
    s0 = _normalize(off[g])
    s = R @ s0  # the child bone as R carries it (before the child's own rotation)
    cross = torch.cross(s, e, dim=-1)
    swing = torch.atan2(cross.norm(dim=-1), (s * e).sum(-1))  # the child's bend from its rest
    a = _normalize(cross)  # the axis the child would bend about
    h0 = torch.tensor(axis0, dtype=R.dtype)
    h = R @ _normalize(h0 - (h0 @ s0) * s0)  # the anatomical hinge, as R carries it

    def perp(v):
        return _normalize(v - (v * d).sum(-1, keepdim=True) * d)

    hp, ap = perp(h), perp(a)
    phi = torch.atan2((torch.cross(hp, ap, dim=-1) * d).sum(-1), (hp * ap).sum(-1))
    w_bend = ((swing - _BEND_LO) / (_BEND_HI - _BEND_LO)).clamp(0.0, 1.0)
    w_twist = ((_TWIST_HI - phi.abs()) / (_TWIST_HI - _TWIST_LO)).clamp(0.0, 1.0)
    return _axis_angle_rotation(d, w_bend * w_twist * phi) @ R


def bone_lengths_from_joints(joints: np.ndarray) -> np.ndarray:
    """Per-bone median lengths (22,) of a positions-only motion ([0] = 0): a subject's skeleton."""
    joints = np.asarray(joints, dtype=np.float64)
    d = joints[:, 1:] - joints[:, list(PARENTS[1:])]
    lengths = np.zeros(NUM_JOINTS)
    lengths[1:] = np.median(np.linalg.norm(d, axis=-1), axis=0)
    return lengths


def fit_skeleton(joints: np.ndarray, iterations: int = 2) -> Skeleton:
    """A subject skeleton from a positions-only motion.

    Bone lengths are the median observed lengths, on the default skeleton's bone directions. The
    children of the branching joints (pelvis: hips and spine; spine3: neck and collars) also get
    their observed layout: their offsets are the median, in the branching joint's own (Kabsch)
    frame, of where they are seen; so IK of the data reproduces the hips and the collars too.
    """
    J = torch.as_tensor(np.asarray(joints, dtype=np.float64))
    sk = Skeleton.from_bone_lengths(bone_lengths_from_joints(joints))
    branching = [j for j in range(NUM_JOINTS) if len(CHILDREN[j]) > 1]
    off = torch.from_numpy(sk.offsets.copy())
    for _ in range(iterations):
        for j in branching:
            kids = list(CHILDREN[j])
            obs = J[:, kids] - J[:, j : j + 1]  # (T,K,3)
            R = _kabsch(off[kids], obs)
            local = torch.einsum("tji,tkj->tki", R, obs)  # R^T obs
            off[kids] = local.median(dim=0).values
    return Skeleton(off.numpy())
