"""Landmarks, foot points and contacts, the body's vertical: what the floor and the world are built from."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from scenemi.errors import InputError
from scenemi.core.metrics import head_above_toes
from scenemi.core.skeleton import ANKLE_HEIGHT, JOINT_INDEX, Skeleton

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


# ----------------------------------------------------------------------------------------
# Contacts of a moving body, an upright floor, the body's own speed, the checks
# ----------------------------------------------------------------------------------------

#: Step contacts (running, jumping, dancing: no foot still for long): a foot touches the floor
#: in the frames where its sole is within ``STEP_BAND_M`` of its lowest height over
#: +-``STEP_WINDOW_S``.
STEP_WINDOW_S = 0.4
STEP_BAND_M = 0.03
#: Fewer still-foot contacts than this fraction of the valid frames (or ``MIN_CONTACTS``):
#: the step contacts are used.
MIN_STILL_FRAC = 0.1
#: A fitted floor normal farther than this (deg) from the body's vertical (or from the vertical
#: vanishing direction, where there is one) is rejected for that direction.
UPRIGHT_MAX_DEG = 15.0
#: A vertical vanishing direction farther than this (deg) from the body's vertical is not taken
#: as the vertical (it is wider than UPRIGHT_MAX_DEG: the body's vertical is the weaker estimate).
VP_BODY_MAX_DEG = 30.0
#: Contacts whose second principal spread is below this (m) lie along a line: their plane can
#: turn about it, so a sharper vertical (SfM floor, vanishing direction) gives the normal.
FLOOR_AREA_MIN_SPREAD_M = 0.5
#: The body's own speed: the pelvis relative to the lower (standing) ankle, smoothed over this (s).
BODY_SPEED_SMOOTH_S = 0.3


def near_step_minimum(h: np.ndarray, ok: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(T,) bool: the frames (among ``ok``) whose height ``h`` is within ``STEP_BAND_M`` of its
    lowest over +-``STEP_WINDOW_S`` (times ``t``, seconds): a foot standing on the floor."""
    out = np.zeros(len(h), bool)
    for i in np.flatnonzero(ok):
        win = ok & (np.abs(t - t[i]) <= STEP_WINDOW_S + 1e-9)
        out[i] = h[i] <= h[win].min() + STEP_BAND_M
    return out


def step_contacts(P: np.ndarray, valid: np.ndarray, groups, heights: np.ndarray, up: np.ndarray,
                  fps: float, times=None) -> dict:
    """Contacts from the foot-height minima of each step (the format of
    :func:`stages.geometry.select_contact_points`; ``speed`` is NaN)."""
    P = np.asarray(P, dtype=np.float64)
    T = len(P)
    up = geo._unit(np.asarray(up, dtype=np.float64))
    t = np.arange(T) / float(fps) if times is None else np.asarray(times, dtype=np.float64)
    valid = np.asarray(valid, bool)
    out_p, out_f, out_k = [], [], []
    for k, g in enumerate(groups):
        sole = P[:, g] - np.asarray(heights)[g][None, :, None] * up     # (T, k, 3)
        h = np.where(np.isfinite(sole).all(-1), sole @ up, np.inf)      # (T, k)
        low = np.argmin(h, 1)
        hk = h[np.arange(T), low]
        for i in np.flatnonzero(near_step_minimum(hk, valid & np.isfinite(hk), t)):
            out_p.append(sole[i, low[i]])
            out_f.append(i)
            out_k.append(k)
    order = np.lexsort((np.asarray(out_k, int), np.asarray(out_f, int))) if out_f else np.zeros(0, int)
    return {"points": np.asarray(out_p, dtype=np.float64).reshape(-1, 3)[order],
            "frames": np.asarray(out_f, dtype=np.int64)[order],
            "feet": np.asarray(out_k, dtype=np.int64)[order],
            "speed": np.full(len(out_f), np.nan)}


