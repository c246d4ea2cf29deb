"""Every metric the paper reports: foot skating, smoothness, keyframe/position error, collision;
and the world-frame-from-video metrics of WHAM / GVHMR (RTE, W-MPJPE, WA-MPJPE) with the camera
checks of the front end (relative camera rotation, camera height, path length, head above toes).

Plain numpy, vectorised. Joints are SMPL-22 world positions ``(T, 22, 3)``, z up, floor at
z = 0, metres; ``fps`` frames per second. All thresholds live in the constants block below (and
in :data:`CONSTANTS`, so a report can print them next to the numbers).

Valid masks: every function takes an optional ``valid`` ``(T,)`` bool. Per-frame metrics use only
valid frames; a metric built on a window of k consecutive frames (k = 2 for velocity / skating,
3 for acceleration, 4 for jerk) uses only windows whose k frames are all valid, and averages over
those windows. Joint values of invalid frames are never read (they may be NaN).
"""
from __future__ import annotations

import numpy as np

from scenemi.errors import InputError
from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS, JOINT_INDEX, NUM_JOINTS

__all__ = [
    "CONSTANTS", "foot_skating", "foot_skating_prox", "accel", "jerk", "mpje", "mpje_key",
    "mpje_all", "collision", "aggregate", "compute_metrics", "METRIC_KEYS",
    "rigid_align", "apply_similarity", "rte", "w_mpjpe", "wa_mpjpe", "smooth_path", "path_length",
    "head_above_toes", "camera_rotation_error_deg", "camera_height_error", "compute_world_metrics",
    "WORLD_METRIC_KEYS",
]

# ------------------------------------------------------------------------------ constants
# foot skating, GMD / OmniControl / CondMDI family: a toe joint (FOOT_JOINTS) is in contact when
# its height is below this in both frames of a step (m)
FOOT_HEIGHT_THRESH = 0.05
# ... and skates when its horizontal (xy) speed over that step exceeds this (m/s)
FOOT_SPEED_THRESH = 0.5
# window (frames, centred, edge-padded moving average) for the "smoothed" foot-skating variant
FOOT_SMOOTH_WINDOW = 5
# foot skating, RoHM PROX variant: a foot is in contact when its ankle is below this (m) ...
PROX_ANKLE_HEIGHT_THRESH = 0.15
# ... and its toe below this (m), in both frames of a step
PROX_TOE_HEIGHT_THRESH = 0.10
# ... and skates when its horizontal (xy) speed exceeds this (m/s)
PROX_SPEED_THRESH = 0.10
# a body point penetrates the scene when its sdf is below -COLLISION_TOL (m)
COLLISION_TOL = 0.0
# a frame is "in contact" when some body point has |sdf| below this (m)
CONTACT_DIST = 0.02
# default frame rate of the project's motion (frames/s); every function takes fps explicitly
DEFAULT_FPS = 30.0
# W-MPJPE / WA-MPJPE (WHAM, GVHMR): the sequence is cut into segments of this many frames
# (the last one shorter), each aligned on its own (frames)
WORLD_SEGMENT = 100
# path length: the root path is smoothed by a centred moving average over about this long (s),
# so frame-to-frame jitter does not count as distance
PATH_SMOOTH_S = 0.5

CONSTANTS: dict[str, float] = {
    "FOOT_HEIGHT_THRESH": FOOT_HEIGHT_THRESH,
    "FOOT_SPEED_THRESH": FOOT_SPEED_THRESH,
    "FOOT_SMOOTH_WINDOW": FOOT_SMOOTH_WINDOW,
    "PROX_ANKLE_HEIGHT_THRESH": PROX_ANKLE_HEIGHT_THRESH,
    "PROX_TOE_HEIGHT_THRESH": PROX_TOE_HEIGHT_THRESH,
    "PROX_SPEED_THRESH": PROX_SPEED_THRESH,
    "COLLISION_TOL": COLLISION_TOL,
    "CONTACT_DIST": CONTACT_DIST,
    "DEFAULT_FPS": DEFAULT_FPS,
    "WORLD_SEGMENT": WORLD_SEGMENT,
    "PATH_SMOOTH_S": PATH_SMOOTH_S,
}

