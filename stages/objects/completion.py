"""Human-aware completion: a support where the raw motion rests on something nobody detected.

A person who sits with the pelvis at chair height, or lies above the floor, rests on something;
if no placed object is under them, the detector missed it (hidden by the person, most often).
:func:`find_supports` reads the raw motion (world frame) for such episodes:

- **sit**: for at least ``min_s`` seconds, the pelvis is between ``sit_pelvis`` heights (0.35 to
  0.65 m) and still (under ``still_mps``), both feet on the floor (ankles under ``ankle_m``,
  toes under ``toe_m``), the trunk upright, and the pelvis at least ``sit_offset_m`` behind the
  ankles horizontally: the body's weight is outside its feet, so something carries it (a squat
  keeps the pelvis over the feet and gets nothing);
- **lie**: for at least ``min_s`` seconds, the trunk near horizontal, pelvis and head low and
  level, still, and the lowest point of the body more than ``lie_surface_m`` (0.2 m) above the
  floor (lying on the floor needs nothing).

The support's top: for a sit, the lowest body point under the pelvis (within 15 cm of it
horizontally: the buttocks) less ``contact_margin_m``, or the pelvis height less ``margin_m``
without the body surface; for a lie, the body's lowest point less the contact margin. Its box: a
seat (``seat_size``) under the pelvis, a little forward of it and turned with the pelvis; a lying
surface as long as the body plus 20 cm and ``lie_width_m`` wide, along the body.
:func:`is_supported` says whether a placed object already carries it (the support's centre within
the object's footprint and the object's top no lower than the support's top less 15 cm).
"""
from __future__ import annotations

import math

import numpy as np

from .shapes import Shape, box_shape

SUPPORT = {
    "min_s": 0.5,
    "sit_pelvis": (0.35, 0.65),
    "still_mps": 0.25,
    "ankle_m": 0.2,
    "toe_m": 0.15,
    "upright_min": 0.6,
    "sit_offset_m": 0.2,
    "lie_upright_max": 0.5,
    "lie_max_m": 1.2,
    "lie_level_m": 0.3,
    "lie_surface_m": 0.2,
    "margin_m": 0.15,            # pelvis joint above the seat (hip joints + thigh), body surface unknown
    "contact_margin_m": 0.01,
    "seat_size": (0.45, 0.45),
    "seat_forward_m": 0.05,
    "lie_width_m": 0.9,
    "merge_m": 0.3,
    "supported_tol_m": 0.1,
    "supported_drop_m": 0.15,
    "body_frames": 30,
}