def choose_contacts(P, valid, fps, groups, heights, up, times=None, log=None) -> tuple[dict, str]:
    """Still feet, else step minima, else every valid frame's lowest foot point."""
    still = geo.select_contact_points(P, valid, fps, groups, heights=heights, up=up, times=times)
    need = max(MIN_CONTACTS, int(MIN_STILL_FRAC * np.count_nonzero(valid)))
    if len(still["points"]) >= need:
        return still, "still_feet"
    steps = step_contacts(P, valid, groups, heights, up if up is not None else np.array([0.0, -1, 0]), fps, times)
    if log:
        log.info("only %d still-foot contacts (need %d): contacts from the foot-height minima of each "
                 "step (%d)", len(still["points"]), need, len(steps["points"]))
    if len(steps["points"]) >= MIN_CONTACTS:
        return steps, "step_minima"
    if log:
        log.warning("only %d step contacts: using the lowest foot point of every valid frame", len(steps["points"]))
    return _lowest_points(P, groups, heights, up, valid), "lowest_feet"


def upright_floor(points: np.ndarray, body_up: np.ndarray | None, vp_up: np.ndarray | None,
                  scene_up: np.ndarray | None = None, log=None, vp_from: str = "vertical_vp") -> tuple[dict, dict]:
    """The floor through the contacts, upright: up is the side of the floor where the head is.

    The reference vertical, sharpest first: ``scene_up`` (the floor of a structure-from-motion
    cloud: thousands of points), the image's vertical ``vp_up`` (``vp_from`` names it: the vertical
    vanishing direction, or that sharpened by the horizontal lines,
    :func:`stages.geometry.up_from_lines`; used when it is within ``VP_BODY_MAX_DEG`` of the
    body's vertical: a vanishing direction far from it is some other direction), the body's mean vertical (a prior: a lean or a depth-ambiguous torso tilts it).
    The plane fitted to the contacts is kept only when they span an area (second principal
    spread >= ``FLOOR_AREA_MIN_SPREAD_M``: a walk along a line leaves the plane free to turn
    about it) and its normal is within ``UPRIGHT_MAX_DEG`` of the reference and of the body;
    otherwise the normal is the reference (the body's vertical made orthogonal to a long line
    of contacts across the view, :func:`stages.geometry.fit_floor`) and only the offset comes
    from the contacts.
    Returns ``(floor, decision)``; the floor's normal points to the head's side.
    """
    def signed(v):
        v = geo._unit(np.asarray(v, dtype=np.float64))
        return -v if body_up is not None and v @ body_up < 0 else v   # directions have no sign

    ref, ref_from = body_up, "body"
    if vp_up is not None and (body_up is None or geo.angle_deg(signed(vp_up), body_up) <= VP_BODY_MAX_DEG):
        ref, ref_from = signed(vp_up), vp_from
    if scene_up is not None:
        ref, ref_from = signed(scene_up), "sfm_floor"
    sharp = ref_from != "body"
    floor = geo.fit_floor(points, up_hint=ref, min_spread=FLOOR_AREA_MIN_SPREAD_M)
    n = floor["normal"]
    decision = {"reference": ref_from, "fitted_deg": None, "rejected": False, "reason": None,
                "max_deg": UPRIGHT_MAX_DEG, "area_min_spread_m": FLOOR_AREA_MIN_SPREAD_M}
    if ref is None:
        return floor, decision
    if n @ ref < 0:  # fit_floor puts the camera above; the head decides
        floor = {**floor, "normal": -n, "d": -floor["d"], "residuals": -floor["residuals"]}
        n = floor["normal"]
    ang = geo.angle_deg(n, ref)
    decision["fitted_deg"] = ang
    why = []
    if floor["normal_from"] == "points":
        for name, v in ((ref_from, ref), ("body", body_up if sharp else None)):
            if v is not None and geo.angle_deg(n, v) > UPRIGHT_MAX_DEG:
                why.append(f"{geo.angle_deg(n, v):.1f} deg from the {name} vertical (more than {UPRIGHT_MAX_DEG:.0f})")
    elif sharp and ang > 1e-9:
        # contacts along a line: fit_floor turned the vertical to be orthogonal to the line, which
        # a slope of the contacts (depth or scale drift) tilts; a sharp vertical needs no help
        why.append(f"fitted to contacts along a line ({floor['degenerate']}), {ang:.1f} deg from the {ref_from}")
    if why:
        decision.update(rejected=True, reason="the fitted floor normal is " + "; ".join(why))
        if log:
            log.warning("%s: the floor normal is taken from the %s, its offset from the feet",
                        decision["reason"], ref_from)
        X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d, inl = geo._offset(X, np.ones(len(X)), ref, geo.FLOOR_INLIER_M)
        res = X @ ref + d
        rms = float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else float("nan")
        floor = {**floor, "normal": ref, "d": float(d), "inliers": inl, "rms": rms,
                 "n_inliers": int(inl.sum()), "normal_from": ref_from, "residuals": res}
    return floor, decision


