"""The SMPL 22-joint kinematic tree, a default adult skeleton, and forward kinematics.

Rest pose frame ("canonical", as SMPL's template): y up, the body faces +z, its left side is +x;
T-pose; metres; the pelvis joint at the origin. ``global_orient`` carries the body from this frame
into the world (z up), exactly as SMPL's global orientation does in AMASS, PROX or HuMoR: an
upright person facing world +y has ``global_orient = Rz(180 deg) @ Rx(90 deg)``.

``transl`` in this project is the world position of the pelvis joint. SMPL itself adds the
shape-dependent pelvis location J0(beta) to its ``transl``; to drive a real SMPL body use
``transl_smpl = transl - J0(beta)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from scenemi.core import rotations as rot

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle",
    "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder",
    "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
)
NUM_JOINTS = 22
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
JOINT_INDEX = {n: i for i, n in enumerate(JOINT_NAMES)}
# left <-> right permutation, for mirroring
MIRROR: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("l_", "#").replace("r_", "l_").replace("#", "r_")] if n[:2] in ("l_", "r_") else i
    for i, n in enumerate(JOINT_NAMES)
)
CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c, p in enumerate(PARENTS) if p == j) for j in range(NUM_JOINTS)
)
FOOT_JOINTS = (JOINT_INDEX["l_foot"], JOINT_INDEX["r_foot"])      # SMPL "foot" = toe base
ANKLE_JOINTS = (JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"])

# Default adult rest joint positions (canonical frame, metres), symmetric, about 1.70 m tall,
# proportions after the SMPL neutral template.
_DEFAULT_REST = {
    "pelvis": (0.0, 0.0, 0.0),
    "l_hip": (0.07, -0.09, 0.0),
    "spine1": (0.0, 0.11, -0.02),
    "l_knee": (0.105, -0.47, 0.01),
    "spine2": (0.0, 0.245, 0.0),
    "l_ankle": (0.09, -0.875, -0.035),
    "spine3": (0.0, 0.30, 0.0),
    "l_foot": (0.12, -0.935, 0.085),
    "neck": (0.0, 0.51, -0.02),
    "l_collar": (0.08, 0.41, -0.01),
    "head": (0.0, 0.605, 0.03),
    "l_shoulder": (0.19, 0.45, -0.02),
    "l_elbow": (0.45, 0.45, -0.03),
    "l_wrist": (0.70, 0.45, -0.03),
}
# height of the ankle joint above the sole in the rest pose, and of the head top above the head joint
ANKLE_HEIGHT = 0.075
HEAD_TOP = 0.14


def _default_rest_joints() -> np.ndarray:
    out = np.zeros((NUM_JOINTS, 3))
    for i, n in enumerate(JOINT_NAMES):
        key = n.replace("r_", "l_")
        x, y, z = _DEFAULT_REST[key]
        out[i] = (-x if n.startswith("r_") else x, y, z)
    return out


@dataclass(frozen=True)
class Skeleton:
    """Rest offsets of the 22 joints (offset of each joint from its parent, canonical frame)."""

    offsets: np.ndarray  # (22, 3) metres; offsets[0] is the pelvis rest position (zero)

    def __post_init__(self):
        off = np.asarray(self.offsets, dtype=np.float64)
        if off.shape != (NUM_JOINTS, 3) or not np.isfinite(off).all():
            raise ValueError(f"skeleton offsets must be finite (22, 3), got {off.shape}")
        object.__setattr__(self, "offsets", off)

    @classmethod
    def default(cls) -> "Skeleton":
        return cls.from_rest_joints(_default_rest_joints())

    @classmethod
    def from_rest_joints(cls, rest: np.ndarray) -> "Skeleton":
        rest = np.asarray(rest, dtype=np.float64)
        off = rest.copy()
        off[1:] = rest[1:] - rest[list(PARENTS[1:])]
        off[0] = 0.0
        return cls(off)

    @classmethod
    def from_bone_lengths(cls, lengths: np.ndarray) -> "Skeleton":
        """The default skeleton's bone directions with a subject's bone lengths ((22,), [0] ignored)."""
        base = cls.default().offsets
        norms = np.linalg.norm(base, axis=1, keepdims=True)
        dirs = np.divide(base, norms, out=np.zeros_like(base), where=norms > 0)
        off = dirs * np.asarray(lengths, dtype=np.float64).reshape(NUM_JOINTS, 1)
        off[0] = 0.0
        return cls(off)

    @property
    def bone_lengths(self) -> np.ndarray:
        return np.linalg.norm(self.offsets, axis=1)

    def rest_joints(self) -> np.ndarray:
        """(22, 3) T-pose joint positions in the canonical frame, pelvis at the origin."""
        out = np.zeros((NUM_JOINTS, 3))
        for j in range(1, NUM_JOINTS):
            out[j] = out[PARENTS[j]] + self.offsets[j]
        return out

    def height(self) -> float:
        """Standing height (sole to head top) of the rest pose, metres."""
        r = self.rest_joints()
        return float(r[JOINT_INDEX["head"], 1] + HEAD_TOP - (r[list(ANKLE_JOINTS), 1].min() - ANKLE_HEIGHT))

    def scale_for_height(self, height: float) -> float:
        """The factor on every offset that gives this skeleton the standing ``height`` (the sole and
        head-top margins of :meth:`height` are fixed, so it is not simply the height ratio)."""
        margins = HEAD_TOP + ANKLE_HEIGHT
        return (float(height) - margins) / (self.height() - margins)

    def mirrored(self) -> "Skeleton":
        off = self.offsets[list(MIRROR)].copy()
        off[:, 0] *= -1.0
        return Skeleton(off)

    def to_dict(self) -> dict:
        return {"joint_names": list(JOINT_NAMES), "parents": list(PARENTS), "offsets": self.offsets.tolist()}


def forward_kinematics(
    local_rotmats: torch.Tensor, transl: torch.Tensor, offsets: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched FK.

    Args:
        local_rotmats: (..., 22, 3, 3) rotation of each joint relative to its parent; [..., 0] is
            ``global_orient`` (canonical -> world).
        transl: (..., 3) world position of the pelvis.
        offsets: (22, 3) or (..., 22, 3) rest offsets.
    Returns:
        joints (..., 22, 3) world positions and global rotations (..., 22, 3, 3).
    """
    offsets = offsets.to(local_rotmats.dtype)
    glob = [local_rotmats[..., 0, :, :]]
    pos = [transl]
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        pos.append(pos[p] + (glob[p] @ offsets[..., j, :, None])[..., 0])
        glob.append(glob[p] @ local_rotmats[..., j, :, :])
    return torch.stack(pos, -2), torch.stack(glob, -3)


def fk_numpy(local_rotmats: np.ndarray, transl: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """FK on numpy arrays; returns joints (..., 22, 3)."""
    joints, _ = forward_kinematics(
        torch.from_numpy(np.array(local_rotmats, dtype=np.float64)),
        torch.from_numpy(np.array(transl, dtype=np.float64)),
        torch.from_numpy(skeleton.offsets),
    )
    return joints.numpy()


def fk_axis_angle(global_orient, body_pose, transl, skeleton: Skeleton) -> np.ndarray:
    """FK from SMPL-style parameters: global_orient (T,3), body_pose (T,21,3), transl (T,3)."""
    aa = np.concatenate([np.asarray(global_orient)[:, None], np.asarray(body_pose)], 1)
    return fk_numpy(rot.axis_angle_to_matrix(aa.astype(np.float64)), transl, skeleton)