# the keys compute_metrics can return, in order
METRIC_KEYS = (
    "foot_skating", "foot_skating_smoothed", "foot_skating_prox", "accel", "jerk",
    "mpje_key", "mpje_all", "collision_frame_ratio", "penetration_max", "contact_ratio",
)
# the keys compute_world_metrics returns, in order
WORLD_METRIC_KEYS = ("rte", "w_mpjpe100", "wa_mpjpe100", "path_length_ratio", "head_above_toes")


# ------------------------------------------------------------------------------ validation
def _check_fps(fps) -> float:
    try:
        f = float(fps)
    except (TypeError, ValueError):
        raise InputError(None, f"fps must be a number, got {fps!r}") from None
    if not np.isfinite(f) or f <= 0:
        raise InputError(None, f"fps must be a positive finite number, got {fps!r}")
    return f


def _check_valid(valid, T: int) -> np.ndarray:
    if valid is None:
        return np.ones(T, dtype=bool)
    v = np.asarray(valid)
    if v.shape != (T,):
        raise InputError(None, f"valid mask must have shape ({T},), got {v.shape}")
    if v.dtype != bool:
        if not np.isin(v, (0, 1)).all():
            raise InputError(None, "valid mask must be boolean")
        v = v.astype(bool)
    return v


def _check_joints(joints, min_frames: int, what: str, valid=None, name: str = "joints"):
    """-> (joints float64 (T, 22, 3), valid (T,) bool). Checks shape, length and finiteness."""
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(None, f"{name} must have shape (T, {NUM_JOINTS}, 3), got {j.shape}")
    T = j.shape[0]
    if T < min_frames:
        raise InputError(None, f"{what} needs at least {min_frames} frames, got {T}")
    v = _check_valid(valid, T)
    bad = ~np.isfinite(j[v]).all(axis=(1, 2))
    if bad.any():
        first = int(np.flatnonzero(v)[np.flatnonzero(bad)[0]])
        raise InputError(None, f"{name} contain NaN or infinite values ({int(bad.sum())} frame(s), "
                               f"first at frame {first})")
    return j, v


def _windows(valid: np.ndarray, k: int, what: str) -> np.ndarray:
    """(T-k+1,) bool: windows of k consecutive frames that are all valid; at least one."""
    T = len(valid)
    w = np.ones(T - k + 1, dtype=bool)
    for i in range(k):
        w &= valid[i:T - k + 1 + i]
    if not w.any():
        raise InputError(None, f"{what} needs a run of at least {k} consecutive valid frames; "
                               f"{int(valid.sum())} of {T} frames are valid but no such run exists")
    return w


