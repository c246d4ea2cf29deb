"""The SceneMI per-frame motion feature (201-D), the body-shape feature b (7-D) and the
canonicalisation of a window.

Feature layout (paper Sec. 3.1, "Motion and Shape Representation"):

=========  =====  ======================================================
slice      dims   content
=========  =====  ======================================================
0:3        3      root (pelvis) translation gamma, world frame
3:9        6      root orientation phi, 6D (first two matrix columns)
9:135      126    local rotations psi of joints 1..21, 6D each
135:201    66     global positions J of the 22 joints (incl. the root)
=========  =====  ======================================================
"""
from __future__ import annotations

import numpy as np
import torch

from scenemi.core import rotations as rot
from scenemi.core.skeleton import JOINT_INDEX, NUM_JOINTS, Skeleton, forward_kinematics

FEATURE_DIM = 201
SL_TRANSL = slice(0, 3)
SL_ROOT6D = slice(3, 9)
SL_LOCAL6D = slice(9, 135)
SL_JOINTS = slice(135, 201)

# b: distances between representative joint pairs on the rest skeleton; limbs averaged over sides
SHAPE_PAIRS = (
    (("pelvis", "head"),),
    (("l_shoulder", "r_shoulder"),),
    (("l_hip", "r_hip"),),
    (("l_shoulder", "l_elbow"), ("r_shoulder", "r_elbow")),  # upper arm
    (("l_elbow", "l_wrist"), ("r_elbow", "r_wrist")),  # forearm
    (("l_hip", "l_knee"), ("r_hip", "r_knee")),  # thigh
    (("l_knee", "l_ankle"), ("r_knee", "r_ankle")),  # shin
)
SHAPE_NAMES = ("pelvis_head", "shoulder_width", "hip_width", "upper_arm", "forearm", "thigh", "shin")
SHAPE_DIM = len(SHAPE_PAIRS)
# forward direction of the body in the canonical (SMPL rest) frame, and the world heading we align it to
BODY_FORWARD = np.array([0.0, 0.0, 1.0])
CANONICAL_HEADING = np.array([0.0, 1.0, 0.0])


def shape_feature(skeleton: Skeleton) -> np.ndarray:
    rest = skeleton.rest_joints()
    out = np.empty(SHAPE_DIM)
    for k, pairs in enumerate(SHAPE_PAIRS):
        out[k] = np.mean([np.linalg.norm(rest[JOINT_INDEX[a]] - rest[JOINT_INDEX[b]]) for a, b in pairs])
    return out


def encode(local_rotmats, transl, joints):
    """(..., 22, 3, 3), (..., 3), (..., 22, 3) -> (..., 201), any leading dims (frames, batch).
    Works on numpy or torch."""
    lead = tuple(transl.shape[:-1])
    d6 = rot.matrix_to_rot6d(local_rotmats)  # (..., 22, 6)
    parts = [transl, d6[..., 0, :], d6[..., 1:, :].reshape(lead + (126,)), joints.reshape(lead + (66,))]
    return np.concatenate(parts, -1) if isinstance(transl, np.ndarray) else torch.cat(parts, -1)


def decode(x, offsets=None):
    """(..., 201) -> local_rotmats (...,22,3,3), transl (...,3), joints (...,22,3).

    ``joints`` are the feature's own positions, or FK of its rotations when ``offsets`` is given
    (the way a generated feature is made consistent).
    """
    is_np = isinstance(x, np.ndarray)
    xt = torch.as_tensor(x)
    lead = xt.shape[:-1]
    transl = xt[..., SL_TRANSL]
    d6 = torch.cat([xt[..., SL_ROOT6D], xt[..., SL_LOCAL6D]], -1).reshape(lead + (NUM_JOINTS, 6))
    R = rot.rot6d_to_matrix(d6)
    if offsets is None:
        joints = xt[..., SL_JOINTS].reshape(lead + (NUM_JOINTS, 3))
    else:
        joints, _ = forward_kinematics(R, transl, torch.as_tensor(offsets))
    if is_np:
        return R.numpy(), transl.numpy(), joints.numpy()
    return R, transl, joints


def heading_angle(root_rotmat: np.ndarray) -> np.ndarray:
    """Yaw (radians, about world z, from +x) of the body's forward direction; (...,3,3) -> (...)."""
    f = root_rotmat @ BODY_FORWARD
    return np.arctan2(f[..., 1], f[..., 0])


def _rz(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def canonical_transform(local_rotmats: np.ndarray, transl: np.ndarray, frame: int = 0):
    """The rigid map (R (3,3) about z, t (3,)) that puts ``frame``'s pelvis above the origin
    (height kept) and turns its heading to +y: ``p_canonical = R @ p + t``."""
    yaw = heading_angle(local_rotmats[frame, 0])
    R = _rz(np.arctan2(CANONICAL_HEADING[1], CANONICAL_HEADING[0]) - yaw)
    p0 = transl[frame].copy()
    p0[2] = 0.0
    return R, -R @ p0


def apply_transform(R: np.ndarray, t: np.ndarray, local_rotmats, transl, joints=None):
    """Apply ``p -> R p + t`` to a motion: the root rotation, the translation and the joints."""
    L = local_rotmats.copy()
    L[:, 0] = R @ local_rotmats[:, 0]
    out = (L, transl @ R.T + t)
    if joints is not None:
        out = out + (joints @ R.T + t,)
    return out


def invert_transform(R: np.ndarray, t: np.ndarray):
    return R.T, -R.T @ t


def canonicalize(local_rotmats, transl, joints=None, frame: int = 0):
    """Canonicalise a window; returns the transformed arrays and (R, t) to undo it with
    ``apply_transform(*invert_transform(R, t), ...)``."""
    R, t = canonical_transform(local_rotmats, transl, frame)
    return apply_transform(R, t, local_rotmats, transl, joints), (R, t)


def mirror(local_rotmats, transl, skeleton: Skeleton):
    """Left/right mirror of a world motion across the world x = 0 plane (an augmentation).

    Positions flip x; rotations are conjugated by the reflections (world x-flip outside, canonical
    x-flip inside, since the rest frame's +x is the body's left) and joints swap sides.
    """
    from scenemi.core.skeleton import MIRROR

    Sw = np.diag([-1.0, 1.0, 1.0])  # world reflection (x)
    Sc = np.diag([-1.0, 1.0, 1.0])  # canonical reflection (left <-> right)
    L = local_rotmats[:, list(MIRROR)].copy()
    L[:, 0] = Sw @ L[:, 0] @ Sc
    L[:, 1:] = Sc @ L[:, 1:] @ Sc
    tr = transl * np.array([-1.0, 1.0, 1.0])
    return L, tr, skeleton.mirrored()


def decode_batched(x: torch.Tensor):
    """(..., 201) -> rotations (..., 22, 3, 3), root translation (..., 3): :func:`decode` without
    the joints."""
    R, transl, _ = decode(x)
    return R, transl
