"""Static or moving camera: background corners tracked with the person masked out."""
from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from .. import geometry as geo
from .inputs import _load_gray

#: Static-camera test (:func:`decide_static`), displacements in pixels of the frame scaled to
#: ``STATIC_ANALYSIS_SIDE`` on its longest side (resolution independent): the median background
#: displacement of consecutive frames (75th percentile over the sampled pairs) must stay below
#: ``STATIC_MAX_PX_PER_FRAME`` and that between the first frame and later ones below
#: ``STATIC_MAX_PX_CLIP``.
STATIC_ANALYSIS_SIDE = 640
STATIC_MAX_PX_PER_FRAME = 0.5
STATIC_MAX_PX_CLIP = 2.0
#: Sampled consecutive pairs and long-range pairs (first frame -> later frame).
STATIC_N_PAIRS = 8
STATIC_N_LONG = 4
#: Corner tracking: at most this many corners, forward-backward error below this (px), at
#: least ``STATIC_MIN_TRACKS`` tracks for a pair to count; person masks dilated by this (px).
STATIC_MAX_CORNERS = 400
STATIC_FB_MAX_PX = 0.5
STATIC_MIN_TRACKS = 20
STATIC_MASK_DILATE_PX = 15


#: Pyramidal Lucas-Kanade settings of every background track (the static test, the rotation tracker).
_LK = dict(winSize=(21, 21), maxLevel=4, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


def _track_fb(a: np.ndarray, b: np.ndarray, pts: np.ndarray, fb_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Corners ``pts`` of image a tracked into b, and which survive: found both ways with a
    forward-backward error below ``fb_max`` (px)."""
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, **_LK)
    p0, st0, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **_LK)
    fb = np.linalg.norm((p0 - pts).reshape(-1, 2), axis=1)
    return p1, (st1.ravel() == 1) & (st0.ravel() == 1) & (fb < fb_max)


def _background(person: np.ndarray, scale: float) -> np.ndarray:
    """The tracking mask (255 = background) of a person mask (bool), the person dilated by
    ``STATIC_MASK_DILATE_PX`` (of the full-size frame) so their edges stay out too."""
    k = 2 * max(1, int(round(STATIC_MASK_DILATE_PX * scale))) + 1
    m = cv2.dilate(person.astype(np.uint8), np.ones((k, k), np.uint8))
    return np.where(m > 0, 0, 255).astype(np.uint8)


def _prep(item, scale: float, size) -> np.ndarray | None:
    img = _load_gray(item)
    if img is None:
        return None
    if size is not None and img.shape[::-1] != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_NEAREST)
    if scale != 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return img


def _track(a: np.ndarray, b: np.ndarray, bg: np.ndarray | None) -> tuple[float | None, int]:
    """Median displacement of background corners from a to b (forward-backward checked)."""
    pts = cv2.goodFeaturesToTrack(a, STATIC_MAX_CORNERS, 0.01, 8, mask=bg, blockSize=7)
    if pts is None or len(pts) < STATIC_MIN_TRACKS:
        return None, 0 if pts is None else len(pts)
    p1, good = _track_fb(a, b, pts, STATIC_FB_MAX_PX)
    if good.sum() < STATIC_MIN_TRACKS:
        return None, int(good.sum())
    disp = np.linalg.norm((p1 - pts).reshape(-1, 2)[good], axis=1)
    # outliers (unmasked moving things): beyond 3 MADs of the median
    med = np.median(disp)
    mad = np.median(np.abs(disp - med)) * 1.4826 + 1e-3
    disp = disp[np.abs(disp - med) < 3 * mad + 0.1]
    return float(np.median(disp)), int(good.sum())


def decide_static(frames, masks=None, log: logging.Logger | None = None) -> tuple[bool, dict]:
    """Is the camera static? Background corners tracked between frames (person masked out).

    ``frames``: images (BGR or grey arrays) or paths, in time order; ``masks``: None or one
    person mask per frame (uint8, 255 = person; arrays, paths or None). Static when the median
    background displacement of consecutive frames stays below ``STATIC_MAX_PX_PER_FRAME`` (75th
    percentile over ``STATIC_N_PAIRS`` pairs spread over the clip) and that from the first
    frame to ``STATIC_N_LONG`` later ones below ``STATIC_MAX_PX_CLIP`` (a failed long-range
    track counts as moving). Pixels of the frame scaled to ``STATIC_ANALYSIS_SIDE``. With too
    little texture to tell, the camera is taken as static (``stats["undetermined"]``).
    """
    frames = list(frames)
    n = len(frames)
    stats: dict = {"n_frames": n, "pairs": [], "long_range": [], "per_frame_px": None,
                   "clip_px": None, "undetermined": False,
                   "thresholds": {"per_frame_px": STATIC_MAX_PX_PER_FRAME, "clip_px": STATIC_MAX_PX_CLIP,
                                  "analysis_side_px": STATIC_ANALYSIS_SIDE}}
    if n < 2:
        stats["undetermined"] = True
        stats["reason"] = "fewer than two frames"
        return True, stats
    first = _load_gray(frames[0])
    size = first.shape[::-1]
    scale = min(1.0, STATIC_ANALYSIS_SIDE / max(size))
    cache: dict[int, np.ndarray] = {}
    mcache: dict[int, np.ndarray | None] = {}

    def img(i):
        if i not in cache:
            cache[i] = _prep(frames[i], scale, size)
        return cache[i]

    def bgmask(*idx):
        ms = []
        for i in idx:
            if masks is None:
                continue
            if i not in mcache:
                mcache[i] = _prep(masks[i], scale, size) if masks[i] is not None else None
            if mcache[i] is not None:
                ms.append(mcache[i] > 127)
        if not ms:
            return None
        return _background(np.any(ms, axis=0), scale)

    starts = sorted({int(round(x)) for x in np.linspace(0, n - 2, min(STATIC_N_PAIRS, n - 1))})
    per = []
    for i in starts:
        d, k = _track(img(i), img(i + 1), bgmask(i, i + 1))
        stats["pairs"].append({"frames": [i, i + 1], "median_px": d, "n_tracks": k})
        if d is not None:
            per.append(d)
        cache.pop(i, None)
    if not per:
        stats["undetermined"] = True
        stats["reason"] = "too little background texture to track"
        return True, stats
    stats["per_frame_px"] = float(np.percentile(per, 75))
    longs = sorted({int(round(x)) for x in np.linspace(0, n - 1, STATIC_N_LONG + 1)[1:]} - {0})
    clip = 0.0
    for j in longs:
        d, k = _track(img(0), img(j), bgmask(0, j))
        stats["long_range"].append({"frames": [0, j], "median_px": d, "n_tracks": k})
        clip = max(clip, float("inf") if d is None else d)
        cache.pop(j, None)
    stats["clip_px"] = clip if math.isfinite(clip) else None
    static = stats["per_frame_px"] < STATIC_MAX_PX_PER_FRAME and clip < STATIC_MAX_PX_CLIP
    if not math.isfinite(clip):
        stats["reason"] = "the background could not be tracked from the first frame to a later one"
    if log:
        log.info("background motion: %.2f px/frame (75th pct), %s px over the clip -> %s camera",
                 stats["per_frame_px"], "lost" if not math.isfinite(clip) else f"{clip:.2f}",
                 "static" if static else "moving")
    return bool(static), stats


# ----------------------------------------------------------------------------------------
# The camera's rotation from background tracks (pan, tilt, handheld shake)
# ----------------------------------------------------------------------------------------

#: Analysis size (longest side, px) of the rotation tracker; K is scaled with the frames.
ROT_ANALYSIS_SIDE = 640
#: Corners detected on a keyframe (person masked out), their minimum distance (px).
ROT_MAX_CORNERS = 600
ROT_MIN_DISTANCE_PX = 10
#: A track is kept while its forward-backward LK error stays below this (px).
ROT_FB_MAX_PX = 1.0
#: RANSAC over 2-point rotations: hypotheses, inlier angle (px at the analysis focal length).
ROT_RANSAC_ITERS = 300
ROT_INLIER_PX = 1.5
#: A new keyframe is taken when fewer than this many tracks or this fraction of the keyframe's
#: corners survive, or the inlier fraction drops below ``ROT_MIN_INLIER_FRAC``; drift only
#: accumulates at keyframe changes, not frame by frame.
ROT_MIN_TRACKS = 40
ROT_MIN_TRACK_FRAC = 0.5
ROT_MIN_INLIER_FRAC = 0.6
#: Below this many inliers a frame's rotation is not measured (it is interpolated).
ROT_MIN_INLIERS = 15
#: The background moves as a pure rotation (no parallax for structure from motion to measure a
#: translation from) when the median residual over ALL tracks stays below this (px, analysis
#: size) and the median inlier fraction above ``ROT_PURE_MIN_INLIER_FRAC``.
ROT_PURE_MAX_PX = 0.5
ROT_PURE_MIN_INLIER_FRAC = 0.9
#: Below this median inlier fraction the background shows parallax: the camera also translates
#: (0.67-0.70 on our tracking shots, 0.99-1.0 on the pan and handheld ones).
ROT_PARALLAX_INLIER_FRAC = 0.85


def _kabsch_batch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rotations R (n, 3, 3) minimising sum |B - R A|^2 over the points of each batch item
    (A, B: (n, k, 3) unit bearings)."""
    H = np.einsum("nki,nkj->nij", B, A)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones((len(H), 3))
    D[:, 2] = d
    return (U * D[:, None, :]) @ Vt


def rotation_from_bearings(a: np.ndarray, b: np.ndarray, inlier_rad: float, seed: int = 0,
                           iters: int = ROT_RANSAC_ITERS) -> tuple[np.ndarray | None, np.ndarray]:
    """The rotation R with ``b ~ R a`` (unit bearings (N, 3)), RANSAC on 2-point samples then
    least squares on the inliers. Returns (R or None, inlier mask)."""
    N = len(a)
    if N < 2:
        return None, np.zeros(N, bool)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, N, size=(iters, 2))
    i = i[i[:, 0] != i[:, 1]]
    if len(i) == 0:
        return None, np.zeros(N, bool)
    Rs = _kabsch_batch(a[i], b[i])                                     # (m, 3, 3)
    pred = np.einsum("mij,nj->mni", Rs, a)                            # (m, N, 3)
    cos = np.einsum("mni,ni->mn", pred, b)
    score = (cos > math.cos(inlier_rad)).sum(1)
    best = int(np.argmax(score))
    inl = cos[best] > math.cos(inlier_rad)
    R = Rs[best]
    for _ in range(3):
        if inl.sum() < 3:
            break
        R = _kabsch_batch(a[inl][None], b[inl][None])[0]
        inl = (a @ R.T * b).sum(1) > math.cos(inlier_rad)
    return R, inl


def _bearings(p: np.ndarray, Kinv: np.ndarray) -> np.ndarray:
    x = np.concatenate([p.reshape(-1, 2), np.ones((len(p.reshape(-1, 2)), 1))], 1) @ Kinv.T
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def track_rotations(frames, masks, K: np.ndarray, log: logging.Logger | None = None) -> tuple[np.ndarray, dict]:
    """The camera's rotation in every frame relative to the first, from background corners.

    ``frames``: paths or images in time order; ``masks``: None or one person mask per frame
    (255 = person; dilated and kept out). A pure rotation maps bearings ``b_t = R_t,key b_key``
    (``K^-1 u``, normalised), so each frame's rotation from its keyframe is a 2-point RANSAC
    over the tracked corners (LK, forward-backward checked) followed by least squares. The
    chain is only broken at keyframe changes (too few tracks left), so drift grows with the
    number of keyframes, not of frames. A frame with too few inliers is interpolated (slerp).

    Returns ``(R (T, 3, 3), stats)``: ``R[t]`` maps camera-t coordinates to camera-0
    coordinates (``X_0 = R[t] X_t``); stats: per-frame inliers and residual (px), keyframes,
    the median residual, the frames measured.
    """
    from scipy.spatial.transform import Rotation, Slerp

    frames = list(frames)
    T = len(frames)
    first = _load_gray(frames[0])
    size = first.shape[::-1]
    scale = min(1.0, ROT_ANALYSIS_SIDE / max(size))
    Ks = geo.scale_intrinsics(K, (1.0, 1.0), (scale, scale))    # K of the analysis-size frames
    Kinv = np.linalg.inv(Ks)
    f = float(Ks[0, 0])
    inlier_rad = ROT_INLIER_PX / f

    def load(i):
        img = _prep(frames[i], scale, size)
        bg = None
        if masks is not None and masks[i] is not None:
            bg = _background(_prep(masks[i], scale, size) > 127, scale)
        return img, bg

    R_abs = np.full((T, 3, 3), np.nan)
    R_abs[0] = np.eye(3)
    measured = np.zeros(T, bool)
    measured[0] = True
    n_inl = np.zeros(T, int)
    resid = np.full(T, np.nan)
    resid_all = np.full(T, np.nan)
    inl_frac = np.full(T, np.nan)
    keyframes = [0]

    def detect(img, bg):
        p = cv2.goodFeaturesToTrack(img, ROT_MAX_CORNERS, 0.01, ROT_MIN_DISTANCE_PX, mask=bg, blockSize=7)
        return np.zeros((0, 1, 2), np.float32) if p is None else p.astype(np.float32)

    prev, prev_bg = load(0)
    key_R = np.eye(3)
    key_pts = detect(prev, prev_bg)          # corners on the keyframe
    cur_pts = key_pts.copy()                 # the same corners tracked to the previous frame
    n_key = len(key_pts)
    last_R = np.eye(3)                       # rotation of the last measured frame
    for t in range(1, T):
        img, bg = load(t)
        R_t, inl = None, np.zeros(0, bool)
        if len(cur_pts) >= 2:
            p1, good = _track_fb(prev, img, cur_pts, ROT_FB_MAX_PX)
            if bg is not None:  # a corner that walked onto the person is dropped
                xy = np.round(p1.reshape(-1, 2)).astype(int)
                inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < bg.shape[1]) & (xy[:, 1] < bg.shape[0])
                good &= inside
                good[inside] &= bg[xy[inside, 1], xy[inside, 0]] > 0
            key_pts, cur_pts = key_pts[good], p1[good]
            if len(cur_pts) >= ROT_MIN_INLIERS:
                b_key, obs = _bearings(key_pts, Kinv), _bearings(cur_pts, Kinv)
                Rk, inl = rotation_from_bearings(b_key, obs, inlier_rad, seed=t)
                if Rk is not None and inl.sum() >= ROT_MIN_INLIERS:
                    R_t = key_R @ Rk.T
                    pred = b_key @ Rk.T
                    err = np.linalg.norm(pred[:, :2] / pred[:, 2:3] - obs[:, :2] / obs[:, 2:3], axis=1) * f
                    resid[t] = float(np.median(err[inl]))
                    resid_all[t] = float(np.median(err))      # parallax shows here, not in the inliers
                    inl_frac[t] = float(inl.mean())
        if R_t is not None:
            R_abs[t] = R_t
            measured[t] = True
            n_inl[t] = int(inl.sum())
            last_R = R_t
        # a new keyframe when the tracks thin out or stop agreeing with one rotation
        frac_inl = inl.mean() if len(inl) else 0.0
        if (len(cur_pts) < max(ROT_MIN_TRACKS, ROT_MIN_TRACK_FRAC * n_key) or frac_inl < ROT_MIN_INLIER_FRAC):
            key_R = last_R if R_t is None else R_t
            key_pts = detect(img, bg)
            cur_pts = key_pts.copy()
            n_key = len(key_pts)
            keyframes.append(t)
        prev = img
    ts = np.flatnonzero(measured)
    if len(ts) < T:
        rots = Rotation.from_matrix(R_abs[ts])
        if len(ts) == 1:
            R_abs[:] = R_abs[ts[0]]
        else:
            R_abs = Slerp(ts.astype(float), rots)(np.clip(np.arange(T, dtype=float), ts[0], ts[-1])).as_matrix()
    ang = np.degrees(np.linalg.norm(Rotation.from_matrix(R_abs).as_rotvec(), axis=1))
    stats = {"n_frames": T, "n_measured": int(measured.sum()), "keyframes": keyframes,
             "median_residual_px": float(np.nanmedian(resid)) if np.isfinite(resid).any() else None,
             "median_inliers": float(np.median(n_inl[1:])) if T > 1 else None,
             "median_residual_all_px": float(np.nanmedian(resid_all)) if np.isfinite(resid_all).any() else None,
             "median_inlier_frac": float(np.nanmedian(inl_frac)) if np.isfinite(inl_frac).any() else None,
             "parallax": bool(np.isfinite(inl_frac).any() and np.nanmedian(inl_frac) < ROT_PARALLAX_INLIER_FRAC),
             "pure_rotation": bool(np.isfinite(resid_all).any() and np.nanmedian(resid_all) < ROT_PURE_MAX_PX
                                   and np.nanmedian(inl_frac) >= ROT_PURE_MIN_INLIER_FRAC),
             "max_angle_deg": float(ang.max()), "analysis_scale": scale,
             "constants": {"ROT_INLIER_PX": ROT_INLIER_PX, "ROT_MIN_INLIERS": ROT_MIN_INLIERS,
                           "ROT_MIN_TRACKS": ROT_MIN_TRACKS, "ROT_ANALYSIS_SIDE": ROT_ANALYSIS_SIDE}}
    if log:
        log.info("rotation tracking: %d of %d frames measured, %d keyframes, median residual %s px, "
                 "largest rotation from frame 0 %.1f deg", stats["n_measured"], T, len(keyframes),
                 "n/a" if stats["median_residual_px"] is None else f"{stats['median_residual_px']:.2f}",
                 stats["max_angle_deg"])
    return R_abs, stats
