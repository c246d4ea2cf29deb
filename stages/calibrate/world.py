"""Landmarks, foot points and contacts, the body's vertical: what the floor and the world are built from."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from scenemi.errors import InputError
from scenemi.skeleton import ANKLE_HEIGHT, JOINT_INDEX, Skeleton

from .. import geometry as geo

#: Height (m) above the sole, with the foot flat on the floor, of each foot point used as a
#: contact: SMPL ankle joint, SMPL foot joint (toe base), BlazePose heel and foot index.
CONTACT_HEIGHTS = {"ankle": ANKLE_HEIGHT, "foot": 0.015, "heel": 0.02, "toe": 0.01}
#: Fewer contact frames than this: all valid frames' lowest foot points are used instead.
MIN_CONTACTS = 5
#: A warning is logged when the floor normal and the vertical vanishing direction differ
#: more than this (degrees); camera.json records the angle either way.
VP_CHECK_WARN_DEG = 10.0
#: Body-vertical (pelvis -> neck) directions farther than this (degrees) from their mean are
#: not upright (bending, lying) and are left out of the up hint.
UP_HINT_MAX_DEV_DEG = 30.0
#: The vertical vanishing direction serves as the up hint (it is sharper than the body's
#: vertical) when the two agree within this angle (degrees).
UP_HINT_VP_MAX_DEG = 15.0

_JOINTS_KEY, _VALID_KEY = "joints_cam", "valid"


def read_landmarks(path) -> dict:
    """The arrays of ``hmr/landmarks.npz`` this stage uses, checked."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "landmarks file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - any unreadable npz
        raise InputError(path, f"cannot read the landmarks file: {e}") from None
    for k in (_JOINTS_KEY, _VALID_KEY):
        if k not in data:
            raise InputError(path, f"'{k}' missing (keys: {', '.join(sorted(data))})")
    J = np.asarray(data[_JOINTS_KEY], dtype=np.float64)
    if J.ndim != 3 or J.shape[1] != 22 or J.shape[2] != 3:
        raise InputError(path, f"'joints_cam' must be (T, 22, 3), got {J.shape}")
    T = J.shape[0]
    valid = np.asarray(data[_VALID_KEY]).astype(bool).reshape(-1)
    if valid.shape != (T,):
        raise InputError(path, f"'valid' must be ({T},), got {valid.shape}")
    out = {"joints_cam": J, "valid": valid & np.isfinite(J).all((1, 2)), "T": T}
    for k in ("heels_cam", "toes_cam"):
        if k in data:
            a = np.asarray(data[k], dtype=np.float64)
            if a.shape != (T, 2, 3):
                raise InputError(path, f"'{k}' must be ({T}, 2, 3), got {a.shape}")
            out[k] = a
    if "frame_times" in data:
        t = np.asarray(data["frame_times"], dtype=np.float64).reshape(-1)
        if t.shape == (T,) and np.isfinite(t).all():
            out["frame_times"] = t
    return out


def foot_points(lm: dict) -> tuple[np.ndarray, list[list[int]], np.ndarray]:
    """(T, K, 3) foot points, one index group per foot (left, right), and their heights above
    the sole: SMPL ankle and foot joints, BlazePose heel and foot index when present."""
    J = lm["joints_cam"]
    cols, heights, groups = [], [], []
    for side in ("l", "r"):
        g = []
        for name, key in ((f"{side}_ankle", "ankle"), (f"{side}_foot", "foot")):
            g.append(len(cols))
            cols.append(J[:, JOINT_INDEX[name]])
            heights.append(CONTACT_HEIGHTS[key])
        s = 0 if side == "l" else 1
        for arr, key in (("heels_cam", "heel"), ("toes_cam", "toe")):
            if arr in lm:
                g.append(len(cols))
                cols.append(lm[arr][:, s])
                heights.append(CONTACT_HEIGHTS[key])
        groups.append(g)
    return np.stack(cols, 1), groups, np.asarray(heights)


def _rest_neck_tilt() -> float:
    """Angle (rad) by which the rest skeleton's pelvis -> neck leans back from the vertical."""
    r = Skeleton.default().rest_joints()
    v = r[JOINT_INDEX["neck"]] - r[JOINT_INDEX["pelvis"]]   # canonical: y up, z forward
    return math.atan2(-v[2], v[1])


def body_up_hint(joints: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """The body's vertical: pelvis -> neck, corrected by the rest skeleton's lean (the neck
    sits slightly behind the pelvis: turned forward about the hip axis), averaged over the
    valid frames that are upright (within ``UP_HINT_MAX_DEV_DEG`` of the mean). Unit, in the
    joints' frame."""
    J = np.asarray(joints, dtype=np.float64)[np.asarray(valid, bool)]
    if len(J) == 0:
        return None
    v = J[:, JOINT_INDEX["neck"]] - J[:, JOINT_INDEX["pelvis"]]
    left = J[:, JOINT_INDEX["l_hip"]] - J[:, JOINT_INDEX["r_hip"]]
    ok = np.isfinite(v).all(1) & np.isfinite(left).all(1) & (np.linalg.norm(v, axis=1) > 1e-6)
    if not ok.any():
        return None
    v = geo._unit(v[ok])
    left = left[ok]
    left = geo._unit(left - (left * v).sum(1, keepdims=True) * v)
    a = _rest_neck_tilt()
    u = geo._unit(math.cos(a) * v + math.sin(a) * np.cross(left, v))
    m = geo._unit(u.mean(0))
    keep = u @ m > math.cos(math.radians(UP_HINT_MAX_DEV_DEG))
    if keep.sum() >= max(1, len(u) // 4):
        m = geo._unit(u[keep].mean(0))
    return m



def _lowest_points(P: np.ndarray, groups, heights, up, valid) -> dict:
    return geo.select_contact_points(P, valid, 1.0, groups, heights=heights, up=up, max_speed=np.inf)
