"""Mocap import (retargeted to SMPL-22, 30 fps, metres, world z up) and BVH export.

Retargeting is by joint positions: the source skeleton's global joint positions are mapped onto
the 22 SMPL joints (a joint the source lacks is a fixed blend of source joints), brought to
metres and z up, resampled to the target rate, and then solved by our IK on a skeleton fitted to
the subject (:func:`scenemi.core.ik.fit_skeleton`): the subject keeps its own bone lengths, so the
joints both skeletons share stay where the source put them. Last, the motion is grounded: one
vertical shift (``meta['floor_shift_m']``) puts the body surface's soles on z = 0.

Known source skeletons (detected from the joint names):

- ``bandai``: Bandai Namco Research Motion Dataset BVH (22 joints, cm, y up, 30 fps).
- ``cmu``: CMU mocap in the cgspeed BVH conversion (31 joints, 1/0.45 inch units, y up, 120 fps).
- ``asf``: Acclaim ASF/AMC with the CMU/HDM05 bone names (y up, unit from the ASF).
- ``smpl22``: our own BVH export; read back exactly (no IK).
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from scenemi.core import rotations as rot
from scenemi.errors import InputError
from scenemi.core.ik import fit_skeleton, inverse_kinematics
from scenemi.core.motion import Motion, resample_positions
from scenemi.core.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton

# y-up source coordinates -> our z-up world: (x, y, z) -> (x, -z, y)
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
Z_UP_TO_Y_UP = Y_UP_TO_Z_UP.T

# SMPL joint -> {source joint: weight}; a plain name means weight 1
_BANDAI = {
    "pelvis": "Hips", "l_hip": "UpperLeg_L", "r_hip": "UpperLeg_R", "spine1": "Spine",
    "l_knee": "LowerLeg_L", "r_knee": "LowerLeg_R", "spine2": {"Spine": 0.5, "Chest": 0.5},
    "l_ankle": "Foot_L", "r_ankle": "Foot_R", "spine3": "Chest", "l_foot": "Toes_L", "r_foot": "Toes_R",
    "neck": "Neck", "l_collar": "Shoulder_L", "r_collar": "Shoulder_R", "head": "Head",
    "l_shoulder": "UpperArm_L", "r_shoulder": "UpperArm_R", "l_elbow": "LowerArm_L",
    "r_elbow": "LowerArm_R", "l_wrist": "Hand_L", "r_wrist": "Hand_R",
}
_CMU = {
    "pelvis": "Hips", "l_hip": "LeftUpLeg", "r_hip": "RightUpLeg", "spine1": "Spine",
    "l_knee": "LeftLeg", "r_knee": "RightLeg", "spine2": {"Spine": 0.5, "Spine1": 0.5},
    "l_ankle": "LeftFoot", "r_ankle": "RightFoot", "spine3": "Spine1", "l_foot": "LeftToeBase",
    "r_foot": "RightToeBase", "neck": "Neck1", "l_collar": {"Spine1": 0.55, "LeftArm": 0.45},
    "r_collar": {"Spine1": 0.55, "RightArm": 0.45}, "head": "Head", "l_shoulder": "LeftArm",
    "r_shoulder": "RightArm", "l_elbow": "LeftForeArm", "r_elbow": "RightForeArm",
    "l_wrist": "LeftHand", "r_wrist": "RightHand",
}
# ASF positions are bone *ends* (the root is the root)
_ASF = {
    "pelvis": "root", "l_hip": "lhipjoint", "r_hip": "rhipjoint", "spine1": "lowerback",
    "l_knee": "lfemur", "r_knee": "rfemur", "spine2": "upperback", "l_ankle": "ltibia",
    "r_ankle": "rtibia", "spine3": "thorax", "l_foot": "lfoot", "r_foot": "rfoot",
    "neck": "lowerneck", "l_collar": {"thorax": 0.55, "lclavicle": 0.45},
    "r_collar": {"thorax": 0.55, "rclavicle": 0.45}, "head": "upperneck", "l_shoulder": "lclavicle",
    "r_shoulder": "rclavicle", "l_elbow": "lhumerus", "r_elbow": "rhumerus", "l_wrist": "lradius",
    "r_wrist": "rradius",
}
SOURCE_MAPS = {"bandai": _BANDAI, "cmu": _CMU, "asf": _ASF}
# metres per file unit of each BVH kind (ASF files state their own unit)
BVH_UNITS = {"bandai": 0.01, "cmu": 0.0254 / 0.45, "smpl22": 1.0}
DEFAULT_FPS = 30.0


def _required(mapping: dict) -> set[str]:
    names = set()
    for v in mapping.values():
        names.update([v] if isinstance(v, str) else v.keys())
    return names


def detect_bvh_skeleton(names: list[str], path=None) -> str:
    s = set(names)
    if s == set(JOINT_NAMES) and len(names) == NUM_JOINTS:
        return "smpl22"
    for kind in ("bandai", "cmu"):
        if _required(SOURCE_MAPS[kind]) <= s:
            return kind
    raise InputError(path, f"unknown skeleton: joints {sorted(s)[:12]}... match none of "
                           f"{sorted(SOURCE_MAPS) + ['smpl22']}; see scenemi.core.retarget.SOURCE_MAPS")


def map_to_smpl22(names: list[str], positions: np.ndarray, mapping: dict) -> np.ndarray:
    """(T, J_src, 3) source positions -> (T, 22, 3) SMPL-22 positions."""
    idx = {n: i for i, n in enumerate(names)}
    out = np.zeros((positions.shape[0], NUM_JOINTS, 3))
    for j, smpl_name in enumerate(JOINT_NAMES):
        spec = mapping[smpl_name]
        spec = {spec: 1.0} if isinstance(spec, str) else spec
        for src, w in spec.items():
            out[:, j] += w * positions[:, idx[src]]
    return out


# a foot is planted when its toe joint moves slower than this (m/s)
PLANTED_SPEED = 0.3
MAX_GROUND_FRAMES = 256


def floor_offset(motion: Motion, body=None) -> float:
    """Height of the body's soles above z = 0 where the motion stands.

    Mocap puts the lab floor at 0 but the subject wears shoes and its joints sit at the marker
    model's places, so our (barefoot) body surface may float or sink by a few cm. The offset is the
    median, over frames with a planted foot, of the lowest body-surface point; with no planted
    foot (lying, jumping), the 5th percentile of the per-frame lowest point.
    """
    from scenemi.core.skeleton import FOOT_JOINTS

    J = motion.joints
    if len(J) > 1:
        speed = np.linalg.norm(np.diff(J[:, list(FOOT_JOINTS), :2], axis=0), axis=-1).min(-1) * motion.fps
        planted = np.r_[speed[:1], speed] < PLANTED_SPEED
    else:
        planted = np.ones(1, bool)
    frames = np.flatnonzero(planted) if planted.any() else np.arange(len(J))
    # a robust statistic needs no more than a few hundred frames: pose an even subset
    frames = frames[np.linspace(0, len(frames) - 1, min(len(frames), MAX_GROUND_FRAMES)).astype(int)]
    body = body or _default_body()
    low = np.asarray(body.pose(motion.local_rotmats[frames], motion.transl[frames], motion.skeleton))[..., 2].min(-1)
    return float(np.median(low) if planted.any() else np.percentile(low, 5))


@functools.lru_cache(maxsize=1)
def _default_body():
    from scenemi.core.body import BodyModel

    return BodyModel.load()


def motion_from_positions(joints: np.ndarray, src_fps: float, fps: float = DEFAULT_FPS, ground: bool = True,
                          **meta) -> Motion:
    """World positions (T, 22, 3) at ``src_fps`` -> a Motion at ``fps``: resample, fit the
    subject skeleton, IK, and (``ground``) shift vertically so the soles stand on z = 0."""
    if not np.isfinite(joints).all():
        raise InputError(meta.get("source"), "joint positions contain NaN or infinite values")
    joints = resample_positions(joints, src_fps, fps)
    skeleton = fit_skeleton(joints)
    local, transl = inverse_kinematics(joints, skeleton)
    motion = Motion(local, transl, skeleton, fps=fps, meta=meta)
    if ground:
        dz = floor_offset(motion)
        motion = Motion(local, transl - [0.0, 0.0, dz], skeleton, fps=fps, meta={**meta, "floor_shift_m": -dz})
    return motion


def import_bvh(path: str | os.PathLike, fps: float = DEFAULT_FPS, ground: bool = True) -> Motion:
    from scenemi.core.io.bvh import bvh_global, read_bvh

    bvh = read_bvh(path)
    kind = detect_bvh_skeleton(bvh.names, path)
    if kind == "smpl22":
        return _read_smpl22_bvh(bvh, path)
    pos, _ = bvh_global(bvh)
    meta = {}
    if kind == "cmu" and len(pos) > 1 and np.all(bvh.motion[0, 3:6] == 0.0):
        # the cgspeed conversions open with a rest-pose frame that is not part of the take
        pos = pos[1:]
        meta["dropped_rest_frame"] = True
    pos = pos * BVH_UNITS[kind] @ Y_UP_TO_Z_UP.T
    joints = map_to_smpl22(bvh.names, pos, SOURCE_MAPS[kind])
    return motion_from_positions(joints, bvh.fps, fps, ground, source=Path(path).name, source_skeleton=kind,
                                 source_fps=bvh.fps, **meta)


def import_asf_amc(amc_path: str | os.PathLike, asf_path: str | os.PathLike, fps: float = DEFAULT_FPS,
                   source_fps: float = 120.0, ground: bool = True) -> Motion:
    """AMC files do not store their rate; CMU and HDM05 record at 120 fps (HDM05 names end in _120)."""
    from scenemi.core.io.asf_amc import asf_amc_global, read_amc, read_asf

    asf = read_asf(asf_path)
    amc = read_amc(amc_path, asf)
    names, _, pos = asf_amc_global(asf, amc)
    missing = _required(_ASF) - set(names)
    if missing:
        raise InputError(asf_path, f"unknown skeleton: bones {sorted(missing)} are missing (need CMU/HDM05 names)")
    joints = map_to_smpl22(names, pos @ Y_UP_TO_Z_UP.T, _ASF)
    return motion_from_positions(joints, source_fps, fps, ground, source=Path(amc_path).name,
                                 source_skeleton="asf", source_fps=source_fps)


# ---- our own SMPL-22 BVH -------------------------------------------------------------------
BVH_ORDER = "ZXY"


def export_bvh(path: str | os.PathLike, motion: Motion) -> None:
    """SMPL-22 BVH, y up, metres, ZXY Euler: Blender's importer takes it as is (it turns y-up
    into its z-up), and :func:`import_bvh` reads it back exactly."""
    from scenemi.core.io.bvh import write_bvh

    if motion.meta.get("frame", "world") != "world":
        raise InputError(path, "BVH export needs a world-frame motion")
    R = motion.local_rotmats.copy()
    R[:, 0] = Z_UP_TO_Y_UP @ R[:, 0]
    root = motion.transl @ Z_UP_TO_Y_UP.T
    write_bvh(path, list(JOINT_NAMES), list(PARENTS), motion.skeleton.offsets, root, R,
              frame_time=1.0 / motion.fps, order=BVH_ORDER)


def _read_smpl22_bvh(bvh, path) -> Motion:
    """Rotations and offsets straight from the file (BVH lists joints depth first: reorder)."""
    T = bvh.motion.shape[0]
    R = np.zeros((T, NUM_JOINTS, 3, 3))
    offsets = np.zeros((NUM_JOINTS, 3))
    file_parent = {n: (bvh.names[p] if p >= 0 else None) for n, p in zip(bvh.names, bvh.parents)}
    col = 0
    root = None
    for name, chans, off in zip(bvh.names, bvh.channels, bvh.offsets):
        j = JOINT_NAMES.index(name)
        want_parent = JOINT_NAMES[PARENTS[j]] if PARENTS[j] >= 0 else None
        if file_parent[name] != want_parent:
            raise InputError(path, f"joint {name} hangs under {file_parent[name]}, SMPL-22 puts it under {want_parent}")
        block = bvh.motion[:, col : col + len(chans)]
        col += len(chans)
        rot_ch = [c for c in chans if c.lower().endswith("rotation")]
        if j == 0:
            root = np.stack([block[:, chans.index(f"{a}position")] for a in "XYZ"], -1)
        elif len(rot_ch) != len(chans):
            raise InputError(path, f"joint {name} has position channels; not a SMPL-22 export")
        order = "".join(c[0].upper() for c in rot_ch)
        angles = np.deg2rad(np.stack([block[:, chans.index(c)] for c in rot_ch], -1))
        R[:, j] = rot.euler_to_matrix(angles, order)
        offsets[j] = off
    R[:, 0] = Y_UP_TO_Z_UP @ R[:, 0]
    transl = root @ Y_UP_TO_Z_UP.T
    offsets[0] = 0.0
    return Motion(R, transl, Skeleton(offsets), fps=bvh.fps,
                  meta={"source": Path(path).name, "source_skeleton": "smpl22"})


def import_motion(path: str | os.PathLike, asf: str | os.PathLike | None = None, fps: float = DEFAULT_FPS,
                  ground: bool = True) -> Motion:
    """Any supported motion file by extension: .bvh, .amc (with ``asf``), .npz.

    Mocap imports are grounded (see :func:`floor_offset`) unless ``ground=False``; our own files
    (.npz, SMPL-22 .bvh) are read as they are."""
    from scenemi.core.motion import load_motion

    ext = Path(path).suffix.lower()
    if not os.path.exists(path):
        raise InputError(path, "no such file")
    if ext == ".bvh":
        return import_bvh(path, fps, ground=ground)
    if ext == ".amc":
        if asf is None:
            raise InputError(path, "an .amc file needs its skeleton: pass --asf SKELETON.asf")
        return import_asf_amc(path, asf, fps, ground=ground)
    if ext == ".npz":
        return load_motion(path)
    raise InputError(path, f"unknown motion format {ext!r}; supported: .bvh, .amc (+ .asf), .npz")


def export_motion(path: str | os.PathLike, motion: Motion, **meta) -> None:
    from scenemi.core.motion import save_motion

    ext = Path(path).suffix.lower()
    if ext == ".bvh":
        export_bvh(path, motion)
    elif ext == ".npz":
        save_motion(path, motion, **meta)
    else:
        raise InputError(path, f"unknown output format {ext!r}; supported: .bvh, .npz")
