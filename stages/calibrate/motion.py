"""Static or moving camera: background corners tracked with the person masked out."""
from __future__ import annotations

import logging
import math

import cv2
import numpy as np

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
    lk = dict(winSize=(21, 21), maxLevel=4,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, **lk)
    p0, st0, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **lk)
    fb = np.linalg.norm((p0 - pts).reshape(-1, 2), axis=1)
    good = (st1.ravel() == 1) & (st0.ravel() == 1) & (fb < STATIC_FB_MAX_PX)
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
        m = np.any(ms, axis=0).astype(np.uint8)
        k = 2 * max(1, int(round(STATIC_MASK_DILATE_PX * scale))) + 1
        m = cv2.dilate(m, np.ones((k, k), np.uint8))
        return np.where(m > 0, 0, 255).astype(np.uint8)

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