def _runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    d = np.diff(np.concatenate([[0], valid.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _smooth(x: np.ndarray, window: int, valid: np.ndarray) -> np.ndarray:
    """Centred moving average over axis 0 with edge padding, separately inside each valid run."""
    if window <= 1:
        return x
    if window % 2 == 0:
        raise InputError(None, f"smoothing window must be odd, got {window}")
    h = window // 2
    out = x.copy()
    for a, b in _runs(valid):
        seg = x[a:b]
        pad = np.concatenate([np.repeat(seg[:1], h, 0), seg, np.repeat(seg[-1:], h, 0)])
        c = np.cumsum(np.concatenate([np.zeros_like(pad[:1]), pad]), axis=0)
        out[a:b] = (c[window:] - c[:-window]) / window
    return out


# ------------------------------------------------------------------------------ foot skating
def _skating(toe: np.ndarray, fps: float, speed_thresh: float, contact: np.ndarray,
             both: bool, steps: np.ndarray) -> float:
    """toe (T, 2, 3); contact (T-1, 2) per step; ratio of skating steps among ``steps``."""
    speed = np.linalg.norm(np.diff(toe[..., :2], axis=0), axis=-1) * fps     # (T-1, 2)
    skate = contact & (speed > speed_thresh)
    step = skate.all(axis=1) if both else skate.any(axis=1)
    return float(step[steps].mean())


def foot_skating(joints, fps, height_thresh: float = FOOT_HEIGHT_THRESH,
                 speed_thresh: float = FOOT_SPEED_THRESH, smooth: int = 0, valid=None) -> float:
    """Foot-skating ratio (GMD / OmniControl / CondMDI family), in [0, 1].

    On the toe joints ``FOOT_JOINTS`` (l_foot, r_foot): a foot is in contact at step t -> t+1 when
    its z < ``height_thresh`` in both frames; it skates when its horizontal (xy) speed
    ``|xy[t+1] - xy[t]| * fps`` > ``speed_thresh``. A step skates when either foot skates;
    the ratio is skating steps / (T - 1) (valid steps only with a mask). ``smooth`` (odd, e.g. 5)
    first smooths the positions with a centred moving average of that many frames (edge-padded).
    """
    fps = _check_fps(fps)
    j, v = _check_joints(joints, 2, "foot skating", valid)
    steps = _windows(v, 2, "foot skating")
    toe = _smooth(j[:, list(FOOT_JOINTS)], int(smooth), v)
    z = toe[..., 2]
    contact = (z[:-1] < height_thresh) & (z[1:] < height_thresh)
    return _skating(toe, fps, speed_thresh, contact, both=False, steps=steps)


def foot_skating_prox(joints, fps, ankle_thresh: float = PROX_ANKLE_HEIGHT_THRESH,
                      toe_thresh: float = PROX_TOE_HEIGHT_THRESH,
                      speed_thresh: float = PROX_SPEED_THRESH, valid=None) -> float:
    """Foot-skating ratio, RoHM's PROX variant, in [0, 1].

    Exactly what is computed: for each foot (left: ankle 7 / toe 10, right: ankle 8 / toe 11) the
    foot is in contact at step t -> t+1 when its ankle z < ``ankle_thresh`` AND its toe z <
    ``toe_thresh`` in both frames t and t+1; the foot's speed is the horizontal (xy) speed of its
    toe joint over the step, ``|xy[t+1] - xy[t]| * fps``. Step t skates when BOTH feet are in
    contact AND BOTH feet move faster than ``speed_thresh``. The ratio is skating steps / (T - 1)
    (valid steps only with a mask). No smoothing.
    """
    fps = _check_fps(fps)
    j, v = _check_joints(joints, 2, "foot skating (PROX)", valid)
    steps = _windows(v, 2, "foot skating (PROX)")
    toe = j[:, list(FOOT_JOINTS)]
    ankle_z = j[:, list(ANKLE_JOINTS), 2]
    down = (ankle_z < ankle_thresh) & (toe[..., 2] < toe_thresh)              # (T, 2)
    contact = down[:-1] & down[1:]
    return _skating(toe, fps, speed_thresh, contact, both=True, steps=steps)


# ------------------------------------------------------------------------------ smoothness
def accel(joints, fps, valid=None) -> float:
    """Mean acceleration magnitude (m/s^2): mean over frames and joints of
    ``|x[t+1] - 2 x[t] + x[t-1]| * fps^2``."""
    fps = _check_fps(fps)
    j, v = _check_joints(joints, 3, "acceleration", valid)
    w = _windows(v, 3, "acceleration")
    a = j[2:] - 2.0 * j[1:-1] + j[:-2]
    return float(np.linalg.norm(a[w], axis=-1).mean() * fps ** 2)


def jerk_per_span(joints, fps) -> np.ndarray:
    """(T - 3,) jerk magnitude (m/s^3) of each 4-frame span t..t+3, mean over joints of
    ``|x[t+3] - 3 x[t+2] + 3 x[t+1] - x[t]| * fps^3``."""
    j = np.asarray(joints, np.float64)
    d = j[3:] - 3.0 * j[2:-1] + 3.0 * j[1:-2] - j[:-3]
    return np.linalg.norm(d, axis=-1).mean(-1) * float(fps) ** 3


def jerk(joints, fps, valid=None) -> float:
    """Mean jerk magnitude (m/s^3): mean over (valid) spans of :func:`jerk_per_span`, i.e. over
    frames and joints of ``|x[t+3] - 3 x[t+2] + 3 x[t+1] - x[t]| * fps^3``."""
    fps = _check_fps(fps)
    j, v = _check_joints(joints, 4, "jerk", valid)
    w = _windows(v, 4, "jerk")
    return float(jerk_per_span(j, fps)[w].mean())


# ------------------------------------------------------------------------------ position error
def _frame_index(frames, T: int) -> np.ndarray:
    f = np.asarray(frames)
    if f.dtype == bool:
        if f.shape != (T,):
            raise InputError(None, f"boolean frame mask must have shape ({T},), got {f.shape}")
        return np.flatnonzero(f)
    f = f.reshape(-1)
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.number) or not np.all(np.mod(f, 1) == 0):
            raise InputError(None, "frame indices must be integers")
    f = f.astype(np.int64)
    if f.size and (f.min() < -T or f.max() >= T):
        raise InputError(None, f"frame indices out of range for {T} frames: {f.min()}..{f.max()}")
    return np.unique(np.where(f < 0, f + T, f))


def mpje(joints, reference, frames=None, valid=None) -> float:
    """Mean per-joint position error (m): mean over ``frames`` (indices or a (T,) bool mask; all
    frames when None) and joints of ``|joints - reference|``. With ``valid``, frames that are not
    valid are dropped."""
    j = np.asarray(joints, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(None, f"joints must have shape (T, {NUM_JOINTS}, 3), got {j.shape}")
    if r.shape != j.shape:
        raise InputError(None, f"reference shape {r.shape} differs from joints shape {j.shape}")
    T = j.shape[0]
    v = _check_valid(valid, T)
    idx = np.arange(T) if frames is None else _frame_index(frames, T)
    idx = idx[v[idx]]
    if idx.size == 0:
        raise InputError(None, "position error needs at least 1 (valid) frame, got 0")
    jj, rr = j[idx], r[idx]
    for name, a in (("joints", jj), ("reference", rr)):
        if not np.isfinite(a).all():
            raise InputError(None, f"{name} contain NaN or infinite values in the evaluated frames")
    return float(np.linalg.norm(jj - rr, axis=-1).mean())


def mpje_key(joints, reference, key_frames, valid=None) -> float:
    """MPJE (m) at the keyframes only."""
    return mpje(joints, reference, key_frames, valid)


def mpje_all(joints, reference, valid=None) -> float:
    """MPJE (m) over all (valid) frames."""
    return mpje(joints, reference, None, valid)


# ------------------------------------------------------------------------------ collision
def collision(vertices, scene, tol: float = COLLISION_TOL, contact_dist: float = CONTACT_DIST,
              valid=None) -> dict[str, float]:
    """Body-scene collision and contact for one sequence.

    ``vertices`` (T, V, 3) are body surface points (mesh vertices) in the world; ``scene`` a
    :class:`scenemi.core.scene.Scene`. All T * V points are queried at once (the scene chunks).

    * ``collision_frame_ratio``: fraction of (valid) frames with some point at sdf < -``tol``.
    * ``penetration_max``: max over (valid) frames of the frame's deepest penetration,
      ``max(clip(-sdf, 0))`` (m). Averaging over sequences is :func:`aggregate`'s job.
    * ``contact_ratio``: fraction of (valid) frames with some point at ``|sdf| < contact_dist``
      (a point on either side of the surface within ``contact_dist``; a body that is deep in the
      geometry with no point near the surface is not "in contact").

    Against a point-cloud scene sdf is never negative: collision is always 0 there.
    """
    x = np.asarray(vertices, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[1] == 0:
        raise InputError(None, f"vertices must have shape (T, V, 3) with V > 0, got {x.shape}")
    T, V = x.shape[:2]
    if T < 1:
        raise InputError(None, "collision needs at least 1 frame, got 0")
    v = _check_valid(valid, T)
    if not v.any():
        raise InputError(None, "collision needs at least 1 valid frame, got 0")
    xv = x[v]
    if not np.isfinite(xv).all():
        raise InputError(None, "vertices contain NaN or infinite values")
    sdf = scene.sdf(xv.reshape(-1, 3)).reshape(len(xv), V)
    pen = np.clip(-sdf, 0.0, None).max(axis=1)
    return {
        "collision_frame_ratio": float((sdf < -tol).any(axis=1).mean()),
        "penetration_max": float(pen.max()),
        "contact_ratio": float((np.abs(sdf) < contact_dist).any(axis=1).mean()),
    }


def floor_contact_ratio(vertices, floor_z: float = 0.0, contact_dist: float = CONTACT_DIST, valid=None) -> float:
    """``contact_ratio`` against the floor plane alone: fraction of (valid) frames with some body
    surface point (``vertices`` (T, V, 3), z up) within ``contact_dist`` of z = ``floor_z``. A
    walking or standing person touches the floor in every frame (the rendered clips' truth: 1.0);
    a body that floats above it does not, and its feet, above the foot-skating contact height,
    hide their sliding from that metric."""
    x = np.asarray(vertices, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[1] == 0:
        raise InputError(None, f"vertices must have shape (T, V, 3) with V > 0, got {x.shape}")
    v = _check_valid(valid, len(x))
    if not v.any():
        raise InputError(None, "floor contact needs at least 1 valid frame, got 0")
    return float((np.abs(x[v, :, 2] - floor_z) < contact_dist).any(axis=1).mean())


def aggregate(metric_dicts) -> dict[str, float]:
    """Average each key over several sequences' metric dicts (a key missing from some dicts is
    averaged over the dicts that have it). Keys keep the order of first appearance."""
    ds = list(metric_dicts)
    if not ds:
        raise InputError(None, "aggregate needs at least 1 metric dict, got 0")
    keys: list[str] = []
    for d in ds:
        keys += [k for k in d if k not in keys]
    return {k: float(np.mean([float(d[k]) for d in ds if k in d])) for k in keys}


# ------------------------------------------------------------------------------ all together
def compute_metrics(joints, fps, reference=None, key_frames=None, vertices=None, scene=None,
                    valid=None) -> dict[str, float]:
    """All metrics of one sequence, as plain Python floats (JSON-serialisable).

    Always: ``foot_skating``, ``foot_skating_smoothed`` (FOOT_SMOOTH_WINDOW), ``foot_skating_prox``,
    ``accel``, ``jerk`` (so joints need at least 4 frames). With ``reference`` (T, 22, 3):
    ``mpje_all``, and with ``key_frames`` too, ``mpje_key``. With ``vertices`` (T, V, 3) and
    ``scene``: ``collision_frame_ratio``, ``penetration_max``, ``contact_ratio``. ``valid`` (T,)
    bool restricts every metric to valid frames / fully valid windows.
    """
    fps = _check_fps(fps)
    j, v = _check_joints(joints, 4, "compute_metrics (jerk)", valid)
    out = {
        "foot_skating": foot_skating(j, fps, valid=v),
        "foot_skating_smoothed": foot_skating(j, fps, smooth=FOOT_SMOOTH_WINDOW, valid=v),
        "foot_skating_prox": foot_skating_prox(j, fps, valid=v),
        "accel": accel(j, fps, valid=v),
        "jerk": jerk(j, fps, valid=v),
    }
    if reference is not None:
        if key_frames is not None:
            out["mpje_key"] = mpje_key(j, reference, key_frames, valid=v)
        out["mpje_all"] = mpje_all(j, reference, valid=v)
    if vertices is not None and scene is not None:
        vx = np.asarray(vertices)
        if vx.ndim != 3 or vx.shape[0] != j.shape[0]:
            raise InputError(None, f"vertices must have shape ({j.shape[0]}, V, 3) to match the joints, "
                                   f"got {vx.shape}")
        out.update(collision(vx, scene, valid=v))
    return {k: float(out[k]) for k in METRIC_KEYS if k in out}


# ------------------------------------------------------------------------------ world frame
# An estimated world (camera + floor from a monocular video) differs from the true one by an
# unknown rigid transform (at least a yaw about the vertical and a horizontal shift). These
# metrics align the estimate onto the truth first, as WHAM (Shin et al. 2024) and GVHMR (Shen et
# al. 2024) do, with their evaluation code's definitions.
def rigid_align(X, Y, with_scale: bool = False):
    """Least-squares alignment of point sets: ``(s, R, t)`` minimising
    ``sum_i |s R x_i + t - y_i|^2`` (Umeyama 1991; Kabsch when ``with_scale`` is False, s = 1).

    ``X``, ``Y`` ``(..., N, 3)`` corresponding points (leading dimensions are batches). R is a
    proper rotation (det +1, a reflection is never returned); ``s`` ``(...,)``, ``R``
    ``(..., 3, 3)``, ``t`` ``(..., 3)``. With the scale, ``s = tr(D S) / var(X)`` (1 when X has
    no spread). Apply with :func:`apply_similarity`.
    """
    x = np.asarray(X, dtype=np.float64)
    y = np.asarray(Y, dtype=np.float64)
    if x.ndim < 2 or x.shape[-1] != 3 or x.shape[-2] < 1:
        raise InputError(None, f"point sets must have shape (..., N, 3) with N >= 1, got {x.shape}")
    if y.shape != x.shape:
        raise InputError(None, f"point sets differ in shape: {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise InputError(None, "point sets contain NaN or infinite values")
    mx, my = x.mean(-2), y.mean(-2)
    x0, y0 = x - mx[..., None, :], y - my[..., None, :]
    C = np.swapaxes(y0, -1, -2) @ x0 / x.shape[-2]                       # (..., 3, 3) cov(y, x)
    U, D, Vt = np.linalg.svd(C)
    d = np.where(np.linalg.det(U @ Vt) < 0, -1.0, 1.0)
    S = np.ones(D.shape)
    S[..., 2] = d
    R = (U * S[..., None, :]) @ Vt
    if with_scale:
        var = (x0 ** 2).sum((-1, -2)) / x.shape[-2]
        s = np.where(var > 0, (D * S).sum(-1) / np.where(var > 0, var, 1.0), 1.0)
    else:
        s = np.ones(x.shape[:-2])
    t = my - s[..., None] * (R @ mx[..., None])[..., 0]
    return s, R, t


def apply_similarity(s, R, t, X) -> np.ndarray:
    """``s R x + t`` for every point of ``X`` ``(..., N, 3)`` (the output of :func:`rigid_align`)."""
    X = np.asarray(X, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    return s[..., None, None] * (X @ np.swapaxes(R, -1, -2)) + np.asarray(t)[..., None, :]


def _check_points(p, min_frames: int, what: str, valid=None, name: str = "root"):
    """-> (points float64 (T, 3), valid (T,) bool) with at least ``min_frames`` valid frames."""
    x = np.asarray(p, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InputError(None, f"{name} must have shape (T, 3), got {x.shape}")
    v = _check_valid(valid, x.shape[0])
    if int(v.sum()) < min_frames:
        raise InputError(None, f"{what} needs at least {min_frames} valid frames, got {int(v.sum())}")
    if not np.isfinite(x[v]).all():
        raise InputError(None, f"{name} contains NaN or infinite values in valid frames")
    return x, v


def rte(pred_root, true_root, valid=None) -> float:
    """Root trajectory error (%), WHAM / GVHMR ``compute_rte``.

    The estimated root trajectory ``pred_root`` (T, 3) is aligned onto ``true_root`` (T, 3) by one
    rigid transform (rotation + translation, no scale; :func:`rigid_align` over all valid frames);
    RTE = ``100 * mean_t |aligned_t - true_t| / L`` where ``L`` is the length of the true
    trajectory, the sum of ``|true[t+1] - true[t]|`` over consecutive valid frames (unsmoothed, as
    WHAM). An estimate that is only rotated and shifted scores 0; one scaled by ``k`` about any
    point scores ``100 |k - 1| mean_t |true_t - mean(true)| / L``. Raises when L is 0.
    """
    p, v = _check_points(pred_root, 2, "RTE", valid, "pred_root")
    g, _ = _check_points(true_root, 2, "RTE", v, "true_root")
    if g.shape != p.shape:
        raise InputError(None, f"true_root shape {g.shape} differs from pred_root shape {p.shape}")
    p, g = p[v], g[v]
    L = float(np.linalg.norm(np.diff(g, axis=0), axis=-1).sum())
    if not L > 0:
        raise InputError(None, "RTE needs a true trajectory of non-zero length")
    s, R, t = rigid_align(p, g)
    err = np.linalg.norm(apply_similarity(s, R, t, p) - g, axis=-1)
    return float(100.0 * err.mean() / L)


def _segment_errors(pred, true, segment: int, valid, first_two: bool, with_scale: bool, what: str):
    p, v = _check_joints(pred, 2, what, valid, "pred_joints")
    g, _ = _check_joints(true, 2, what, v, "true_joints")
    if g.shape != p.shape:
        raise InputError(None, f"true_joints shape {g.shape} differs from pred_joints shape {p.shape}")
    segment = int(segment)
    if segment < 2:
        raise InputError(None, f"segment must be at least 2 frames, got {segment}")
    errs = []
    for a in range(0, len(p), segment):
        idx = a + np.flatnonzero(v[a:a + segment])
        if len(idx) < 2:                       # nothing to align on
            continue
        fit = idx[:2] if first_two else idx
        s, R, t = rigid_align(p[fit].reshape(-1, 3), g[fit].reshape(-1, 3), with_scale)
        errs.append(np.linalg.norm(apply_similarity(s, R, t, p[idx]) - g[idx], axis=-1).mean(-1))
    if not errs:
        raise InputError(None, f"{what} needs a segment with at least 2 valid frames")
    return np.concatenate(errs)


def w_mpjpe(pred_joints, true_joints, segment: int = WORLD_SEGMENT, valid=None,
            with_scale: bool = True) -> float:
    """W-MPJPE (m), WHAM / GVHMR (W-MPJPE100 for ``segment`` = 100).

    The sequence is cut into segments of ``segment`` frames (the last one shorter). Each segment
    of the estimate is aligned onto the truth by the one transform that fits all joints of its
    first two (valid) frames (``first_align_joints``: Umeyama with scale, as WHAM / GVHMR's
    code; ``with_scale=False`` for a rigid fit), applied to the whole segment; W-MPJPE is the mean
    over all (valid) frames of the mean joint distance. So it measures how the estimate drifts
    from its start within the segment: position, heading and scale drift all count. Segments
    with fewer than 2 valid frames are skipped.
    """
    return float(_segment_errors(pred_joints, true_joints, segment, valid, True, with_scale,
                                 "W-MPJPE").mean())


def wa_mpjpe(pred_joints, true_joints, segment: int = WORLD_SEGMENT, valid=None,
             with_scale: bool = True) -> float:
    """WA-MPJPE (m), WHAM / GVHMR (WA-MPJPE100 for ``segment`` = 100): as :func:`w_mpjpe`, but
    each segment is aligned on all joints of all its (valid) frames (``global_align_joints``,
    with scale as their code; ``with_scale=False`` for a rigid fit)."""
    return float(_segment_errors(pred_joints, true_joints, segment, valid, False, with_scale,
                                 "WA-MPJPE").mean())


def _smooth_linear(x: np.ndarray, h: int) -> np.ndarray:
    """Centred moving average of 2h+1 frames over axis 0, the ends padded by point reflection
    (``2 x[0] - x[k]``), so a constant-velocity path is left exactly as it is."""
    h = min(int(h), len(x) - 1)
    if h < 1:
        return x
    pad = np.concatenate([2 * x[:1] - x[h:0:-1], x, 2 * x[-1:] - x[-2:-h - 2:-1]])
    # window means (not cumulative-sum differences): a still path stays exactly still
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * h + 1, axis=0).mean(-1)


def smooth_path(root, fps, smooth_s: float = PATH_SMOOTH_S, valid=None, what: str = "path smoothing") -> np.ndarray:
    """The root path ``root`` (T, 3) smoothed so jitter does not count; NaN at invalid frames.

    Inside each run of valid frames, a centred moving average of ``2 h + 1`` frames,
    ``h = round(smooth_s * fps) // 2`` (15 frames = 0.5 s at 30 fps; the ends padded by point
    reflection so a straight constant-speed path is kept exactly, and h shrinks for runs
    shorter than the window). ``smooth_s = 0`` keeps the path as it is.
    """
    fps = _check_fps(fps)
    x, v = _check_points(root, 1, what, valid)
    h = int(round(float(smooth_s) * fps)) // 2
    out = np.full_like(x, np.nan)
    for a, b in _runs(v):
        out[a:b] = _smooth_linear(x[a:b], h)
    return out


def path_length(root, fps, smooth_s: float = PATH_SMOOTH_S, valid=None) -> float:
    """Length (m) of the root path ``root`` (T, 3) after :func:`smooth_path`: the lengths of
    the steps inside the valid runs, summed (gaps between runs are not counted)."""
    p = smooth_path(root, fps, smooth_s, valid, what="path length")
    return float(np.nansum(np.linalg.norm(np.diff(p, axis=0), axis=-1)))


def head_above_toes(joints, valid=None) -> float:
    """Fraction of (valid) frames whose head joint is higher (z) than both toe joints
    (``FOOT_JOINTS``); an upside-down or lying-flipped world shows as a low value."""
    j, v = _check_joints(joints, 1, "head above toes", valid)
    if not v.any():
        raise InputError(None, "head above toes needs at least 1 valid frame, got 0")
    z = j[v][..., 2]
    return float((z[:, JOINT_INDEX["head"]] > z[:, list(FOOT_JOINTS)].max(-1)).mean())


def _rotations(M, name: str) -> np.ndarray:
    m = np.asarray(M, dtype=np.float64)
    if m.shape[-2:] in ((4, 4), (3, 3)) and m.ndim in (2, 3):
        R = m[..., :3, :3]
        R = R[None] if R.ndim == 2 else R
        if len(R) and np.isfinite(R).all():
            return R
    raise InputError(None, f"{name} must be one 3x3/4x4 or (T, 3|4, 3|4) finite matrices, got {m.shape}")


def camera_rotation_error_deg(pred_cam2world, true_cam2world) -> np.ndarray:
    """(T,) angle (degrees) between the estimated and the true camera rotation of each frame
    relative to frame 0: ``angle(P_0^T P_t, Q_0^T Q_t)`` with P, Q the rotations of the
    camera->world transforms. The relative rotation is the same in any world, so the unknown
    yaw (any rotation) of the estimated world does not count; frame 0 is 0 by construction.

    Each input is (T, 4, 4) or (T, 3, 3), or one matrix for a static camera (broadcast to the
    other's T). The angle is ``2 asin(|A - B|_F / sqrt 8)``, accurate for small angles.
    """
    P, Q = _rotations(pred_cam2world, "pred_cam2world"), _rotations(true_cam2world, "true_cam2world")
    if len(P) != len(Q):
        if len(P) == 1:
            P = np.broadcast_to(P, Q.shape)
        elif len(Q) == 1:
            Q = np.broadcast_to(Q, P.shape)
        else:
            raise InputError(None, f"camera paths differ in length: {len(P)} and {len(Q)} frames")
    A = np.swapaxes(P[:1], -1, -2) @ P
    B = np.swapaxes(Q[:1], -1, -2) @ Q
    f = np.linalg.norm(A - B, axis=(-1, -2)) / np.sqrt(8.0)
    return np.degrees(2.0 * np.arcsin(np.clip(f, 0.0, 1.0)))


def camera_height_error(pred, true) -> float:
    """Signed camera height error (m), estimate minus truth (> 0: the camera is estimated too
    high, the world too large). Each argument is a height (m, above the floor z = 0) or a
    camera->world 4x4 / (T, 4, 4), whose first frame's translation z is the height."""
    def height(h, name):
        a = np.asarray(h, dtype=np.float64)
        if a.ndim == 0:
            z = float(a)
        elif a.shape[-2:] == (4, 4) and a.ndim in (2, 3) and a.size:
            z = float(a.reshape(-1, 4, 4)[0, 2, 3])
        else:
            raise InputError(None, f"{name} must be a height or camera->world 4x4 matrices, got shape {a.shape}")
        if not np.isfinite(z):
            raise InputError(None, f"{name} camera height is not finite")
        return z
    return height(pred, "pred") - height(true, "true")


def compute_world_metrics(pred_joints, true_joints, fps, valid=None,
                          segment: int = WORLD_SEGMENT) -> dict[str, float | None]:
    """The world-frame metrics of an estimate against the truth (both (T, 22, 3), the same
    frames): ``rte`` (%, pelvis), ``w_mpjpe100``, ``wa_mpjpe100`` (m), ``path_length_ratio``
    (smoothed pelvis path, estimate / truth) and the estimate's ``head_above_toes``. A metric
    that cannot be computed (a standing person's path of zero length) is None."""
    fps = _check_fps(fps)
    p, v = _check_joints(pred_joints, 2, "world metrics", valid, "pred_joints")
    g, _ = _check_joints(true_joints, 2, "world metrics", v, "true_joints")
    out: dict[str, float | None] = {}

    def attempt(key, f):
        try:
            out[key] = float(f())
        except InputError:
            out[key] = None
    attempt("rte", lambda: rte(p[:, 0], g[:, 0], v))
    attempt("w_mpjpe100", lambda: w_mpjpe(p, g, segment, v))
    attempt("wa_mpjpe100", lambda: wa_mpjpe(p, g, segment, v))

    def ratio():
        true_len = path_length(g[:, 0], fps, valid=v)
        if not true_len > 0:
            raise InputError(None, "the true path has zero length")
        return path_length(p[:, 0], fps, valid=v) / true_len
    attempt("path_length_ratio", ratio)
    attempt("head_above_toes", lambda: head_above_toes(p, v))
    return out
