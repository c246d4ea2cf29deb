"""Every metric the paper reports: foot skating, smoothness, keyframe/position error, collision.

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

from .errors import InputError
from .skeleton import ANKLE_JOINTS, FOOT_JOINTS, NUM_JOINTS

__all__ = [
    "CONSTANTS", "foot_skating", "foot_skating_prox", "accel", "jerk", "mpje", "mpje_key",
    "mpje_all", "collision", "aggregate", "compute_metrics", "METRIC_KEYS",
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
}

# the keys compute_metrics can return, in order
METRIC_KEYS = (
    "foot_skating", "foot_skating_smoothed", "foot_skating_prox", "accel", "jerk",
    "mpje_key", "mpje_all", "collision_frame_ratio", "penetration_max", "contact_ratio",
)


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
    :class:`scenemi.scene.Scene`. All T * V points are queried at once (the scene chunks).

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
