"""BlazePose (MediaPipe Pose, GHUM topology) landmarks -> SMPL-22 joints, and the PnP that places
BlazePose's metric, hip-centred world landmarks in the camera frame.

The 33 landmarks (``LANDMARK_NAMES``; "left" is the person's own left, as in SMPL) are mapped to
the 22 SMPL joints by ONE fixed linear map, ``MAPPING`` (22 x 33, every row sums to 1), so the
same map applies to 3D world landmarks (metres) and to 2D image landmarks (pixels): an affine
combination commutes with any affine change of coordinates, and a rigid move in particular.
The rows, with ``mid_hip = (hip_L + hip_R) / 2``, ``mid_sh`` the same for the shoulders and
``up = mid_sh - mid_hip`` (the torso, about 0.52 m on an adult):

==========  ===================================================================================
SMPL joint  BlazePose landmarks
==========  ===================================================================================
pelvis      ``mid_hip + 0.15 up``: SMPL's pelvis joint sits ~9 cm above its hip joints, and
            BlazePose's hip line is at SMPL's hip-joint height (the torso lengths agree)
l/r_hip     the BlazePose hip pulled towards ``mid_hip`` to 62% of its half-width: BlazePose's
            hips (23/24) are about 0.23 m apart, SMPL's hip joints about 0.14 m (``HIP_WIDTH``)
spine1/2/3  ``pelvis -> neck`` at 0.22 / 0.48 / 0.59 (SMPL's template proportions)
neck        ``mid_sh + 0.10 up`` (the base of the neck, ~5 cm above the shoulder line)
head        mid-ears (7/8)
l/r_collar  ``0.55 neck + 0.45 shoulder - 0.145 up`` (SMPL's clavicle joint, below that line)
l/r_knee    25/26;  l/r_ankle 27/28
l/r_foot    ``0.3 heel + 0.7 foot_index`` (29..32): SMPL's foot joint is the toe base, BlazePose's
            foot index is the toe tip
shoulders   11/12;  elbows 13/14;  wrists 15/16
==========  ===================================================================================

A joint's visibility (``joint_visibility``) is the smallest visibility among the landmarks it
is built from with a weight of 0.1 or more.

:func:`solve_pnp` is the camera pose ``x_cam = R @ x_world + t`` of the world landmarks against
the image landmarks: low-visibility points dropped, OpenCV's SQPnP (no initial guess) or
iterative PnP (from the previous frame), then a few visibility-weighted Gauss-Newton steps.
"""
from __future__ import annotations

import cv2
import numpy as np

from scenemi.core.skeleton import JOINT_NAMES, NUM_JOINTS

#: The 33 BlazePose landmarks, in MediaPipe's order.
LANDMARK_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
)
NUM_LANDMARKS = 33
LM = {n: i for i, n in enumerate(LANDMARK_NAMES)}
#: Heel and foot-index landmarks, left then right.
HEELS = (LM["left_heel"], LM["right_heel"])
TOES = (LM["left_foot_index"], LM["right_foot_index"])

#: Fraction of BlazePose's half hip width kept for SMPL's hip joints.
HIP_WIDTH = 0.62
#: Height of the pelvis joint above BlazePose's hip line, and of the neck above the shoulder line,
#: as fractions of the torso (mid-hip -> mid-shoulder).
PELVIS_UP = 0.15
NECK_UP = 0.10
#: Where spine1/2/3 sit on the pelvis -> neck segment.
SPINE_FRACTIONS = (0.22, 0.48, 0.59)
#: Collar = COLLAR_NECK * neck + (1 - COLLAR_NECK) * shoulder - COLLAR_DOWN * torso.
COLLAR_NECK = 0.55
COLLAR_DOWN = 0.145
#: SMPL foot (toe base) = (1 - FOOT_TOE) * heel + FOOT_TOE * foot_index.
FOOT_TOE = 0.7


def _vec(**weights: float) -> np.ndarray:
    v = np.zeros(NUM_LANDMARKS)
    for name, w in weights.items():
        v[LM[name]] += w
    return v