def _runs(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return [(int(a), int(b)) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)) if b - a >= min_len]


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    """Moving average along axis 0 (edges padded), so one noisy frame does not break a run."""
    if len(x) < 3 or k < 2:
        return x.copy()
    k = min(k, len(x)) // 2 * 2 + 1
    pad = np.concatenate([np.repeat(x[:1], k // 2, 0), x, np.repeat(x[-1:], k // 2, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), pad]), 0)
    return (c[k:] - c[:-k]) / k


def frame_tests(motion, cfg: dict | None = None) -> dict:
    """Per-frame booleans ``sit`` and ``lie`` (see the module doc) and the quantities behind them."""
    from scenemi.core.skeleton import JOINT_INDEX as J

    C = {**SUPPORT, **(cfg or {})}
    j = np.asarray(motion.joints, float)
    fps = float(motion.fps)
    T = len(j)
    js = _smooth(j, max(1, int(round(0.2 * fps))))
    pel, head = js[:, J["pelvis"]], js[:, J["head"]]
    vel = np.gradient(pel, axis=0) * fps if T > 1 else np.zeros_like(pel)
    speed = np.linalg.norm(vel, axis=1)
    ankles = js[:, [J["l_ankle"], J["r_ankle"]]]
    toes = js[:, [J["l_foot"], J["r_foot"]]]
    trunk = js[:, J["spine3"]] - pel
    upright = trunk[:, 2] / np.maximum(np.linalg.norm(trunk, axis=1), 1e-9)
    offset = np.linalg.norm(pel[:, :2] - ankles[:, :, :2].mean(1), axis=1)
    valid = np.ones(T, bool) if motion.valid is None else np.asarray(motion.valid, bool)
    lo, hi = C["sit_pelvis"]
    still = speed < C["still_mps"]
    sit = (valid & still & (pel[:, 2] >= lo) & (pel[:, 2] <= hi) & (ankles[..., 2].max(1) < C["ankle_m"])
           & (toes[..., 2].max(1) < C["toe_m"]) & (upright > C["upright_min"]) & (offset >= C["sit_offset_m"]))
    lie = (valid & still & (np.abs(upright) < C["lie_upright_max"]) & (pel[:, 2] < C["lie_max_m"])
           & (head[:, 2] < C["lie_max_m"]) & (np.abs(head[:, 2] - pel[:, 2]) < C["lie_level_m"]))
    return {"sit": sit, "lie": lie, "pelvis": pel, "head": head, "speed": speed, "upright": upright,
            "offset": offset, "fps": fps}


def _yaw_of(motion, frames) -> float:
    """Mean facing of the pelvis (canonical +z forward) over ``frames``, as an object yaw (front
    +y of the object frame turned onto it)."""
    fwd = motion.local_rotmats[frames, 0] @ np.array([0.0, 0.0, 1.0])
    f = fwd[:, :2].mean(0)
    n = np.linalg.norm(f)
    f = f / n if n > 1e-9 else np.array([0.0, 1.0])
    return math.atan2(-f[0], f[1])


def find_supports(motion, body=None, cfg: dict | None = None) -> list[dict]:
    """The supports the motion implies (see the module doc), longest first, one per place.

    ``body``: a :class:`~scenemi.core.body.BodyModel` to read the seat height from the posed
    surface (None: from the pelvis). Each support: ``{"type": "sit" | "lie", "frames": [first,
    last], "top": m, "centre": [x, y], "yaw": rad, "size": [w, d, h]}``."""
    C = {**SUPPORT, **(cfg or {})}
    ft = frame_tests(motion, C)
    min_len = max(2, int(round(C["min_s"] * ft["fps"])))
    out = []
    for kind in ("sit", "lie"):
        for a, b in _runs(ft[kind], min_len):
            fr = np.arange(a, b)
            sub = fr[np.unique(np.linspace(0, len(fr) - 1, min(len(fr), C["body_frames"])).round().astype(int))]
            pel = ft["pelvis"][fr]
            verts = None
            if body is not None:
                verts = np.asarray(body.pose(motion.local_rotmats[sub].astype(np.float32),
                                             motion.transl[sub].astype(np.float32), motion.skeleton))
            if kind == "sit":
                sup = _sit_support(motion, fr, sub, pel, verts, C)
            else:
                sup = _lie_support(motion, fr, sub, ft, verts, C)
            if sup is not None:
                sup["frames"] = [int(a), int(b - 1)]
                out.append(sup)
    out.sort(key=lambda s: -(s["frames"][1] - s["frames"][0]))
    kept = []
    for s in out:       # one support per place: the longest episode there
        if all(s["type"] != k["type"] or np.linalg.norm(np.subtract(s["centre"], k["centre"])) > C["merge_m"]
               for k in kept):
            kept.append(s)
    return kept


def _sit_support(motion, fr, sub, pel, verts, C) -> dict | None:
    pxy = np.median(pel[:, :2], 0)
    if verts is not None:
        P = motion.joints[sub, 0]
        near = np.linalg.norm(verts[..., :2] - P[:, None, :2], axis=2) < 0.15
        under = near & (verts[..., 2] < P[:, None, 2])
        lows = [float(v[u, 2].min()) for v, u in zip(verts, under) if u.any()]
        top = (float(np.median(lows)) if lows else float(np.median(pel[:, 2])) - C["margin_m"]) - C["contact_margin_m"]
        src = "body_surface" if lows else "pelvis"
    else:
        top = float(np.median(pel[:, 2])) - C["margin_m"]
        src = "pelvis"
    if top < 0.1:
        return None
    yaw = _yaw_of(motion, fr)
    fwd = np.array([-math.sin(yaw), math.cos(yaw)])
    c = pxy + fwd * C["seat_forward_m"]
    w, d = C["seat_size"]
    return {"type": "sit", "top": round(top, 4), "centre": [float(c[0]), float(c[1])], "yaw": yaw,
            "size": [float(w), float(d), round(top, 4)], "height_from": src,
            "pelvis_z": round(float(np.median(pel[:, 2])), 4)}


def _lie_support(motion, fr, sub, ft, verts, C) -> dict | None:
    pel, head = ft["pelvis"][fr], ft["head"][fr]
    if verts is not None:
        surface = float(np.median(verts[..., 2].min(1)))
        src = "body_surface"
    else:
        surface = float(np.median(np.minimum(pel[:, 2], head[:, 2]))) - C["margin_m"]
        src = "pelvis"
    if surface <= C["lie_surface_m"]:
        return None                                        # on the floor: the floor carries it
    axis = np.median(head[:, :2] - pel[:, :2], 0)
    n = np.linalg.norm(axis)
    axis = axis / n if n > 1e-6 else np.array([0.0, 1.0])
    side = np.array([-axis[1], axis[0]])
    pxy = np.median(pel[:, :2], 0)
    if verts is not None:
        a = (verts[..., :2] - pxy) @ axis
        lo, hi = float(np.median(a.min(1))), float(np.median(a.max(1)))
    else:
        lo, hi = -1.0, float(n) + 0.3
    length = hi - lo + 0.2
    c = pxy + axis * (lo + hi) / 2
    top = surface - C["contact_margin_m"]
    # object frame: the length along y (a bed's front-back), so the yaw turns +y onto the body axis
    yaw = math.atan2(-axis[0], axis[1])
    return {"type": "lie", "top": round(top, 4), "centre": [float(c[0]), float(c[1])], "yaw": yaw,
            "size": [float(C["lie_width_m"]), round(length, 4), round(top, 4)], "height_from": src,
            "side": side.tolist()}


def is_supported(support: dict, placed: list[dict], cfg: dict | None = None) -> str | None:
    """The id of a placed object that already carries ``support`` (None when none does).

    ``placed``: records with ``id``, ``pose`` (4x4 object -> world, rigid) and ``size`` (w, d, h of
    the object frame, base on z = 0, centred)."""
    C = {**SUPPORT, **(cfg or {})}
    c = np.array([support["centre"][0], support["centre"][1]])
    for o in placed:
        M = np.asarray(o["pose"], float)
        w, d, h = o["size"]
        q = M[:2, :2].T @ (c - M[:2, 3])
        top = M[2, 3] + h
        if (abs(q[0]) <= w / 2 + C["supported_tol_m"] and abs(q[1]) <= d / 2 + C["supported_tol_m"]
                and top >= support["top"] - C["supported_drop_m"]):
            return str(o["id"])
    return None


def support_shape(support: dict, shape_id: str) -> tuple[Shape, np.ndarray]:
    """The support's box (object frame) and its params (yaw, x, y, 0)."""
    shape = box_shape(shape_id, support["size"], kind="support", source="support")
    return shape, np.array([support["yaw"], support["centre"][0], support["centre"][1], 0.0])
