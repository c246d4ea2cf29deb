"""The motion object, its ``.npz`` file format, and resampling.

A :class:`Motion` is SMPL-22 local rotations + pelvis translation on a subject skeleton, in the
world frame (z up, floor z = 0, metres) unless ``meta['frame']`` says ``camera``.

File format (``.npz``, one place: :func:`save_motion` / :func:`load_motion`):

==============  ============  =====================================================
key             shape         meaning
==============  ============  =====================================================
transl          (T, 3)        pelvis joint position (see ``scenemi.core.skeleton`` on SMPL's J0)
global_orient   (T, 3)        axis-angle, canonical (SMPL rest frame) -> world
body_pose       (T, 21, 3)    axis-angle local rotations of joints 1..21 (SMPL order)
joints          (T, 22, 3)    world joint positions (FK of the above)
shape           (7,)          shape feature b (:func:`scenemi.core.features.shape_feature`)
offsets         (22, 3)       the subject skeleton's rest offsets (canonical frame)
fps             ()            frames per second
valid           (T,)          bool; frames with no observation are False
meta            ()            JSON string: frame, units, fps, producer, version, source ...
==============  ============  =====================================================
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from scenemi import __version__
from scenemi.core import rotations as rot
from scenemi.errors import InputError
from scenemi.core.io.atomic import write_npz
from scenemi.core.skeleton import NUM_JOINTS, Skeleton, fk_numpy

REQUIRED_KEYS = ("transl", "global_orient", "body_pose", "joints", "shape", "fps", "valid", "meta")


@dataclass
class Motion:
    local_rotmats: np.ndarray  # (T, 22, 3, 3); [:, 0] = global orientation
    transl: np.ndarray  # (T, 3)
    skeleton: Skeleton
    fps: float = 30.0
    valid: np.ndarray | None = None  # (T,) bool
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.local_rotmats = np.asarray(self.local_rotmats, dtype=np.float64)
        self.transl = np.asarray(self.transl, dtype=np.float64)
        T = self.local_rotmats.shape[0]
        if self.local_rotmats.shape != (T, NUM_JOINTS, 3, 3) or self.transl.shape != (T, 3):
            raise InputError(None, f"motion arrays have inconsistent shapes {self.local_rotmats.shape}, {self.transl.shape}")
        self.valid = np.ones(T, bool) if self.valid is None else np.asarray(self.valid, bool)
        self._joints = None

    def __len__(self) -> int:
        return self.transl.shape[0]

    @property
    def joints(self) -> np.ndarray:
        if self._joints is None:
            self._joints = fk_numpy(self.local_rotmats, self.transl, self.skeleton)
        return self._joints

    @property
    def axis_angle(self) -> np.ndarray:
        """(T, 22, 3) axis-angle, [:, 0] = global_orient, [:, 1:] = body_pose."""
        return rot.matrix_to_axis_angle(self.local_rotmats)

    @classmethod
    def from_axis_angle(cls, global_orient, body_pose, transl, skeleton, **kw) -> "Motion":
        aa = np.concatenate([np.asarray(global_orient)[:, None], np.asarray(body_pose)], 1)
        return cls(rot.axis_angle_to_matrix(aa.astype(np.float64)), transl, skeleton, **kw)

    @classmethod
    def from_joints(cls, joints, skeleton: Skeleton | None = None, **kw) -> "Motion":
        """Positions-only motion -> full motion by IK (subject bone lengths by default)."""
        from scenemi.core.ik import bone_lengths_from_joints, inverse_kinematics

        if skeleton is None:
            skeleton = Skeleton.from_bone_lengths(bone_lengths_from_joints(joints))
        local, transl = inverse_kinematics(joints, skeleton)
        return cls(local, transl, skeleton, **kw)

    def slice(self, start: int, stop: int) -> "Motion":
        return Motion(self.local_rotmats[start:stop], self.transl[start:stop], self.skeleton, self.fps,
                      self.valid[start:stop], dict(self.meta))


def save_motion(path: str | os.PathLike, motion: Motion, producer: str = "scenemi", **extra_meta) -> None:
    from scenemi.core.features import shape_feature

    aa = motion.axis_angle
    meta = {"frame": "world", "units": "m", "up": "z", "fps": float(motion.fps), "producer": producer,
            "version": __version__, "skeleton": "smpl22"}
    meta.update(motion.meta)
    meta.update(extra_meta)
    write_npz(
        path,
        meta=meta,
        transl=motion.transl.astype(np.float32),
        global_orient=aa[:, 0].astype(np.float32),
        body_pose=aa[:, 1:].astype(np.float32),
        joints=motion.joints.astype(np.float32),
        shape=shape_feature(motion.skeleton).astype(np.float32),
        offsets=motion.skeleton.offsets.astype(np.float32),
        fps=np.float32(motion.fps),
        valid=motion.valid,
    )


def load_motion(path: str | os.PathLike) -> Motion:
    """Read a motion ``.npz``; a file without ``offsets`` gets the skeleton fitted to its joints."""
    from scenemi.core.ik import bone_lengths_from_joints

    if not os.path.exists(path):
        raise InputError(path, "no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # zip/format errors
        raise InputError(path, f"not a readable .npz motion file ({e.__class__.__name__}: {e})") from None
    missing = [k for k in ("transl", "global_orient", "body_pose") if k not in data]
    if missing:
        raise InputError(path, f"missing keys {missing}; a motion file has {list(REQUIRED_KEYS)}")
    T = data["transl"].shape[0]
    if T == 0:
        raise InputError(path, "zero frames")
    if data["global_orient"].shape != (T, 3) or data["body_pose"].shape != (T, 21, 3) or data["transl"].shape != (T, 3):
        raise InputError(path, f"inconsistent shapes: transl {data['transl'].shape}, global_orient "
                               f"{data['global_orient'].shape}, body_pose {data['body_pose'].shape} (want (T,3), (T,3), (T,21,3))")
    for k in ("transl", "global_orient", "body_pose"):
        if not np.isfinite(data[k]).all():
            raise InputError(path, f"'{k}' contains NaN or infinite values")
    meta = json.loads(str(data["meta"])) if "meta" in data else {}
    if meta.get("units", "m") != "m":
        raise InputError(path, f"units are {meta.get('units')!r}; motion files must be in metres")
    if "offsets" in data:
        skeleton = Skeleton(data["offsets"])
    elif "joints" in data:
        skeleton = Skeleton.from_bone_lengths(bone_lengths_from_joints(data["joints"]))
    else:
        skeleton = Skeleton.default()
    fps = float(data["fps"]) if "fps" in data else float(meta.get("fps", 30.0))
    valid = data["valid"].astype(bool) if "valid" in data else None
    return Motion.from_axis_angle(data["global_orient"], data["body_pose"], data["transl"], skeleton,
                                  fps=fps, valid=valid, meta=meta)


def nearest_valid(valid: np.ndarray) -> np.ndarray:
    """For each frame, the index of the nearest valid frame (ties: the earlier); at least one must be."""
    idx = np.flatnonzero(valid)
    t = np.arange(len(valid))
    pos = np.clip(np.searchsorted(idx, t), 0, len(idx) - 1)
    prev = np.clip(pos - 1, 0, len(idx) - 1)
    return np.where(np.abs(idx[prev] - t) <= np.abs(idx[pos] - t), idx[prev], idx[pos])


def resample_positions(positions: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Linear resampling of (T, ..., 3) positions onto the dst grid (exact decimation for integer ratios)."""
    T = positions.shape[0]
    if abs(src_fps - dst_fps) <= 1e-3 * dst_fps:  # "0.0333333 s" frame times are 30 fps
        return positions.copy()
    duration = (T - 1) / src_fps
    n_out = int(np.floor(duration * dst_fps + 1e-6)) + 1
    t = np.arange(n_out) / dst_fps * src_fps  # fractional source indices
    i0 = np.clip(np.floor(t).astype(int), 0, T - 1)
    i1 = np.clip(i0 + 1, 0, T - 1)
    w = (t - i0).reshape((-1,) + (1,) * (positions.ndim - 1))
    return positions[i0] * (1 - w) + positions[i1] * w