def body_speed(joints: np.ndarray, valid: np.ndarray, up: np.ndarray, fps: float) -> dict:
    """The body's own horizontal speed, independent of the camera's translation: the pelvis
    relative to the lower (standing) ankle, whose world position is still while it stands.
    Only frames whose lower ankle is within ``STEP_BAND_M`` of its lowest over
    +-``STEP_WINDOW_S`` count (a runner's flight phases have no standing foot).
    ``joints`` in a frame that does not rotate with the camera (its translation does not matter).
    Returns ``{"median_mps", "p95_mps", "per_frame" (T,)}``."""
    J = np.asarray(joints, dtype=np.float64)
    T = len(J)
    up = geo._unit(up)
    la, ra, pel = JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"], JOINT_INDEX["pelvis"]
    stand = np.where(J[:, la] @ up <= J[:, ra] @ up, la, ra)
    rel = J[:, pel] - J[np.arange(T), stand]
    rel = rel - (rel @ up)[:, None] * up
    v = np.full(T, np.nan)
    ok = np.asarray(valid, bool) & np.isfinite(J[:, [la, ra, pel]]).all((1, 2))
    on_floor = near_step_minimum(J[np.arange(T), stand] @ up, ok, np.arange(T) / float(fps))
    i = np.arange(1, T - 1)
    same = ok[i - 1] & on_floor[i] & ok[i + 1] & (stand[i - 1] == stand[i + 1])
    v[i[same]] = np.linalg.norm(rel[i[same] + 1] - rel[i[same] - 1], axis=1) * fps / 2
    w = max(1, int(round(BODY_SPEED_SMOOTH_S * fps)))
    sm = np.full(T, np.nan)
    for t in range(T):  # a running median: a stance switch or a bad frame is one outlier
        seg = v[max(0, t - w // 2): t + w // 2 + 1]
        seg = seg[np.isfinite(seg)]
        if len(seg):
            sm[t] = np.median(seg)
    f = sm[np.isfinite(sm)]
    return {"median_mps": float(np.median(f)) if len(f) else None,
            "p95_mps": float(np.percentile(f, 95)) if len(f) else None, "per_frame": sm}


def world_checks(joints_w: np.ndarray, valid: np.ndarray, cam_height: float) -> dict:
    """Sanity of the world a clip got: camera height, the head's height, head above toes."""
    J = np.asarray(joints_w, dtype=np.float64)[np.asarray(valid, bool)]
    head = J[:, JOINT_INDEX["head"], 2]
    soles = np.minimum(J[:, JOINT_INDEX["l_foot"], 2], J[:, JOINT_INDEX["r_foot"], 2])
    return {"camera_height_m": float(cam_height),
            "head_above_toes_frac": head_above_toes(J) if len(J) else None,
            "head_height_p95_m": float(np.percentile(head, 95)) if len(J) else None,
            "head_over_sole_median_m": float(np.median(head - soles)) if len(J) else None,
            "lowest_toe_median_m": float(np.median(soles)) if len(J) else None}