def _build_mapping() -> np.ndarray:
    mid_hip = _vec(left_hip=0.5, right_hip=0.5)
    mid_sh = _vec(left_shoulder=0.5, right_shoulder=0.5)
    up = mid_sh - mid_hip  # sums to 0: a direction
    pelvis = mid_hip + PELVIS_UP * up
    neck = mid_sh + NECK_UP * up
    rows = {
        "pelvis": pelvis,
        "neck": neck,
        "head": _vec(left_ear=0.5, right_ear=0.5),
    }
    for k, f in zip(("spine1", "spine2", "spine3"), SPINE_FRACTIONS):
        rows[k] = (1 - f) * pelvis + f * neck
    for side, s in (("l", "left"), ("r", "right")):
        rows[f"{side}_hip"] = mid_hip + HIP_WIDTH * (_vec(**{f"{s}_hip": 1.0}) - mid_hip)
        shoulder = _vec(**{f"{s}_shoulder": 1.0})
        rows[f"{side}_collar"] = COLLAR_NECK * neck + (1 - COLLAR_NECK) * shoulder - COLLAR_DOWN * up
        rows[f"{side}_shoulder"] = shoulder
        rows[f"{side}_elbow"] = _vec(**{f"{s}_elbow": 1.0})
        rows[f"{side}_wrist"] = _vec(**{f"{s}_wrist": 1.0})
        rows[f"{side}_knee"] = _vec(**{f"{s}_knee": 1.0})
        rows[f"{side}_ankle"] = _vec(**{f"{s}_ankle": 1.0})
        rows[f"{side}_foot"] = _vec(**{f"{s}_heel": 1 - FOOT_TOE, f"{s}_foot_index": FOOT_TOE})
    M = np.stack([rows[n] for n in JOINT_NAMES])
    assert M.shape == (NUM_JOINTS, NUM_LANDMARKS) and np.allclose(M.sum(1), 1.0)
    return M


#: (22, 33): SMPL-22 joints = MAPPING @ landmarks (3D metres or 2D pixels alike).
MAPPING: np.ndarray = _build_mapping()
MAPPING.setflags(write=False)
# landmarks each joint depends on (|weight| >= 0.1), for its visibility
_SUPPORT = [np.flatnonzero(np.abs(MAPPING[j]) >= 0.1) for j in range(NUM_JOINTS)]


def to_smpl22(landmarks: np.ndarray) -> np.ndarray:
    """(..., 33, D) BlazePose landmarks -> (..., 22, D) SMPL-22 joints (see the module table)."""
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.shape[-2] != NUM_LANDMARKS:
        raise ValueError(f"expected (..., 33, D) landmarks, got {landmarks.shape}")
    return np.einsum("jl,...ld->...jd", MAPPING, landmarks)


def joint_visibility(visibility: np.ndarray) -> np.ndarray:
    """(..., 33) landmark visibility -> (..., 22): the least visible landmark each joint uses."""
    v = np.asarray(visibility, dtype=np.float64)
    return np.stack([v[..., s].min(-1) for s in _SUPPORT], -1)


# ----------------------------------------------------------------------------------------
# Camera placement
# ----------------------------------------------------------------------------------------

