"""Camera geometry helpers of the ``calibrate`` stage: pure functions on arrays, no files.

- Line segments (:func:`detect_segments`) and vanishing points: :func:`estimate_focal_from_vps`
  (Manhattan-world self-calibration: RANSAC over pairs of orthogonal vanishing directions, then
  a least-squares refinement of the focal length and the room's rotation) and
  :func:`vertical_vanishing_direction` (the "up" direction of a calibrated image) and
  :func:`up_from_lines` (that direction sharpened by the horizontal lines: floor tiles, planks,
  table and wall edges, whose vanishing points all lie on the horizon).
- The floor: :func:`select_contact_points` (feet that stand still), :func:`fit_floor` (a robust
  plane, with a degenerate-case fallback to an up hint), :func:`camera_height` and
  :func:`world_from_floor` (the world frame: z up, floor at z = 0).

Conventions: pixel coordinates with (0, 0) at the centre of the top-left pixel; the principal
point of an uncalibrated image is the image centre ``((w - 1) / 2, (h - 1) / 2)``. Camera frame
OpenCV (x right, y down, z forward); metres. A plane is ``n . X + d = 0`` with a unit normal n.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

# ----------------------------------------------------------------------------------------
# Constants
# ----------------------------------------------------------------------------------------

#: Segments shorter than this fraction of the image diagonal are ignored by the VP estimators.
SEGMENT_MIN_LENGTH_FRAC = 0.025
#: At most this many segments (the longest) enter the VP estimation.
SEGMENT_MAX_COUNT = 600
#: Person masks are dilated by this many pixels before segments touching them are dropped.
SEGMENT_MASK_DILATE_PX = 7

#: RANSAC hypotheses (each: two pairs of segments -> two orthogonal vanishing points).
VP_RANSAC_ITERS = 2000
#: A segment supports a vanishing point when the line from its midpoint to the VP passes this
#: close (pixels) to the segment's end point.
VP_INLIER_PX = 1.5
#: ... and, tried first, within this angle of the direction to it (deg; see estimate_focal_from_vps).
VP_INLIER_DEG = 0.5
#: Plausible horizontal field of view (degrees) of a focal length from vanishing points.
VP_FOV_RANGE_DEG = (20.0, 120.0)
#: Each of at least two vanishing directions needs this many supporting segments.
VP_MIN_SEGMENTS_PER_VP = 8
#: The refined focal length is accepted only when its standard error (from the least-squares
#: Jacobian) is below this fraction of it (rejects views where f is not observable: fronto-
#: parallel walls put vanishing points at infinity).
VP_MAX_REL_STD = 0.03

#: Near-vertical segments: within this angle (degrees) of the image's vertical axis.
VERTICAL_SEGMENT_MAX_DEG = 30.0
#: The vertical vanishing direction must be within this angle (degrees) of the camera's -y.
VERTICAL_MAX_TILT_DEG = 40.0
#: A segment supports a 3D direction d when its back-projected plane is within this angle of d.
VERTICAL_INLIER_DEG = 1.0
#: Minimum number of supporting segments for a vertical direction, and their minimum share
#: of the near-vertical segments' total length (texture and clutter give many short segments
#: in all directions: a few that happen to agree are not a vertical).
VERTICAL_MIN_SEGMENTS = 8
VERTICAL_MIN_SUPPORT = 0.3
#: Segments for the vertical direction are at least this fraction of the image diagonal.
VERTICAL_MIN_LENGTH_FRAC = 0.04
#: Runner-up vertical directions (2 deg apart or more) with at least this share of the best
#: one's support are kept as hypotheses, at most ``VERTICAL_MAX_HYPOTHESES``.
VERTICAL_RUNNER_UP_SUPPORT = 0.5
VERTICAL_MAX_HYPOTHESES = 5

#: :func:`up_from_lines`: segments of at least this fraction of the image diagonal; horizontal
#: candidate directions within ``LINES_HORIZONTAL_DEG`` of the plane orthogonal to the start;
#: a horizontal family needs ``LINES_MIN_FAMILY`` segments; at most ``LINES_MAX_FAMILIES``.
LINES_MIN_LENGTH_FRAC = 0.03
LINES_HORIZONTAL_DEG = 10.0
LINES_MIN_FAMILY = 6
LINES_MAX_FAMILIES = 4
#: The fit is kept when its standard error (least-squares Jacobian) is at most this (degrees)
#: and it turns the start by at most ``LINES_MAX_TURN_DEG``.
LINES_MAX_STD_DEG = 0.6
LINES_MAX_TURN_DEG = 5.0
#: ... and for a coarse start (``coarse=True``: the body's vertical), the window and the turn.
LINES_COARSE_DEG = 25.0
#: :func:`image_up`: standard deviation (degrees) of the prior on the camera's roll.
IMAGE_UP_ROLL_PRIOR_DEG = 5.0

#: Floor RANSAC: inlier distance (metres) and number of hypotheses.
FLOOR_INLIER_M = 0.02
FLOOR_RANSAC_ITERS = 500
#: Contact points whose standard deviation along their second principal axis is below this
#: (metres) do not span an area (a line: a person walking straight, or a blob: standing still):
#: the floor normal then comes from the up hint.
FLOOR_MIN_SPREAD_M = 0.15
#: A foot is in contact when its speed is below this (m/s), the speed being the least-squares
#: slope of its position over +-``CONTACT_SPEED_WINDOW_S`` seconds.
CONTACT_MAX_SPEED = 0.2
CONTACT_SPEED_WINDOW_S = 0.1


# ----------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------

def _unit(v, axis=-1):
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def principal_point(width: int, height: int) -> tuple[float, float]:
    """The image centre ``((w - 1) / 2, (h - 1) / 2)`` (pixel centres at integers)."""
    return (width - 1) / 2.0, (height - 1) / 2.0


def focal_from_fov(fov_deg: float, width: int) -> float:
    """Focal length (px) of a horizontal field of view over ``width`` pixels."""
    return 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)


def fov_from_focal(f: float, width: int) -> float:
    """Horizontal field of view (degrees) of focal length ``f`` over ``width`` pixels."""
    return math.degrees(2.0 * math.atan(0.5 * width / f))


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def angle_deg(a, b) -> float:
    """Angle (degrees) between two vectors."""
    a, b = _unit(a), _unit(b)
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def _gray(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


# ----------------------------------------------------------------------------------------
# Line segments
# ----------------------------------------------------------------------------------------

def detect_segments(image, mask=None, min_length: float | None = None,
                    max_count: int = SEGMENT_MAX_COUNT) -> np.ndarray:
    """Line segments ``(N, 4)`` ``x1, y1, x2, y2`` (pixels), longest first.

    OpenCV-contrib's FastLineDetector (LSD when ximgproc is missing) on a grey ``image`` (a colour
    one is taken for BGR, as OpenCV reads it). ``mask`` (uint8, non-zero
    = a person) removes segments that touch the dilated mask. ``min_length`` defaults to
    ``SEGMENT_MIN_LENGTH_FRAC`` of the image diagonal.
    """
    gray = _gray(image)
    h, w = gray.shape
    if min_length is None:
        min_length = SEGMENT_MIN_LENGTH_FRAC * math.hypot(w, h)
    try:
        fld = cv2.ximgproc.createFastLineDetector(int(max(min_length, 4)), 1.414, 50, 50, 3, True)
        lines = fld.detect(gray)
    except AttributeError:  # pragma: no cover - ximgproc missing
        lines = cv2.createLineSegmentDetector().detect(gray)[0]
    if lines is None or len(lines) == 0:
        return np.zeros((0, 4))
    seg = np.asarray(lines, dtype=np.float64).reshape(-1, 4)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    seg = seg[length >= min_length]
    if mask is not None and len(seg):
        m = np.asarray(mask) > 0
        if m.shape != (h, w):
            m = cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
        if SEGMENT_MASK_DILATE_PX > 0:
            k = 2 * SEGMENT_MASK_DILATE_PX + 1
            m = cv2.dilate(m.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        keep = np.ones(len(seg), bool)
        for t in np.linspace(0.0, 1.0, 9):
            x = np.clip(np.rint(seg[:, 0] + t * (seg[:, 2] - seg[:, 0])), 0, w - 1).astype(int)
            y = np.clip(np.rint(seg[:, 1] + t * (seg[:, 3] - seg[:, 1])), 0, h - 1).astype(int)
            keep &= ~m[y, x]
        seg = seg[keep]
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    order = np.argsort(-length, kind="stable")[:max_count]
    return seg[order]


def _homog_lines(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    ones = np.ones((len(p1), 1))
    return np.cross(np.hstack([p1, ones]), np.hstack([p2, ones]))


def _vp_residuals(vps: np.ndarray, mid: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Distance of each segment's end point from the line through its midpoint and each VP.

    vps (..., V, 3) homogeneous; mid, end (N, 2). Returns (..., V, N). Works for VPs at infinity.
    """
    midh = np.hstack([mid, np.ones((len(mid), 1))])
    endh = np.hstack([end, np.ones((len(end), 1))])
    # line = mid x vp, for every (vp, segment)
    v = vps[..., :, None, :]                       # (..., V, 1, 3)
    m = midh[None, :, :]                           # (1, N, 3)
    lx = m[..., 1] * v[..., 2] - m[..., 2] * v[..., 1]
    ly = m[..., 2] * v[..., 0] - m[..., 0] * v[..., 2]
    lz = m[..., 0] * v[..., 1] - m[..., 1] * v[..., 0]
    num = np.abs(lx * endh[:, 0] + ly * endh[:, 1] + lz * endh[:, 2])
    den = np.sqrt(lx * lx + ly * ly)
    return num / np.maximum(den, 1e-12)


