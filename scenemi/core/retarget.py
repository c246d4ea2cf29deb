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

Any other BVH goes through :func:`scenemi.core.io.joint_names.match_joints` (joint-name
heuristics for Mixamo, CMU/MotionBuilder, Biovision, SMPL-style, Unreal, 3ds Max Biped and their
case/separator variants, settled along the limb chains), with the unit and the up axis inferred
from the rest pose (see :func:`infer_up_axis`, :func:`infer_unit`); a user mapping
(``mapping=`` a JSON file or dict) pins what the names do not say. docs/motion-import.md has
the details.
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
    """One of the fixed skeletons (``smpl22``, ``bandai``, ``cmu``), else InputError; any other
    skeleton goes by the name heuristics in :func:`import_bvh`."""
    kind = _known_bvh_skeleton(names)
    if kind is not None:
        return kind
    raise InputError(path, f"unknown skeleton: joints {sorted(set(names))[:12]}... match none of "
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


# plausible file units, metres each: the rest pose's joint height picks one (see infer_unit)
UNIT_CANDIDATES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu-acclaim": 0.0254 / 0.45}
# rest-pose top joint (head, else neck) above the lowest leg joint, in metres: 0.9 x a 1.70 m
# stature; an inferred unit must make the skeleton 0.8 - 2.4 m of that (1.2 - 2.2 m bodies and margin)
TYPICAL_JOINT_HEIGHT_M = 1.55
JOINT_HEIGHT_RANGE_M = (0.8, 2.4)
# a synthesized toe base / head joint, relative to the ankle / neck, in metres, when the source has
# neither the joint nor an End Site there (SMPL rest proportions): (forward, up)
SYNTH_OFFSETS_M = {"l_foot": ("l_ankle", 0.12, -0.06), "r_foot": ("r_ankle", 0.12, -0.06),
                   "head": ("neck", 0.05, 0.095)}
AXIS_TO_Z_UP = {"y": Y_UP_TO_Z_UP, "z": np.eye(3)}


def _known_bvh_skeleton(names: list[str]) -> str | None:
    s = set(names)
    if s == set(JOINT_NAMES) and len(names) == NUM_JOINTS:
        return "smpl22"
    for kind in ("bandai", "cmu"):
        if _required(SOURCE_MAPS[kind]) <= s:
            return kind
    return None


def rest_positions(bvh) -> np.ndarray:
    """(J, 3) global joint positions of the file's rest pose (the OFFSETs, no rotation), file units."""
    rest = np.zeros((bvh.num_joints, 3))
    for j, p in enumerate(bvh.parents):
        rest[j] = bvh.offsets[j] + (rest[p] if p >= 0 else 0.0)
    return rest


def _spec_point(spec: dict, table: dict) -> np.ndarray:
    return sum(w * table[s] for s, w in spec.items())


def _standing_axis(v: np.ndarray) -> str | None:
    """'y' or 'z' where the head-minus-pelvis vector ``v`` points (mostly) up that axis, else None."""
    ax = int(np.argmax(np.abs(v)))
    if ax == 0 or v[ax] <= 0 or abs(v[ax]) < 0.7 * np.linalg.norm(v):
        return None
    return "xyz"[ax]


def infer_up_axis(head_minus_pelvis: np.ndarray, path=None) -> str:
    """'y' or 'z': the axis along which the head (or neck) stands above the pelvis."""
    v = np.asarray(head_minus_pelvis, dtype=np.float64)
    if _standing_axis(v) is None:
        raise InputError(path, f"cannot tell the up axis: in the rest pose the head is at {np.round(v, 3).tolist()} "
                               "from the pelvis; pass up='y' or up='z' (or \"up\" in the mapping file)")
    return _standing_axis(v)


def infer_unit(height_file_units: float, path=None) -> tuple[str, float]:
    """(unit name, metres per unit) that makes a skeleton whose top joint stands ``height`` file
    units above its lowest leg joint a standing adult (closest to 1.55 m in ratio)."""
    h = float(height_file_units)
    if not h > 0:
        raise InputError(path, "cannot infer the unit: the rest pose has no height; pass unit_m")
    name = min(UNIT_CANDIDATES, key=lambda k: abs(np.log(h * UNIT_CANDIDATES[k] / TYPICAL_JOINT_HEIGHT_M)))
    u = UNIT_CANDIDATES[name]
    lo, hi = JOINT_HEIGHT_RANGE_M
    if not lo <= h * u <= hi:
        raise InputError(path, f"cannot infer the unit: the rest skeleton is {h:.4g} file units tall, no unit "
                               f"({', '.join(UNIT_CANDIDATES)}) makes that a standing body; pass unit_m")
    return name, u


def import_bvh(path: str | os.PathLike, fps: float = DEFAULT_FPS, ground: bool = True, mapping=None,
               unit_m: float | None = None, up: str | None = None) -> Motion:
    """A BVH file as an SMPL-22 Motion (z up, metres, ``fps``).

    ``mapping``: a JSON file path or dict ``{"their_joint": "smpl_joint", ..., "up": "y"|"z",
    "unit_m": 0.01}`` that pins joints the name heuristics miss or misread; ``unit_m`` (metres per
    file unit) and ``up`` ('y' or 'z') override the inferred ones (and the mapping's)."""
    from scenemi.core.io.bvh import read_bvh
    from scenemi.core.io.joint_names import load_joint_map

    bvh = read_bvh(path)
    pins, map_up, map_unit = ({}, None, None) if mapping is None else load_joint_map(mapping, bvh.names, path)
    up = map_up if up is None else str(up).lower()
    unit_m = map_unit if unit_m is None else float(unit_m)
    if up is not None and up not in AXIS_TO_Z_UP:
        raise InputError(path, f"up must be 'y' or 'z', got {up!r}")
    if unit_m is not None and not (np.isfinite(unit_m) and unit_m > 0):
        raise InputError(path, f"unit_m must be a positive number of metres per file unit, got {unit_m!r}")
    kind = None if pins else _known_bvh_skeleton(bvh.names)
    if kind == "smpl22" and unit_m is None and up is None:
        return _read_smpl22_bvh(bvh, path)
    if kind in ("bandai", "cmu"):
        return _import_known_bvh(bvh, path, kind, fps, ground, unit_m, up)
    return _import_named_bvh(bvh, path, fps, ground, pins, unit_m, up, mapping)


def _import_named_bvh(bvh, path, fps, ground, pins, unit_m, up, mapping) -> Motion:
    """Any skeleton, through the name heuristics (and the user's pins)."""
    from scenemi.core.io.bvh import bvh_global, end_site_positions
    from scenemi.core.io.joint_names import END_SUFFIX, REQUIRED, match_joints

    pos, glob = bvh_global(bvh)
    ends = end_site_positions(bvh, pos, glob)
    match = match_joints(bvh.names, bvh.parents, rest_positions(bvh), bvh.end_sites.keys(), pins)
    hint = ("pass a joint mapping file, import_motion(path, mapping=\"map.json\") with "
            "{\"their_joint\": \"smpl_joint\", ...} (see docs/motion-import.md)")
    need = [n for n in REQUIRED if n in match.missing]
    if "head" in match.missing and "neck" in match.missing:
        need.append("head or neck")
    if need:
        raise InputError(path, f"unknown skeleton: no joint found for {', '.join(need)}. "
                               f"{match.summary()}. To import it, {hint}")
    # the pose that tells the up axis, the unit and the spine proportions: the rest pose (the
    # OFFSETs), unless it is not a standing body (Maya-style files whose offsets lie along each
    # bone's own x axis); then the per-joint median over the frames, pelvis relative
    rest = rest_positions(bvh)
    pelvis_t = pos[:, match_index(bvh.names, match.joint_map["pelvis"])][:, None]
    refs = [("rest", rest, {j: rest[j] + off for j, off in bvh.end_sites.items()}),
            ("frames", np.median(pos - pelvis_t, axis=0),
             {j: np.median(e - pelvis_t[:, 0], axis=0) for j, e in ends.items()})]

    def table_of(ref, ref_ends):
        tab = {n: ref[j] for j, n in enumerate(bvh.names)}
        tab.update({bvh.names[j] + END_SUFFIX: p for j, p in ref_ends.items()})
        return tab

    def head_minus_pelvis(tab):
        return _spec_point(match.joint_map.get("head") or match.joint_map["neck"], tab) - \
            _spec_point(match.joint_map["pelvis"], tab)

    up_inferred = up is None
    for ref_name, ref, ref_ends in refs:
        axis = _standing_axis(head_minus_pelvis(table_of(ref, ref_ends)))
        if axis is not None and (up_inferred or axis == up):
            break
    else:
        if up_inferred:
            infer_up_axis(head_minus_pelvis(table_of(*refs[0][1:])), path)  # raises, saying why
        ref_name, ref, ref_ends = refs[0]  # the user's up axis, whatever the pose
    if ref_name != "rest":
        match = match_joints(bvh.names, bvh.parents, ref, bvh.end_sites.keys(), pins)
    ref_tab = table_of(ref, ref_ends)
    if up_inferred:
        up = infer_up_axis(head_minus_pelvis(ref_tab), path)
    top = _spec_point(match.joint_map.get("head") or match.joint_map["neck"], ref_tab)
    a = "xyz".index(up)
    unit_inferred = unit_m is None
    unit_name = None
    if unit_inferred:
        legs = [n for n in ("l_ankle", "r_ankle", "l_foot", "r_foot") if n in match.joint_map]
        low = min(_spec_point(match.joint_map[n], ref_tab)[a] for n in legs)
        unit_name, unit_m = infer_unit(top[a] - low, path)

    table = {n: pos[:, j] for j, n in enumerate(bvh.names)}
    table.update({bvh.names[j] + END_SUFFIX: p for j, p in ends.items()})
    # a synthesized joint keeps the place it has in the reference pose relative to its base joint:
    # in the rest pose every rotation is the identity; with the frames as reference, frame 0 is
    # the pose (one frame, so the facing direction is that frame's)
    up_vec = np.eye(3)[a]
    syn_tab = ref_tab if ref_name == "rest" else {n: pos[0, j] for j, n in enumerate(bvh.names)}
    left = _spec_point(match.joint_map["l_hip"], syn_tab) - _spec_point(match.joint_map["r_hip"], syn_tab)
    fwd = np.cross(left - (left @ up_vec) * up_vec, up_vec)
    fwd /= max(np.linalg.norm(fwd), 1e-12)
    how = dict(match.how)
    joint_map = {k: dict(v) for k, v in match.joint_map.items()}
    for smpl, (base, f_m, u_m) in SYNTH_OFFSETS_M.items():
        spec = joint_map.get(base)
        if smpl in joint_map or spec is None or len(spec) != 1 or next(iter(spec)).endswith(END_SUFFIX):
            continue
        j = bvh.names.index(next(iter(spec)))
        off = (f_m * fwd + u_m * up_vec) / unit_m
        if ref_name != "rest":
            off = glob[0, j].T @ off  # into the base joint's frame
        table[f"{bvh.names[j]}+synth:{smpl}"] = pos[:, j] + glob[:, j] @ off
        joint_map[smpl] = {f"{bvh.names[j]}+synth:{smpl}": 1.0}
        how[smpl] = "synthesized"
    missing = [n for n in JOINT_NAMES if n not in joint_map]
    if missing:
        raise InputError(path, f"unknown skeleton: no joint found for {', '.join(missing)}. "
                               f"{match.summary()}. To import it, {hint}")
    A = AXIS_TO_Z_UP[up]
    joints = np.stack([_spec_point(joint_map[n], table) for n in JOINT_NAMES], axis=1) * unit_m @ A.T
    meta = {"source": Path(bvh.path).name, "source_skeleton": match.style, "source_fps": bvh.fps,
            "joint_map": {n: _compact_spec(joint_map[n]) for n in JOINT_NAMES},
            "joint_map_how": {n: how[n] for n in JOINT_NAMES},
            "source_unit_m": unit_m, "source_up": up, "unit_inferred": unit_inferred, "up_inferred": up_inferred,
            "reference_pose": ref_name}
    if unit_name:
        meta["source_unit"] = unit_name
    if isinstance(mapping, (str, os.PathLike)):
        meta["joint_map_file"] = os.fspath(mapping)
    return motion_from_positions(joints, bvh.fps, fps, ground, **meta)


def match_index(names: list[str], spec: dict) -> int:
    """Index of the single source joint of a one-joint spec."""
    return names.index(next(iter(spec)))


def _compact_spec(spec):
    """{name: 1.0} -> name, for a readable meta."""
    if len(spec) == 1 and abs(next(iter(spec.values())) - 1.0) < 1e-12:
        return next(iter(spec))
    return {k: float(v) for k, v in spec.items()}


def _import_known_bvh(bvh, path, kind, fps, ground, unit_m, up) -> Motion:
    from scenemi.core.io.bvh import bvh_global

    pos, _ = bvh_global(bvh)
    meta = {}
    if kind == "cmu" and len(pos) > 1 and np.all(bvh.motion[0, 3:6] == 0.0):
        # the cgspeed conversions open with a rest-pose frame that is not part of the take
        pos = pos[1:]
        meta["dropped_rest_frame"] = True
    unit = BVH_UNITS[kind] if unit_m is None else unit_m
    pos = pos * unit @ AXIS_TO_Z_UP[up or "y"].T
    joints = map_to_smpl22(bvh.names, pos, SOURCE_MAPS[kind])
    return motion_from_positions(joints, bvh.fps, fps, ground, source=Path(path).name, source_skeleton=kind,
                                 source_fps=bvh.fps, joint_map=SOURCE_MAPS[kind], source_unit_m=unit,
                                 source_up=up or "y", **meta)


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
                  ground: bool = True, mapping=None, unit_m: float | None = None, up: str | None = None) -> Motion:
    """Any supported motion file by extension: .bvh, .amc (with ``asf``), .npz.

    Mocap imports are grounded (see :func:`floor_offset`) unless ``ground=False``; our own files
    (.npz, SMPL-22 .bvh) are read as they are. ``mapping`` (joint-mapping JSON path or dict),
    ``unit_m`` and ``up`` apply to .bvh files: see :func:`import_bvh`."""
    from scenemi.core.motion import load_motion

    ext = Path(path).suffix.lower()
    if not os.path.exists(path):
        raise InputError(path, "no such file")
    if ext == ".bvh":
        return import_bvh(path, fps, ground=ground, mapping=mapping, unit_m=unit_m, up=up)
    if mapping is not None or unit_m is not None or up is not None:
        raise InputError(path, "a joint mapping, unit_m and up apply to .bvh files only")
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