def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) pixels (pinhole K, no distortion). NaN behind the camera."""
    P = np.asarray(points, dtype=np.float64)
    z = P[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = P[..., :2] / z
    uv = np.where(z > 1e-6, uv, np.nan)
    return uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _refine(R, t, X, x, w, K, iterations=5):
    """Weighted Gauss-Newton on (rotation, translation) minimising sum w_i ||proj(R X_i + t) - x_i||^2."""
    fx, fy = K[0, 0], K[1, 1]
    sw = np.sqrt(w)[:, None]
    for _ in range(iterations):
        Q = X @ R.T  # rotated points
        P = Q + t
        z = P[:, 2]
        if np.any(z <= 1e-6):
            break
        res = (project(P, K) - x) * sw  # (N,2)
        # d proj / d P
        Jp = np.zeros((len(X), 2, 3))
        Jp[:, 0, 0] = fx / z
        Jp[:, 0, 2] = -fx * P[:, 0] / z**2
        Jp[:, 1, 1] = fy / z
        Jp[:, 1, 2] = -fy * P[:, 1] / z**2
        # P(omega, dt) = exp([omega]) Q + t + dt  ->  dP/domega = -[Q]x, dP/dt = I
        J = np.concatenate([Jp @ -_skew(Q), Jp], axis=2) * sw[:, :, None]  # (N,2,6)
        J = J.reshape(-1, 6)
        H = J.T @ J + 1e-9 * np.eye(6)
        delta = -np.linalg.solve(H, J.T @ res.reshape(-1))
        R = cv2.Rodrigues(delta[:3])[0] @ R
        t = t + delta[3:]
        if np.abs(delta).max() < 1e-7:
            break
    return R, t


def reprojection_errors(R, t, X, x, K) -> np.ndarray:
    return np.linalg.norm(project(X @ R.T + t, K) - x, axis=-1)


def solve_pnp(world: np.ndarray, image: np.ndarray, K: np.ndarray, weights: np.ndarray | None = None,
              init: tuple[np.ndarray, np.ndarray] | None = None, min_weight: float = 0.5,
              min_points: int = 6):
    """Camera pose of metric 3D points seen at image pixels: ``x_cam = R @ x_world + t``.

    Args:
        world: (N, 3) points (BlazePose world landmarks, metres).
        image: (N, 2) pixels.
        K: (3, 3) intrinsics.
        weights: (N,) visibility in [0, 1]; points below ``min_weight`` are dropped (when that
            leaves fewer than ``min_points``, the ``min_points`` most visible are used), the
            rest weigh by their visibility in the final refinement.
        init: ``(R, t)`` to start from (the previous frame); None: SQPnP, no guess needed.
    Returns:
        ``(R (3,3), t (3,), median reprojection error in px over the points used, used mask)``, or
        None when no pose in front of the camera is found.
    """
    X = np.asarray(world, dtype=np.float64)
    x = np.asarray(image, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    w = np.ones(len(X)) if weights is None else np.clip(np.asarray(weights, dtype=np.float64), 0.0, 1.0)
    ok = np.isfinite(X).all(1) & np.isfinite(x).all(1)
    use = ok & (w >= min_weight)
    if use.sum() < min_points:
        order = np.argsort(-np.where(ok, w, -1.0))
        use = np.zeros(len(X), bool)
        use[order[:min_points]] = True
        use &= ok
    if use.sum() < 4:
        return None
    Xu, xu, wu = X[use], x[use], np.maximum(w[use], 1e-3)
    dist = np.zeros(4)

    def attempt(guess):
        try:
            if guess is None:
                okp, rv, tv = cv2.solvePnP(Xu, xu, K, dist, flags=cv2.SOLVEPNP_SQPNP)
                if okp:
                    okp, rv, tv = cv2.solvePnP(Xu, xu, K, dist, rv, tv, True, cv2.SOLVEPNP_ITERATIVE)
            else:
                rv0 = cv2.Rodrigues(guess[0])[0]
                tv0 = np.asarray(guess[1], dtype=np.float64).reshape(3, 1).copy()
                okp, rv, tv = cv2.solvePnP(Xu, xu, K, dist, rv0, tv0, True, cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            return None
        if not okp:
            return None
        R, t = _refine(cv2.Rodrigues(rv)[0], tv.reshape(3), Xu, xu, wu, K)
        if t[2] <= 0 or np.any((Xu @ R.T + t)[:, 2] <= 0):
            return None
        err = float(np.median(reprojection_errors(R, t, Xu, xu, K)))
        return R, t, err

    best = attempt(init) if init is not None else None
    # a start from the previous frame that ends far off (error > 5% of the body's image size): retry fresh
    if best is None or not np.isfinite(best[2]) or best[2] > 0.05 * max(1.0, _median_spread(xu)):
        fresh = attempt(None)
        if fresh is not None and (best is None or fresh[2] < best[2]):
            best = fresh
    if best is None:
        return None
    return best[0], best[1], best[2], use


def _median_spread(x: np.ndarray) -> float:
    """Typical size (px) of a 2D point set: the median distance to its centroid."""
    return float(np.median(np.linalg.norm(x - x.mean(0), axis=1)))


__all__ = ["LANDMARK_NAMES", "NUM_LANDMARKS", "MAPPING", "HEELS", "TOES", "to_smpl22",
           "joint_visibility", "project", "solve_pnp", "reprojection_errors"]