def _vp_sin(vps: np.ndarray, mid: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Sine of the angle between each segment and the direction from its midpoint to each VP
    (:func:`_vp_residuals` over the half-length; same shapes)."""
    return _vp_residuals(vps, mid, end) / np.maximum(np.linalg.norm(end - mid, axis=1), 1e-12)


def _rotvec_to_matrix(r: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))[0]


# ----------------------------------------------------------------------------------------
# Focal length from vanishing points
# ----------------------------------------------------------------------------------------

def estimate_focal_from_vps(segments: np.ndarray, width: int, height: int, *,
                            iters: int = VP_RANSAC_ITERS, inlier_px: float = VP_INLIER_PX,
                            inlier_deg: float | None = None, seed: int = 0) -> dict:
    """Focal length (px) from three orthogonal (Manhattan) vanishing directions.

    Square pixels and the principal point c at the image centre. RANSAC: two random segment
    pairs give two vanishing points v1, v2; when they are orthogonal directions,
    ``f^2 = -(v1 - c) . (v2 - c)``; the hypothesis (f, and the rotation [d1, d2, d1 x d2]) is
    scored by the total length of segments pointing at one of its three vanishing points. The
    best one is refined by least squares (f and the rotation, robust loss) on its inliers.

    ``inlier_deg``: a segment also has to point at its VP within this angle (the residual is
    then the larger of the distance over ``inlier_px`` and the angle's tangent over
    ``tan(inlier_deg)``). The distance alone admits a short segment far off in angle (1.5 px at a
    9 px half-length is 10 deg), and a textured picture's many short edges bias f by several per
    cent; the angle keeps them out, at the price of fewer inliers where lines are few.

    Returns a dict: ``ok`` (bool), ``reason`` (why not, or None), ``f`` (px or None),
    ``f_rel_std``, ``fov_deg``, ``rotation`` (3x3: columns the room's directions in the camera
    frame), ``vps`` (3 homogeneous VPs in pixels, scaled so finite ones have w = 1),
    ``n_inliers`` (per VP), ``n_segments``, ``labels`` (per segment: VP index or -1),
    ``f_hypothesis`` (the RANSAC value before refinement).
    """
    rng = np.random.default_rng(seed)
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    out = {"ok": False, "reason": None, "f": None, "f_rel_std": None, "fov_deg": None,
           "rotation": None, "vps": None, "n_inliers": None, "n_segments": int(len(seg)),
           "labels": None, "f_hypothesis": None}
    if len(seg) < 2 * VP_MIN_SEGMENTS_PER_VP:
        out["reason"] = f"too few line segments ({len(seg)})"
        return out
    cx, cy = principal_point(width, height)
    s = float(max(width, height))
    p1 = (seg[:, :2] - (cx, cy)) / s
    p2 = (seg[:, 2:] - (cx, cy)) / s
    mid = 0.5 * (p1 + p2)
    length = np.linalg.norm(p2 - p1, axis=1)
    lines = _homog_lines(p1, p2)
    thr = inlier_px / s
    if inlier_deg is None:
        resid = _vp_residuals
    else:
        dist_thr, tan_tol = thr, math.tan(math.radians(inlier_deg))

        def resid(v, m, e):
            return np.maximum(_vp_residuals(v, m, e) / dist_thr, _vp_sin(v, m, e) / tan_tol)
        thr = 1.0
    fmin = focal_from_fov(VP_FOV_RANGE_DEG[1], width) / s
    fmax = focal_from_fov(VP_FOV_RANGE_DEG[0], width) / s

    # --- hypotheses (vectorised) -------------------------------------------------------
    prob = length / length.sum()
    idx = rng.choice(len(seg), size=(iters, 4), p=prob)
    ok = (idx[:, 0] != idx[:, 1]) & (idx[:, 2] != idx[:, 3]) & (idx[:, 0] != idx[:, 2])
    v1 = np.cross(lines[idx[:, 0]], lines[idx[:, 1]])
    v2 = np.cross(lines[idx[:, 2]], lines[idx[:, 3]])
    fin = (np.abs(v1[:, 2]) > 1e-9 * np.linalg.norm(v1[:, :2], axis=1)) & \
          (np.abs(v2[:, 2]) > 1e-9 * np.linalg.norm(v2[:, :2], axis=1))
    ok &= fin
    with np.errstate(divide="ignore", invalid="ignore"):
        e1 = v1[:, :2] / v1[:, 2:3]
        e2 = v2[:, :2] / v2[:, 2:3]
        f2 = -(e1 * e2).sum(1)
        fh = np.sqrt(np.where(f2 > 0, f2, np.nan))
    ok &= np.isfinite(fh) & (fh >= fmin) & (fh <= fmax)
    if not ok.any():
        out["reason"] = "no pair of orthogonal vanishing points with a plausible focal length"
        return out
    fh, e1, e2 = fh[ok], e1[ok], e2[ok]
    d1 = _unit(np.hstack([e1, fh[:, None]]))
    d2 = _unit(np.hstack([e2, fh[:, None]]))
    d3 = np.cross(d1, d2)
    dirs = np.stack([d1, d2, d3], 1)                               # (H, 3, 3)
    vps = dirs * np.stack([fh, fh, np.ones_like(fh)], 1)[:, None, :]  # K d, normalised coords
    best_score, best = -1.0, 0
    for start in range(0, len(vps), 256):
        r = resid(vps[start:start + 256], mid, p2)                  # (h, 3, N)
        inl = r.min(1) < thr
        score = (inl * length).sum(1)
        i = int(np.argmax(score))
        if score[i] > best_score:
            best_score, best = float(score[i]), start + i
    f0 = float(fh[best])
    R0 = dirs[best].T  # columns = directions
    out["f_hypothesis"] = f0 * s

    # --- refinement ---------------------------------------------------------------------
    from scipy.optimize import least_squares

    def vps_of(params):
        f = math.exp(params[0])
        R = _rotvec_to_matrix(params[1:4])
        return (R * np.array([[f], [f], [1.0]])).T, R, f      # rows: K R e_i

    x = np.concatenate([[math.log(f0)], cv2.Rodrigues(R0)[0].ravel()])
    labels = None
    res = None
    for _ in range(3):
        V, R, f = vps_of(x)
        r = resid(V, mid, p2)                                     # (3, N)
        labels = np.where(r.min(0) < 2 * thr, r.argmin(0), -1)
        use = labels >= 0
        if use.sum() < 2 * VP_MIN_SEGMENTS_PER_VP:
            break
        lab, m_, e_, w_ = labels[use], mid[use], p2[use], np.sqrt(length[use] / length[use].mean())

        def fun(params, lab=lab, m_=m_, e_=e_, w_=w_):
            V, _, _ = vps_of(params)
            rr = resid(V, m_, e_)
            return w_ * rr[lab, np.arange(len(lab))]

        res = least_squares(fun, x, loss="soft_l1", f_scale=thr, x_scale="jac")
        x = res.x
    V, R, f = vps_of(x)
    r = resid(V, mid, p2)
    labels = np.where(r.min(0) < thr, r.argmin(0), -1)
    counts = [int((labels == i).sum()) for i in range(3)]
    out.update(labels=labels, n_inliers=counts, rotation=R.tolist())
    fpx = f * s
    vp_px = []
    for i in range(3):
        v = np.array([V[i, 0] * s, V[i, 1] * s, V[i, 2]])
        if abs(v[2]) > 1e-12:
            v = v / v[2]
            v[:2] += (cx, cy)
        vp_px.append(v.tolist())
    out["vps"] = vp_px
    out["f"] = float(fpx)
    out["fov_deg"] = fov_from_focal(fpx, width)
    # standard error of f from the Jacobian of the last fit
    rel_std = None
    if res is not None and len(res.fun) > 4:
        J = res.jac
        dof = len(res.fun) - 4
        sigma2 = float((res.fun ** 2).sum() / dof)
        try:
            cov = np.linalg.inv(J.T @ J) * sigma2
            rel_std = float(math.sqrt(max(cov[0, 0], 0.0)))  # d log f = df / f
        except np.linalg.LinAlgError:
            rel_std = float("inf")
    out["f_rel_std"] = rel_std
    # which directions actually constrain f: finite VPs with support
    strong = sorted(counts, reverse=True)
    if strong[1] < VP_MIN_SEGMENTS_PER_VP:
        out["reason"] = f"fewer than two vanishing directions with {VP_MIN_SEGMENTS_PER_VP} segments ({counts})"
    elif not (fmin * s * 0.999 <= fpx <= fmax * s * 1.001):
        out["reason"] = f"implausible focal length {fpx:.0f} px (FOV {out['fov_deg']:.0f} deg)"
    elif rel_std is None or not rel_std < VP_MAX_REL_STD:
        out["reason"] = f"focal length not observable (relative standard error {rel_std})"
    else:
        out["ok"] = True
    return out


# ----------------------------------------------------------------------------------------
# Vertical vanishing direction
# ----------------------------------------------------------------------------------------

def vertical_vanishing_direction(image, K, mask=None, *, return_info: bool = False, seed: int = 0):
    """The world's up direction in the camera frame from near-vertical line segments.

    Each segment back-projects to a plane through the camera centre with normal
    ``K^T l``; 3D-vertical segments' planes all contain the vertical direction d. RANSAC over
    pairs of near-vertical segments (``VERTICAL_SEGMENT_MAX_DEG`` of the image vertical),
    ``d`` within ``VERTICAL_MAX_TILT_DEG`` of the camera's -y, then the least-squares d of
    the inliers. Returns the unit vector (sign: up, i.e. ``d[1] < 0``), or None when fewer
    than ``VERTICAL_MIN_SEGMENTS`` segments (or less than ``VERTICAL_MIN_SUPPORT`` of the
    near-vertical length) agree; ``return_info=True`` returns
    ``(d or None, info dict)``; the info's ``hypotheses`` are the best direction and its distinct
    runners-up (``VERTICAL_RUNNER_UP_SUPPORT``), each refined, for :func:`image_up`.
    """
    K = np.asarray(K, dtype=np.float64)
    gray = _gray(image)
    seg = detect_segments(gray, mask=mask, min_length=VERTICAL_MIN_LENGTH_FRAC * math.hypot(*gray.shape))
    info = {"n_segments": int(len(seg)), "n_vertical": 0, "n_inliers": 0, "support": 0.0, "reason": None}

    def done(d):
        return (d, info) if return_info else d

    if len(seg) == 0:
        info["reason"] = "no line segments"
        return done(None)
    dx, dy = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    ang = np.degrees(np.arctan2(np.abs(dx), np.abs(dy)))          # 0 = vertical in the image
    seg = seg[ang <= VERTICAL_SEGMENT_MAX_DEG]
    info["n_vertical"] = int(len(seg))
    if len(seg) < VERTICAL_MIN_SEGMENTS:
        info["reason"] = f"too few near-vertical segments ({len(seg)})"
        return done(None)
    lines = _homog_lines(seg[:, :2], seg[:, 2:])
    normals = _unit(lines @ K)                                      # K^T l, row-wise
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    rng = np.random.default_rng(seed)
    n = len(seg)
    pairs = rng.integers(0, n, size=(min(500, n * (n - 1) // 2 + 1), 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    d = _unit(np.cross(normals[pairs[:, 0]], normals[pairs[:, 1]]))
    d = np.where(d[:, 1:2] > 0, -d, d)
    down_ok = np.degrees(np.arccos(np.clip(-d[:, 1], -1, 1))) <= VERTICAL_MAX_TILT_DEG
    if not down_ok.any():
        info["reason"] = "no vertical direction near the camera's up axis"
        return done(None)
    d = d[down_ok]
    sin_thr = math.sin(math.radians(VERTICAL_INLIER_DEG))
    score = ((np.abs(d @ normals.T) < sin_thr) * length).sum(1)

    def refine(best):
        for _ in range(3):
            inl = np.abs(normals @ best) < 2 * sin_thr
            if inl.sum() < 2:
                break
            A = normals[inl] * np.sqrt(length[inl])[:, None]
            best = np.linalg.svd(A)[2][-1]
            best = -best if best[1] > 0 else best
        return best

    # the runners-up too (distinct directions with at least half the best support): a leaning
    # ladder or a tripod's legs can out-vote the room's verticals, which the horizontal lines
    # then tell apart (:func:`image_up`)
    order = np.argsort(-score, kind="stable")
    hyps = []
    for i in order:
        if score[i] < VERTICAL_RUNNER_UP_SUPPORT * score[order[0]] or len(hyps) >= VERTICAL_MAX_HYPOTHESES:
            break
        if all(abs(d[i] @ h) < math.cos(math.radians(2.0)) for h in hyps):
            hyps.append(d[i])
    refined = []
    for h in (refine(h) for h in hyps):      # runners-up that refine onto one another are one
        if all(abs(h @ r) < math.cos(math.radians(0.5)) for r in refined):
            refined.append(h)
    hyps = refined
    info["hypotheses"] = []
    for h in hyps:
        inl = np.abs(normals @ h) < sin_thr
        sup = float(length[inl].sum() / length.sum())
        if inl.sum() >= VERTICAL_MIN_SEGMENTS and sup >= VERTICAL_MIN_SUPPORT:
            info["hypotheses"].append({"up": _unit(h).tolist(), "segments": int(inl.sum()), "support": sup})
    best = hyps[0]
    inl = np.abs(normals @ best) < sin_thr
    info["n_inliers"] = int(inl.sum())
    info["support"] = float(length[inl].sum() / length.sum())
    if inl.sum() < VERTICAL_MIN_SEGMENTS or info["support"] < VERTICAL_MIN_SUPPORT:
        info["reason"] = (f"only {int(inl.sum())} segments ({info['support']:.0%} of the near-vertical "
                          "length) agree on a vertical direction")
        return done(None)
    return done(_unit(best))


def line_segments(image, mask=None) -> np.ndarray:
    """The segments :func:`up_from_lines` fits: at least ``LINES_MIN_LENGTH_FRAC`` of the diagonal."""
    gray = _gray(image)
    return detect_segments(gray, mask=mask, min_length=LINES_MIN_LENGTH_FRAC * math.hypot(*gray.shape))


def _tangent_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = _unit(np.cross(up, a))
    return e1, np.cross(up, e1)


def up_from_lines(image, K, up0, mask=None, *, coarse: bool = False, seed: int = 0, return_info: bool = False,
                  segments: np.ndarray | None = None):
    """The world's up direction in the camera frame from all of the image's straight lines.

    A vertical vanishing direction alone (:func:`vertical_vanishing_direction`) rests on lines
    that converge slowly: for a camera near level their vanishing point is far outside the
    picture, and a fraction of a pixel of error in each segment turns it by about 1 deg (measured
    on the rendered clips, docs/camera-world.md), which at a subject 6 m away moves the floor by
    10 cm. Horizontal lines that recede (floor tiles and planks, table and wall edges) meet at
    vanishing points on the horizon, often inside the picture, and every horizontal direction is
    orthogonal to up. So:

    1. segments (``LINES_MIN_LENGTH_FRAC`` of the diagonal, the person masked) back-project to
       planes through the camera centre, normal ``m_i = K^T l_i``; a 3D direction d of segment i
       satisfies ``m_i . d = 0``;
    2. the vertical family: segments whose plane holds ``up0`` (within 1 deg); horizontal
       families: RANSAC over pairs of segments (``d = m_i x m_j``), directions within
       ``LINES_HORIZONTAL_DEG`` of the plane orthogonal to ``up0``, the longest-supported first,
       at most ``LINES_MAX_FAMILIES`` of ``LINES_MIN_FAMILY`` segments or more;
    3. least squares over up (2 angles) and each horizontal family's heading in the plane
       orthogonal to it (the families need not be orthogonal to each other), residual
       ``sqrt(length_i) m_i . d_family(i)``, with the segments re-assigned to their nearest
       family at 2, 1 and 0.6 deg.

    ``coarse=True`` is for a start that may be 20 deg off (the body's vertical, where no vertical
    vanishing direction was found): the horizontal candidates may then be ``LINES_COARSE_DEG``
    off the plane orthogonal to ``up0``, at least two horizontal families are needed, the start
    is first replaced by the normal of the two strongest (the horizon), and the turn may be up
    to ``LINES_COARSE_DEG``.

    Returns the unit up (sign of ``up0``) or None: no horizontal family, fewer than two families
    in all, a standard error above ``LINES_MAX_STD_DEG`` or a turn from ``up0`` above
    ``LINES_MAX_TURN_DEG``. ``return_info=True`` returns ``(up or None, info)``. The standard
    error takes the segments as independent, so it understates: on the rendered clips the error
    was 1-3 times it. ``segments``: the image's segments as :func:`detect_segments` gives them
    at ``LINES_MIN_LENGTH_FRAC`` with ``mask`` (:func:`image_up` detects them once for all its
    hypotheses); None detects them here.
    """
    from scipy.optimize import least_squares

    K = np.asarray(K, dtype=np.float64)
    up0 = _unit(np.asarray(up0, dtype=np.float64))
    seg = line_segments(image, mask) if segments is None else segments
    info = {"n_segments": int(len(seg)), "families": [], "std_deg": None, "turn_deg": None, "reason": None}

    def done(u, reason=None):
        info["reason"] = reason
        return (u, info) if return_info else u

    n = len(seg)
    if n < 2 * LINES_MIN_FAMILY:
        return done(None, f"too few line segments ({n})")
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    normals = _unit(_homog_lines(seg[:, :2], seg[:, 2:]) @ K)
    # 2. families
    rng = np.random.default_rng(seed)
    pairs = rng.integers(0, n, size=(3000, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    cand = np.cross(normals[pairs[:, 0]], normals[pairs[:, 1]])
    cand = cand[np.linalg.norm(cand, axis=1) > 1e-9]
    cand = _unit(cand)
    window = LINES_COARSE_DEG if coarse else LINES_HORIZONTAL_DEG
    cand = cand[np.abs(cand @ up0) < math.sin(math.radians(window))]
    s1 = math.sin(math.radians(1.0))
    taken = np.zeros(n, bool) if coarse else np.abs(normals @ up0) < s1     # the vertical family
    found = []
    while len(cand) and len(found) < LINES_MAX_FAMILIES:
        support = ((np.abs(cand @ normals.T) < s1) & ~taken) @ length
        i = int(np.argmax(support))
        inl = (np.abs(normals @ cand[i]) < s1) & ~taken
        if inl.sum() < LINES_MIN_FAMILY:
            break
        found.append(cand[i])
        taken |= inl
        cand = cand[np.abs(cand @ cand[i]) < math.cos(math.radians(8.0))]
    if not found or (coarse and len(found) < 2):
        return done(None, "no family of horizontal lines" if not found else "one family of horizontal lines only")
    start = up0
    if coarse:   # the horizon of the two strongest families
        start = _unit(np.cross(found[0], found[1]))
        start = start if start @ up0 > 0 else -start
    e1, e2 = _tangent_basis(start)
    headings = [math.atan2(d @ e2, d @ e1) for d in found]

    # 3. least squares: p = (rotation of up0 about e1, about e2, headings...)
    def directions(p):
        R = _rotvec_to_matrix(p[0] * e1 + p[1] * e2)
        a, b = R @ e1, R @ e2
        return np.stack([R @ start] + [math.cos(t) * a + math.sin(t) * b for t in p[2:]])

    p = np.r_[0.0, 0.0, headings]
    sol = None
    for thr in (2.0, 1.0, 0.6):
        D = directions(p)
        r = np.abs(normals @ D.T)
        fam = np.argmin(r, axis=1)
        inl = r[np.arange(n), fam] < math.sin(math.radians(thr))
        w, m, f = np.sqrt(length[inl]), normals[inl], fam[inl]
        if len(np.unique(f)) < 2 or (f > 0).sum() < LINES_MIN_FAMILY or len(f) <= len(p):
            return done(None, "fewer than two families of lines agree")
        sol = least_squares(lambda q: w * np.einsum("ij,ij->i", m, directions(q)[f]), p)
        p = sol.x
    up = directions(p)[0]
    dof = max(1, len(sol.fun) - len(p))
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * float(sol.fun @ sol.fun) / dof
    info["std_deg"] = math.degrees(math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
    info["turn_deg"] = angle_deg(up, up0)
    counts = np.bincount(f, minlength=len(p) - 1)
    lengths = np.bincount(f, weights=w ** 2, minlength=len(p) - 1)
    info["families"] = [{"kind": "vertical" if k == 0 else "horizontal", "segments": int(c), "length_px": float(l)}
                        for k, (c, l) in enumerate(zip(counts, lengths))]
    if info["std_deg"] > LINES_MAX_STD_DEG:
        return done(None, f"standard error {info['std_deg']:.2f} deg (more than {LINES_MAX_STD_DEG})")
    max_turn = LINES_COARSE_DEG if coarse else LINES_MAX_TURN_DEG
    if info["turn_deg"] > max_turn:
        return done(None, f"{info['turn_deg']:.1f} deg from the start (more than {max_turn:.0f})")
    return done(_unit(up))


def camera_roll_deg(up) -> float:
    """The camera's roll (degrees) for an up direction in the camera frame: the angle of up's image
    projection from the camera's -y, positive when up leans to +x."""
    up = np.asarray(up, dtype=np.float64)
    return float(np.degrees(np.arctan2(up[0], -up[1])))


def image_up(image, K, mask=None, *, body_up=None, seed: int = 0) -> tuple[np.ndarray | None, dict]:
    """The world's up direction in the camera frame from one image, and where it came from.

    1. The vertical vanishing direction and its runners-up (:func:`vertical_vanishing_direction`);
    2. each sharpened by the horizontal lines (:func:`up_from_lines`). The room's verticals are
       orthogonal to its floor and its horizontal edges; a leaning ladder or a tripod's legs are
       not. The winner has the most supporting line length times a prior on the camera's roll
       (Gaussian, ``IMAGE_UP_ROLL_PRIOR_DEG``: people hold and set cameras near level). On the
       studio clip the ladder's rails out-voted the walls' edges and gave 6 deg of roll and 19
       deg of pitch to a camera that is near level; its lines alone separate the hypotheses by
       3-10% only, the prior by a factor of 2;
    3. no hypothesis sharpened: the best vertical vanishing direction, as it is;
    4. no vertical vanishing direction: :func:`up_from_lines` from ``body_up`` (coarse), if given.

    Returns ``(up or None, info)``; ``info["source"]`` is ``"scene_lines"``, ``"vertical_vp"`` or
    None; ``info["vertical_vp"]`` the best vertical vanishing direction (or None),
    ``info["candidates"]`` one record per hypothesis tried.
    """
    vp, vinfo = vertical_vanishing_direction(image, K, mask=mask, return_info=True, seed=seed)
    info = {"source": None, "vertical_vp": None if vp is None else vp.tolist(), "vertical": vinfo,
            "candidates": [], "lines": None}
    best, best_score = None, -1.0
    seg = line_segments(image, mask)        # one detection for every hypothesis
    starts = [np.asarray(h["up"]) for h in vinfo.get("hypotheses", [])]   # a runner-up may pass where the best did not
    for start in starts:
        u, linfo = up_from_lines(image, K, start, mask=mask, seed=seed, return_info=True, segments=seg)
        total = sum(f["length_px"] for f in linfo["families"]) if u is not None else 0.0
        roll = camera_roll_deg(u) if u is not None else None
        score = total * math.exp(-0.5 * (roll / IMAGE_UP_ROLL_PRIOR_DEG) ** 2) if u is not None else 0.0
        info["candidates"].append({"start": start.tolist(), "up": None if u is None else u.tolist(),
                                   "support_px": total, "roll_deg": roll, "score": score, "reason": linfo["reason"]})
        if u is not None and score > best_score:
            best, best_score, info["lines"] = u, score, linfo
    if best is not None:
        info["source"] = "scene_lines"
        return best, info
    if vp is not None:
        info["source"] = "vertical_vp"
        return vp, info
    if body_up is not None:
        u, linfo = up_from_lines(image, K, body_up, mask=mask, coarse=True, seed=seed, return_info=True,
                                 segments=seg)
        info["candidates"].append({"start": np.asarray(body_up).tolist(), "up": None if u is None else u.tolist(),
                                   "support_px": sum(f["length_px"] for f in linfo["families"]) if u is not None else 0.0,
                                   "reason": linfo["reason"], "coarse": True})
        if u is not None:
            info["source"], info["lines"] = "scene_lines", linfo
            return u, info
    return None, info


# ----------------------------------------------------------------------------------------
# Floor
# ----------------------------------------------------------------------------------------

def select_contact_points(points, valid, fps: float, foot_indices, *, heights=None, up=None,
                          max_speed: float = CONTACT_MAX_SPEED, times=None,
                          window: float = CONTACT_SPEED_WINDOW_S) -> dict:
    """Foot points that touch the floor: feet that (almost) do not move.

    Args:
        points: (T, K, 3) joints or landmarks (camera or world frame, metres); NaN = missing.
        valid: (T,) bool, frames with a person.
        fps: frame rate (used when ``times`` is None).
        foot_indices: one sequence of point indices per foot (e.g. ankle, toe, heel, foot-index).
        heights: optional (K,) height of each point above the sole when the foot is flat
            (e.g. the ankle joint's ``ANKLE_HEIGHT``); subtracted along ``up``.
        up: the up direction in the points' frame (default camera -y: ``(0, -1, 0)``).
        max_speed: m/s; a foot whose mean point moves slower is in contact.
        times: optional (T,) frame times (seconds).
        window: half-width (s) of the window over which the speed is fitted.

    For each foot and frame the sole estimate (point - height * up) lowest along ``up`` is the
    contact point. The speed is the least-squares slope of the foot's mean point over the
    valid frames within ``window`` seconds (at least the neighbouring frames): robust to the
    frame-to-frame jitter of pose estimates. Returns ``{"points" (M, 3), "frames" (M,) frame
    indices, "feet" (M,) foot index, "speed" (M,) m/s}``.
    """
    P = np.asarray(points, dtype=np.float64)
    T = P.shape[0]
    valid = np.asarray(valid, dtype=bool).reshape(T)
    up = _unit(np.array([0.0, -1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64))
    hts = np.zeros(P.shape[1]) if heights is None else np.asarray(heights, dtype=np.float64)
    t = np.arange(T) / float(fps) if times is None else np.asarray(times, dtype=np.float64)
    out_p, out_f, out_k, out_s = [], [], [], []
    for k, group in enumerate(foot_indices):
        g = list(group)
        sole = P[:, g] - hts[g][None, :, None] * up                # (T, k, 3)
        fin = np.isfinite(sole).all(-1)                            # (T, k)
        ok = valid & fin.any(1)
        # speed: least-squares slope of the foot's mean point over +-window (at least the
        # neighbouring frames); only the points present in every frame of the window
        speed = np.full(T, np.inf)
        for i in np.flatnonzero(ok):
            win = np.flatnonzero(ok & (np.abs(t - t[i]) <= window + 1e-9))
            if len(win) < 3:
                win = np.asarray(sorted({j for j in (i - 1, i, i + 1) if 0 <= j < T and ok[j]}))
            if len(win) < 2:
                continue
            both = fin[win].all(0)
            if not both.any():
                continue
            x = P[win][:, g][:, both].mean(1)                      # (n, 3)
            tt = t[win] - t[win].mean()
            den = float((tt * tt).sum())
            if den <= 0:
                continue
            v = (tt[:, None] * (x - x.mean(0))).sum(0) / den
            speed[i] = float(np.linalg.norm(v))
        height = np.where(fin, sole @ up, np.inf)                  # (T, k)
        low = np.argmin(height, 1)
        for i in np.flatnonzero(ok & (speed < max_speed)):
            out_p.append(sole[i, low[i]])
            out_f.append(i)
            out_k.append(k)
            out_s.append(speed[i])
    order = np.lexsort((np.asarray(out_k, int), np.asarray(out_f, int))) if out_f else np.zeros(0, int)
    return {
        "points": np.asarray(out_p, dtype=np.float64).reshape(-1, 3)[order],
        "frames": np.asarray(out_f, dtype=np.int64)[order],
        "feet": np.asarray(out_k, dtype=np.int64)[order],
        "speed": np.asarray(out_s, dtype=np.float64)[order],
    }


def _weighted_plane(X: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    c = (X * w[:, None]).sum(0) / w.sum()
    A = (X - c) * np.sqrt(w)[:, None]
    n = np.linalg.svd(A, full_matrices=False)[2][-1]
    return n, float(-n @ c)


def _offset(X: np.ndarray, w: np.ndarray, n: np.ndarray, threshold: float) -> tuple[float, np.ndarray]:
    """Robust offset d of the plane with normal n: median, then the weighted mean of inliers."""
    h = X @ n
    d = -float(np.median(h))
    for _ in range(3):
        inl = np.abs(h + d) < threshold
        if not inl.any():
            break
        d = -float((h[inl] * w[inl]).sum() / w[inl].sum())
    return d, np.abs(h + d) < threshold


#: a contact "line" closer than this (cosine) to the viewing ray is treated as depth jitter
LINE_MAX_RAY_COS = float(np.cos(np.deg2rad(45.0)))
#: a contact line shorter than this (standard deviation along it, m) is the stance of two feet,
#: whose depth errors would set its direction: it does not constrain the normal
LINE_MIN_SPREAD = 0.3


def fit_floor(points_cam, weights=None, up_hint=None, *, threshold: float = FLOOR_INLIER_M,
              iters: int = FLOOR_RANSAC_ITERS, min_spread: float = FLOOR_MIN_SPREAD_M,
              seed: int = 0) -> dict:
    """A robust floor plane ``n . X + d = 0`` through contact points (camera frame, metres).

    RANSAC (3-point planes, ``iters`` hypotheses, inliers within ``threshold``) then weighted
    least squares on the inliers. When the points do not span an area (the standard deviation
    along their second principal axis is below ``min_spread``: a line, or a blob when even the
    first is), the normal is ``up_hint`` (for a line: made orthogonal to the line, which lies
    in the floor) and only the offset comes from the points. Without an up hint in that case
    the normal is the camera's up axis -y (``normal_from = "camera_axis"``).

    The normal points up, towards the camera: the camera centre is above the floor, so
    ``d = n . 0 + d > 0`` (the camera's height). Returns ``{"normal" (3,), "d", "inliers" (N,)
    bool, "rms" (m, inliers), "n_points", "n_inliers", "normal_from": "points" | "up_hint" |
    "camera_axis", "degenerate": None | "line" | "short_line" | "line_along_ray" | "blob", "spread" (3 principal standard
    deviations, m), "residuals" (N,) signed distances}``.
    """
    X = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    keep = np.isfinite(X).all(1)
    N = len(X)
    if keep.sum() < 1:
        raise ValueError("fit_floor needs at least one finite point")
    w_all = np.ones(N) if weights is None else np.asarray(weights, dtype=np.float64).reshape(N)
    keep &= np.isfinite(w_all) & (w_all > 0)
    Xk, wk = X[keep], w_all[keep]
    c = (Xk * wk[:, None]).sum(0) / wk.sum()
    cov = ((Xk - c) * wk[:, None]).T @ (Xk - c) / wk.sum()
    evals, evecs = np.linalg.eigh(cov)
    spread = np.sqrt(np.clip(evals[::-1], 0, None))
    degenerate = None
    if len(Xk) < 3 or spread[1] < min_spread:
        degenerate = "blob" if spread[0] < min_spread or len(Xk) < 2 else "line"

    if degenerate is None:
        rng = np.random.default_rng(seed)
        best, best_score = None, -1.0
        m = len(Xk)
        for _ in range(iters):
            i = rng.choice(m, 3, replace=False)
            nrm = np.cross(Xk[i[1]] - Xk[i[0]], Xk[i[2]] - Xk[i[0]])
            nn = np.linalg.norm(nrm)
            if nn < 1e-9:
                continue
            nrm /= nn
            d = -float(nrm @ Xk[i[0]])
            score = float(wk[np.abs(Xk @ nrm + d) < threshold].sum())
            if score > best_score:
                best, best_score = (nrm, d), score
        if best is None:
            nrm, d = _weighted_plane(Xk, wk)
        else:
            nrm, d = best
        for _ in range(3):
            inl = np.abs(Xk @ nrm + d) < threshold
            if inl.sum() < 3:
                break
            nrm, d = _weighted_plane(Xk[inl], wk[inl])
        normal_from = "points"
        if d < 0:
            nrm, d = -nrm, -d
        d, _ = _offset(Xk, wk, nrm, threshold)
    else:
        if up_hint is not None:
            nrm = _unit(np.asarray(up_hint, dtype=np.float64).reshape(3))
            normal_from = "up_hint"
        else:
            nrm = np.array([0.0, -1.0, 0.0])
            normal_from = "camera_axis"
        if degenerate == "line":
            u = evecs[:, -1]
            # monocular depth is far noisier than the image directions: a "line" of contacts
            # along the viewing ray is mostly depth jitter, and would tilt the plane; only a
            # line across the view is a real path on the floor that constrains the normal
            along_ray = abs(float(u @ _unit(c))) > LINE_MAX_RAY_COS
            if along_ray or spread[0] < LINE_MIN_SPREAD:  # jitter, or just the two feet
                degenerate = "short_line" if not along_ray else "line_along_ray"
            else:
                nrm = _unit(nrm - (nrm @ u) * u)
        d, _ = _offset(Xk, wk, nrm, threshold)
        if d < 0:  # the hint pointed down: the camera must be above the floor
            nrm, d = -nrm, -d
    res = np.full(N, np.nan)
    res[keep] = X[keep] @ nrm + d
    inliers = np.zeros(N, bool)
    inliers[keep] = np.abs(res[keep]) < threshold
    if inliers.any():
        rms = float(np.sqrt((res[inliers] ** 2 * w_all[inliers]).sum() / w_all[inliers].sum()))
    else:
        rms = float("nan")
    return {"normal": nrm, "d": float(d), "inliers": inliers, "rms": rms, "n_points": int(N),
            "n_inliers": int(inliers.sum()), "normal_from": normal_from, "degenerate": degenerate,
            "spread": spread.tolist(), "residuals": res}


def camera_height(n, d) -> float:
    """Distance of the camera centre (the origin) above the plane ``n . X + d = 0`` (unit n,
    oriented up): ``d``."""
    return float(d) / float(np.linalg.norm(n))


def world_from_floor(n, d, forward_hint=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The camera-to-world 4x4 of the floor's world frame.

    World z = n (up), the origin at the camera centre's foot on the floor, world y = the
    camera's forward (``forward_hint``, default its z axis) projected on the floor, x = y x z.
    So the camera centre maps to ``(0, 0, camera_height)`` and floor points to z = 0.
    """
    n = np.asarray(n, dtype=np.float64).reshape(3)
    d = float(d) / float(np.linalg.norm(n))
    n = _unit(n)
    f = np.asarray(forward_hint, dtype=np.float64).reshape(3)
    y = f - (f @ n) * n
    if np.linalg.norm(y) < 1e-6:  # looking straight down/up: use the camera's -y (image up)
        f = np.array([0.0, -1.0, 0.0])
        y = f - (f @ n) * n
    y = _unit(y)
    x = np.cross(y, n)
    R = np.stack([x, y, n])                  # rows: world axes in camera coordinates
    origin = -d * n                          # the camera centre's foot on the floor
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = -R @ origin
    return M


def project_points(points_world: np.ndarray, K: np.ndarray, cam2world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) -> pixels (N, 2) and camera depth (N,); points behind the camera
    (depth <= 0) get pixels that mean nothing, so callers keep ``depth > 0`` (or a near plane)."""
    w2c = np.linalg.inv(cam2world)
    Pc = points_world @ w2c[:3, :3].T + w2c[:3, 3]
    z = Pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (Pc @ np.asarray(K).T)[:, :2] / z[:, None]
    return uv, z


def vertical_segments(segments: np.ndarray, K: np.ndarray, cam2world: np.ndarray, tol_deg: float = 1.5) -> np.ndarray:
    """(N,) bool: the segments ``(N, 4)`` that run towards the camera's vertical vanishing point
    (the world's up, z, seen through ``K`` and ``cam2world``), within ``tol_deg``: the images of
    upright edges (a cabinet's corner, a wall's joint, a leg). On the floor only a line passing
    right under the camera does that."""
    seg = np.asarray(segments, np.float64).reshape(-1, 4)
    if not len(seg):
        return np.zeros(0, bool)
    vp = np.asarray(K, np.float64) @ (np.asarray(cam2world, np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0]))
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    return _vp_sin(vp[None], mid, seg[:, 2:])[0] <= math.sin(math.radians(tol_deg))


def scale_intrinsics(K, from_size, to_size) -> np.ndarray:
    """K for an image resized from ``from_size`` (w, h) to ``to_size``; pixel centres kept."""
    K = np.asarray(K, dtype=np.float64).copy()
    sx = to_size[0] / float(from_size[0])
    sy = to_size[1] / float(from_size[1])
    if abs(sx - 1) < 1e-12 and abs(sy - 1) < 1e-12:
        return K
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K
