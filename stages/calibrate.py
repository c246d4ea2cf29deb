"""Stage ``calibrate``: intrinsics, static-vs-moving camera, gravity and the floor, camera poses.

Two entry points (two workflow jobs):

:func:`run_intrinsics` -> ``camera/intrinsics.json``. The intrinsics, in this order:

1. ``config``: ``cfg["intrinsics"]`` ({fx, fy, cx, cy}, source-video pixels);
2. ``calibration_file``: ``cfg["calibration_file"]``, else a file found next to the source
   (:func:`find_calibration_file`: a PROX recording ``<root>/recordings/<rec>/Color/`` has
   ``<root>/calibration/Color.json``; a video file ``clip.mp4`` may have
   ``clip.calibration.json``). Formats: PROX ``{"camera_mtx": 3x3, "k": [...]}`` or ours
   ``{"K": 3x3, "dist": [...], "width": .., "height": ..}`` (width/height optional: the pixel
   grid K is given in, default the source size);
3. ``vanishing_points``: Manhattan-world self-calibration from line segments on a few frames
   (:func:`stages.geometry.estimate_focal_from_vps`), accepted only when plausible and
   consistent (see ``VP_*`` constants here and in :mod:`stages.geometry`);
4. ``fov_prior``: ``cfg["fov_prior_deg"]`` horizontal, principal point at the image centre.

Intrinsics given in source pixels are scaled to the extracted frames (``video.json`` width,
height vs source_width, source_height), pixel centres kept: ``c' = (c + 0.5) * s - 0.5``.

:func:`run` -> ``camera/camera.json`` + ``camera/floor_fit.png``: static or moving camera
(:func:`decide_static`, or ``cfg["static_camera"]``), the floor plane fitted to the person's
foot contacts (:func:`stages.geometry.fit_floor`; the person's mean body vertical is the up
hint for degenerate contacts), the world frame from it (z up, floor z = 0, origin under the
camera, y = the camera's forward on the floor), a cross-check of the floor normal against the
vertical vanishing direction of the frame, and for a moving camera per-frame poses from
pycolmap structure-from-motion (person masked out, intrinsics fixed) at the metric scale given
by the person.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from pipeline.config import load_config
from pipeline.formats import read_video_json
from pipeline.logging import get_logger
from pipeline.paths import frame_name
from scenemi import __version__
from scenemi.errors import InputError
from scenemi.io.atomic import atomic_path, write_json
from scenemi.skeleton import ANKLE_HEIGHT, JOINT_INDEX, Skeleton

from . import geometry as geo

PRODUCER = "stages.calibrate"

# ----------------------------------------------------------------------------------------
# Constants
# ----------------------------------------------------------------------------------------

#: Frames (spread over the clip, the median one first) whose line segments calibrate.
VP_N_FRAMES = 3
#: RANSAC runs (seeds) per frame; every successful run must agree.
VP_RANSAC_RUNS = 2
#: At least this many runs must succeed, and their focal lengths must agree within
#: ``VP_MAX_REL_SPREAD`` ((max - min) / median).
VP_MIN_RUNS = 2
VP_MAX_REL_SPREAD = 0.05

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

#: Structure from motion (moving camera): at most this many frames (evenly strided) go into
#: pycolmap; poses of the frames in between are interpolated.
SFM_MAX_FRAMES = 80
SFM_MAX_FEATURES = 2048
SFM_SEQUENTIAL_OVERLAP = 10
#: The initial pair's minimum triangulation angle (degrees; COLMAP's default 16 suits photo
#: collections, video frames have small baselines).
SFM_INIT_MIN_TRI_ANGLE_DEG = 4.0
#: Metric scale: SfM points within these radii (fractions of the image width, tried in turn)
#: of a foot contact's image position give the depth ratio (PnP depth / SfM depth).
SFM_SCALE_RADII = (0.03, 0.06, 0.12)

_JOINTS_KEY, _VALID_KEY = "joints_cam", "valid"


# ----------------------------------------------------------------------------------------
# Reading inputs
# ----------------------------------------------------------------------------------------

def _read_json(path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} not found")
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"not a valid JSON {what}: {e}") from None
    if not isinstance(data, dict):
        raise InputError(path, f"a {what} must be a JSON object")
    return data


def find_calibration_file(source) -> Path | None:
    """A calibration file next to the video's source, or None.

    An image folder (a PROX recording's ``Color/``): ``calibration/Color.json`` in the folders
    above it, nearest first: ``<rec>/calibration``, ``<rec>/../calibration``, and the PROX
    dataset root ``<root>/calibration`` (recordings are ``<root>/recordings/<rec>/Color``).
    A video file: ``<stem>.calibration.json`` beside it, then ``<its folder>/calibration/Color.json``.
    """
    if not source:
        return None
    src = Path(source)
    if src.is_dir():
        src = src.resolve()
        cands = [p / "calibration" / "Color.json" for p in (src.parent, src.parent.parent,
                                                             src.parent.parent.parent)]
    else:
        cands = [src.with_name(src.stem + ".calibration.json"),
                 src.parent / "calibration" / "Color.json"]
    for c in cands:
        if c.is_file():
            return c
    return None


def load_calibration(path) -> dict:
    """``{"K" (3, 3), "dist" list or None, "size" (w, h) or None}`` from a calibration JSON:
    PROX ``camera_mtx`` (+ ``k``) or ours ``K`` (+ ``dist``, ``width``, ``height``)."""
    data = _read_json(path, "calibration file")
    key = "camera_mtx" if "camera_mtx" in data else "K" if "K" in data else None
    if key is None:
        raise InputError(path, "a calibration file needs 'camera_mtx' (PROX) or 'K': a 3x3 matrix")
    try:
        K = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, f"'{key}' is not a 3x3 matrix of numbers") from None
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise InputError(path, f"'{key}' must be a 3x3 matrix of finite numbers, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"'{key}': the focal lengths K[0][0], K[1][1] must be positive")
    K = K / K[2, 2] if K[2, 2] not in (0.0, 1.0) else K
    dist = data.get("k", data.get("dist"))
    if dist is not None:
        try:
            dist = [float(x) for x in np.asarray(dist, dtype=np.float64).ravel()]
        except (TypeError, ValueError):
            raise InputError(path, "distortion coefficients ('k'/'dist') must be numbers") from None
    size = None
    if isinstance(data.get("width"), (int, float)) and isinstance(data.get("height"), (int, float)):
        size = (float(data["width"]), float(data["height"]))
    return {"K": K, "dist": dist, "size": size}


def _frames_dir(video_json) -> Path:
    return Path(video_json).parent


def _frame_paths(video_json, video: dict) -> list[Path]:
    d = _frames_dir(video_json)
    n = int(video.get("n_frames") or 0)
    paths = [d / frame_name(i) for i in range(n)]
    return [p for p in paths if p.is_file()]


def _mask_paths(segment_dir, frame_paths: list[Path]) -> list[Path | None] | None:
    if segment_dir is None:
        return None
    d = Path(segment_dir) / "person"
    if not d.is_dir():
        return None
    out = [(d / p.name).with_suffix(".png") for p in frame_paths]
    out = [p if p.is_file() else None for p in out]
    return out if any(p is not None for p in out) else None


def _load_gray(item) -> np.ndarray | None:
    if item is None:
        return None
    if isinstance(item, (str, os.PathLike)):
        img = cv2.imread(os.fspath(item), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(item, "cannot read this image")
        return img
    return geo._gray(item)


def _spread_indices(n: int, k: int) -> list[int]:
    """``k`` frame indices spread over ``n`` frames, the median one first."""
    if n <= 0:
        return []
    mid = (n - 1) // 2
    out = [mid]
    for q in np.linspace(0, n - 1, k + 2)[1:-1]:
        i = int(round(q))
        if i not in out:
            out.append(i)
    return out[:max(k, 1)]


# ----------------------------------------------------------------------------------------
# Intrinsics
# ----------------------------------------------------------------------------------------

def _vp_calibrate(frames, masks, width: int, height: int) -> dict:
    """Focal length from vanishing points on a few frames; diagnostics for intrinsics.json."""
    runs = []
    ok_runs = []
    for fi, img in frames:
        m = masks.get(fi) if masks else None
        seg = geo.detect_segments(img, mask=m)
        for seed in range(VP_RANSAC_RUNS):
            r = geo.estimate_focal_from_vps(seg, width, height, seed=seed)
            runs.append({"frame": fi, "seed": seed, "ok": r["ok"], "f": r["f"],
                         "f_hypothesis": r["f_hypothesis"], "f_rel_std": r["f_rel_std"],
                         "n_inliers": r["n_inliers"], "n_segments": r["n_segments"],
                         "reason": r["reason"]})
            if r["ok"]:
                ok_runs.append((fi, r, seg))
    fs = np.array([r["f"] for r in runs if r["ok"]], dtype=np.float64)
    diag = {"frames": [fi for fi, _ in frames], "runs": runs, "f": None, "rel_spread": None,
            "accepted": False, "reason": None,
            "constants": {"VP_RANSAC_ITERS": geo.VP_RANSAC_ITERS, "VP_INLIER_PX": geo.VP_INLIER_PX,
                          "VP_FOV_RANGE_DEG": list(geo.VP_FOV_RANGE_DEG),
                          "VP_MAX_REL_STD": geo.VP_MAX_REL_STD, "VP_MIN_RUNS": VP_MIN_RUNS,
                          "VP_MAX_REL_SPREAD": VP_MAX_REL_SPREAD}}
    if len(fs) < VP_MIN_RUNS:
        reasons = sorted({r["reason"] for r in runs if r["reason"]})
        diag["reason"] = (f"{len(fs)} of {len(runs)} RANSAC runs succeeded (need {VP_MIN_RUNS})"
                          + (": " + "; ".join(reasons) if reasons else ""))
        return diag
    med = float(np.median(fs))
    spread = float((fs.max() - fs.min()) / med)
    diag["rel_spread"] = spread
    if spread > VP_MAX_REL_SPREAD:
        diag["reason"] = f"the runs disagree: focal lengths {fs.round(1).tolist()} (spread {spread:.1%})"
        return diag
    diag.update(f=med, accepted=True)
    if ok_runs:  # the run nearest the accepted value, for the diagnostics and the picture
        fi, r, seg = min(ok_runs, key=lambda x: abs(x[1]["f"] - med))
        diag["best"] = {"frame": fi, "vps": r["vps"], "rotation": r["rotation"],
                        "n_inliers": r["n_inliers"]}
        diag["_plot"] = (fi, r, seg)
    return diag


def plot_vanishing_points(image, result: dict, segments, path, title: str = "") -> None:
    """A diagnostic picture: segments coloured by vanishing point (grey = none), VP markers."""
    img = np.asarray(image)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    img = (0.6 * img).astype(np.uint8)
    colours = [(60, 60, 255), (60, 220, 60), (255, 140, 40)]
    labels = result.get("labels")
    for i, s in enumerate(np.asarray(segments)):
        lab = -1 if labels is None else int(labels[i])
        c = colours[lab] if lab >= 0 else (150, 150, 150)
        cv2.line(img, (int(round(s[0])), int(round(s[1]))), (int(round(s[2])), int(round(s[3]))), c,
                 2, cv2.LINE_AA)
    h, w = img.shape[:2]
    for k, v in enumerate(result.get("vps") or []):
        if abs(v[2]) < 1e-12:
            continue
        x, y = v[0], v[1]
        if 0 <= x < w and 0 <= y < h:
            cv2.drawMarker(img, (int(x), int(y)), colours[k], cv2.MARKER_CROSS, 24, 2)
        else:  # an arrow at the border towards it
            c = np.array([w / 2, h / 2])
            d = np.array([x, y]) - c
            t = min((w / 2 - 10) / max(abs(d[0]), 1e-9), (h / 2 - 10) / max(abs(d[1]), 1e-9))
            p = c + d * t
            q = c + d * t * 0.9
            cv2.arrowedLine(img, (int(q[0]), int(q[1])), (int(p[0]), int(p[1])), colours[k], 2,
                            tipLength=0.4)
    text = title or (f"f = {result.get('f', 0):.1f} px, FOV {result.get('fov_deg', 0):.1f} deg, "
                     f"inliers {result.get('n_inliers')}")
    cv2.putText(img, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(os.fspath(tmp), img):
            raise OSError(f"cannot write {path}")


def run_intrinsics(video_json, out_json, cfg: dict | None = None, log: logging.Logger | None = None,
                   *, segment_dir=None, plot_png=None) -> dict:
    """Intrinsics of the extracted frames -> ``out_json`` (``camera/intrinsics.json``).

    ``segment_dir`` (optional): person masks ``segment/person/*.png`` keep the person's edges
    out of the vanishing points. ``plot_png`` (optional): a vanishing-point diagnostic picture
    (written when the vanishing points were tried). Returns the record written.
    """
    cfg = load_config(cfg or {}, require_videos=False)
    log = log or get_logger("calibrate")
    video = read_video_json(video_json)
    W, H = int(video["width"]), int(video["height"])
    src_size = (float(video["source_width"]), float(video["source_height"]))
    K = None
    dist = None
    source = None
    vp_diag = None
    method = None

    if cfg.get("intrinsics"):
        i = cfg["intrinsics"]
        K = geo.scale_intrinsics(geo.intrinsic_matrix(i["fx"], i["fy"], i["cx"], i["cy"]), src_size, (W, H))
        method = "config"
        log.info("intrinsics from the config (fx %.1f, fy %.1f in source pixels)", i["fx"], i["fy"])
    else:
        calib = None
        if cfg.get("calibration_file"):
            calib = Path(cfg["calibration_file"])
            if not calib.is_file():
                raise InputError(calib, "calibration file not found (config key 'calibration_file')")
        else:
            calib = find_calibration_file(video.get("source"))
        if calib is not None:
            c = load_calibration(calib)
            K = geo.scale_intrinsics(c["K"], c["size"] or src_size, (W, H))
            dist = c["dist"]
            source = os.fspath(calib)
            method = "calibration_file"
            log.info("intrinsics from the calibration file %s", calib)

    if K is None:
        paths = _frame_paths(video_json, video)
        masks_all = _mask_paths(segment_dir, paths)
        idx = _spread_indices(len(paths), VP_N_FRAMES)
        frames = [(i, _load_gray(paths[i])) for i in idx]
        masks = {i: _load_gray(masks_all[i]) for i in idx if masks_all and masks_all[i] is not None}
        for i, img in frames:
            if img.shape != (H, W):
                raise InputError(paths[i], f"frame size {img.shape[1]}x{img.shape[0]} differs from "
                                           f"video.json's {W}x{H}")
        if frames:
            vp_diag = _vp_calibrate(frames, masks, W, H)
        else:
            vp_diag = {"accepted": False, "reason": "no frames found next to video.json", "runs": []}
        plot = vp_diag.pop("_plot", None)
        if vp_diag["accepted"]:
            f = vp_diag["f"]
            cx, cy = geo.principal_point(W, H)
            K = geo.intrinsic_matrix(f, f, cx, cy)
            method = "vanishing_points"
            log.info("intrinsics from vanishing points: f = %.1f px (FOV %.1f deg; %d runs, spread %.1f%%)",
                     f, geo.fov_from_focal(f, W), sum(r["ok"] for r in vp_diag["runs"]),
                     100 * vp_diag["rel_spread"])
        else:
            log.warning("vanishing points rejected (%s); using the %.0f deg field-of-view prior",
                        vp_diag["reason"], cfg["fov_prior_deg"])
        if plot_png is not None and frames:
            if plot is not None:
                fi, r, seg = plot
                img = dict(frames)[fi]
                plot_vanishing_points(img, r, seg, plot_png)
            else:
                fi, img = frames[0]
                seg = geo.detect_segments(img, mask=masks.get(fi))
                r = geo.estimate_focal_from_vps(seg, W, H)
                plot_vanishing_points(img, r, seg, plot_png,
                                      title=f"vanishing points rejected: {str(vp_diag['reason'])[:70]}")
    if K is None:
        f = geo.focal_from_fov(float(cfg["fov_prior_deg"]), W)
        cx, cy = geo.principal_point(W, H)
        K = geo.intrinsic_matrix(f, f, cx, cy)
        method = "fov_prior"

    record = {
        "K": K.tolist(),
        "width": W,
        "height": H,
        "fov_deg": geo.fov_from_focal(float(K[0, 0]), W),
        "method": method,
        "source": source,
        "dist": dist,
        "vanishing_points": vp_diag,
        "meta": {"producer": PRODUCER, "version": __version__, "frame": "camera", "units": "px",
                 "source_size": [int(src_size[0]), int(src_size[1])]},
    }
    write_json(out_json, record)
    return record


def read_intrinsics(path) -> dict:
    d = _read_json(path, "intrinsics record")
    try:
        K = np.asarray(d["K"], dtype=np.float64)
        assert K.shape == (3, 3) and np.isfinite(K).all()
        int(d["width"]), int(d["height"])
    except (KeyError, AssertionError, TypeError, ValueError):
        raise InputError(path, "an intrinsics record needs 'K' (3x3), 'width' and 'height'") from None
    d["K"] = K
    return d


# ----------------------------------------------------------------------------------------
# Static or moving
# ----------------------------------------------------------------------------------------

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


# ----------------------------------------------------------------------------------------
# Landmarks, contacts, up hint
# ----------------------------------------------------------------------------------------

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


# ----------------------------------------------------------------------------------------
# Structure from motion (moving camera)
# ----------------------------------------------------------------------------------------

def _slerp_poses(ts: np.ndarray, Rs: np.ndarray, Cs: np.ndarray, tq: np.ndarray):
    """Interpolate camera rotations (world->cam, slerp) and centres (linear) at times tq."""
    from scipy.spatial.transform import Rotation, Slerp
    if len(ts) == 1:
        return np.repeat(Rs, len(tq), 0), np.repeat(Cs, len(tq), 0)
    tqc = np.clip(tq, ts[0], ts[-1])
    R = Slerp(ts, Rotation.from_matrix(Rs))(tqc).as_matrix()
    C = np.stack([np.interp(tqc, ts, Cs[:, k]) for k in range(3)], 1)
    return R, C


def sfm_poses(frame_paths: list[Path], mask_paths, K: np.ndarray, width: int, height: int,
              log: logging.Logger, *, max_frames: int | None = None, max_features: int | None = None,
              workdir=None) -> dict:
    """Camera poses of every frame by pycolmap incremental SfM, up to scale.

    The person is masked out of the features; intrinsics fixed to K (PINHOLE). At most
    ``SFM_MAX_FRAMES`` evenly strided frames; the rest are interpolated. Returns
    ``{"R" (T,3,3) world->cam, "C" (T,3) centres, "registered" (T,) bool (reconstructed, not
    interpolated), "points" (P,3), "obs": {frame: (xy (k,2), point index (k,))}, "n_images"}``
    in SfM units. Raises InputError when pycolmap is missing or the reconstruction fails.
    """
    try:
        import pycolmap
    except ImportError:
        raise InputError(frame_paths[0].parent if frame_paths else None,
                         "the camera moves, and a moving camera needs pycolmap (pip install "
                         "pycolmap==4.2.1) for structure from motion; or set static_camera: true "
                         "if the camera is in fact static") from None
    T = len(frame_paths)
    stride = max(1, math.ceil(T / (max_frames or SFM_MAX_FRAMES)))
    use = list(range(0, T, stride))
    if use[-1] != T - 1:
        use.append(T - 1)
    tmp = Path(tempfile.mkdtemp(prefix="scenemi_sfm_", dir=workdir))
    old_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = int(os.environ.get("SCENEMI_COLMAP_LOGLEVEL", 2))  # COLMAP's own INFO lines would flood the job's log
    try:
        img_dir, mask_dir = tmp / "images", tmp / "masks"
        img_dir.mkdir()
        mask_dir.mkdir()
        names = []
        for i in use:
            name = frame_paths[i].name
            names.append(name)
            try:
                os.symlink(os.path.abspath(frame_paths[i]), img_dir / name)
            except OSError:
                shutil.copy(frame_paths[i], img_dir / name)
            m = _load_gray(mask_paths[i]) if mask_paths and mask_paths[i] is not None else None
            keep = np.full((height, width), 255, np.uint8)
            if m is not None:
                if m.shape != (height, width):
                    m = cv2.resize(m, (width, height), interpolation=cv2.INTER_NEAREST)
                m = cv2.dilate((m > 127).astype(np.uint8), np.ones((15, 15), np.uint8))
                keep[m > 0] = 0  # COLMAP: features on black mask pixels are ignored
            cv2.imwrite(os.fspath(mask_dir / (name + ".png")), keep)
        db = tmp / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(f"{x:.6f}" for x in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
        reader.mask_path = os.fspath(mask_dir)
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = 2
        ext.use_gpu = False
        ext.sift.max_num_features = max_features or SFM_MAX_FEATURES
        log.info("SfM: extracting features on %d frames (stride %d)", len(use), stride)
        pycolmap.extract_features(db, img_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext,
                                  device=pycolmap.Device.cpu)
        match = pycolmap.FeatureMatchingOptions()
        match.num_threads = 2
        match.use_gpu = False
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = SFM_SEQUENTIAL_OVERLAP
        pairing.loop_detection = False
        log.info("SfM: sequential matching")
        pycolmap.match_sequential(db, matching_options=match, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
        opts = pycolmap.IncrementalPipelineOptions()
        opts.num_threads = 2
        opts.random_seed = 0
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        opts.multiple_models = False
        # video: small baselines between neighbouring frames, intrinsics known
        opts.mapper.init_min_tri_angle = SFM_INIT_MIN_TRI_ANGLE_DEG
        opts.mapper.init_min_num_inliers = 50
        opts.mapper.abs_pose_refine_focal_length = False
        opts.mapper.abs_pose_refine_extra_params = False
        log.info("SfM: incremental mapping")
        out = tmp / "sparse"
        out.mkdir()
        recs = pycolmap.incremental_mapping(db, img_dir, out, options=opts)
        if not recs:
            raise InputError(frame_paths[0].parent, "structure from motion failed: no reconstruction "
                             "(too little background texture or motion?); a static camera does not need it")
        rec = max(recs.values(), key=lambda r: r.num_reg_images())
        index = {name: i for name, i in zip(names, use)}
        pid_index: dict[int, int] = {}
        pts = []
        for pid, p in rec.points3D.items():
            pid_index[pid] = len(pts)
            pts.append(np.asarray(p.xyz, dtype=np.float64))
        reg_t, reg_R, reg_C, obs = [], [], [], {}
        for img in rec.images.values():
            if not img.has_pose or img.name not in index:
                continue
            i = index[img.name]
            pose = img.cam_from_world()
            R = np.asarray(pose.rotation.matrix(), dtype=np.float64)
            t = np.asarray(pose.translation, dtype=np.float64)
            reg_t.append(i)
            reg_R.append(R)
            reg_C.append(-R.T @ t)
            xy, ids = [], []
            for p2 in img.points2D:
                if p2.has_point3D():
                    xy.append(np.asarray(p2.xy, dtype=np.float64))
                    ids.append(pid_index[p2.point3D_id])
            obs[i] = (np.asarray(xy).reshape(-1, 2), np.asarray(ids, dtype=np.int64))
        if len(reg_t) < 2:
            raise InputError(frame_paths[0].parent, f"structure from motion registered only {len(reg_t)} frame(s)")
        order = np.argsort(reg_t)
        ts = np.asarray(reg_t, dtype=np.float64)[order]
        Rs = np.asarray(reg_R)[order]
        Cs = np.asarray(reg_C)[order]
        R_all, C_all = _slerp_poses(ts, Rs, Cs, np.arange(T, dtype=np.float64))
        registered = np.zeros(T, bool)
        registered[np.asarray(reg_t, dtype=int)] = True
        log.info("SfM: %d of %d frames registered, %d points", len(reg_t), len(use), len(pts))
        return {"R": R_all, "C": C_all, "registered": registered, "points": np.asarray(pts).reshape(-1, 3),
                "obs": obs, "n_images": len(use), "stride": stride}
    finally:
        pycolmap.logging.minloglevel = old_level
        shutil.rmtree(tmp, ignore_errors=True)


def _cam0_from_cam(sfm: dict, scale: float) -> np.ndarray:
    """(T, 4, 4) metric poses of every frame's camera in the first frame's camera frame."""
    R, C = sfm["R"], sfm["C"] * scale
    T = len(R)
    M = np.zeros((T, 4, 4))
    M[:, :3, :3] = R[0] @ np.transpose(R, (0, 2, 1))       # X0 = R0 (R_t^T x + C_t - C0)
    M[:, :3, 3] = (C - C[0]) @ R[0].T
    M[:, 3, 3] = 1.0
    return M


def sfm_metric_scale(sfm: dict, contacts: dict, K: np.ndarray, width: int) -> tuple[float, dict]:
    """Metres per SfM unit: at each foot contact (metric, in its camera's frame), the ratio of
    its depth to the median SfM depth of the points seen near its image position."""
    ratios = []
    used_radius = None
    for rad in SFM_SCALE_RADII:
        r_px = rad * width
        ratios = []
        for x, fi in zip(contacts["points"], contacts["frames"]):
            fi = int(fi)
            if fi not in sfm["obs"] or x[2] <= 0:
                continue
            xy, ids = sfm["obs"][fi]
            if len(ids) == 0:
                continue
            u = K @ x
            u = u[:2] / u[2]
            near = np.linalg.norm(xy - u, axis=1) < r_px
            if near.sum() < 3:
                continue
            Xw = sfm["points"][ids[near]]
            z = (Xw - sfm["C"][fi]) @ sfm["R"][fi][2]
            z = z[z > 0]
            if len(z) >= 3:
                ratios.append(x[2] / float(np.median(z)))
        if len(ratios) >= 3:
            used_radius = rad
            break
    if len(ratios) < 1:
        raise InputError(None, "structure from motion: no reconstructed points near the feet, the "
                               "metric scale cannot be fixed")
    s = float(np.median(ratios))
    return s, {"scale_m_per_unit": s, "n_ratios": len(ratios), "radius_frac": used_radius,
               "ratio_iqr": [float(np.percentile(ratios, 25)), float(np.percentile(ratios, 75))]}


# ----------------------------------------------------------------------------------------
# The stage
# ----------------------------------------------------------------------------------------

def _lowest_points(P: np.ndarray, groups, heights, up, valid) -> dict:
    return geo.select_contact_points(P, valid, 1.0, groups, heights=heights, up=up, max_speed=np.inf)


def run(video_json, segment_dir, landmarks_npz, intrinsics_json, out_json, plot_png,
        cfg: dict | None = None, log: logging.Logger | None = None) -> dict:
    """Camera record (``camera/camera.json``) and the floor plot (``camera/floor_fit.png``).

    See the module docstring; the record's keys: ``K, width, height, static, cam2world (4x4,
    or one per frame when moving), floor {normal_cam, d_cam, n_points, n_inliers, rms_m,
    normal_from, degenerate, spread_m, inlier_threshold_m, frame}, camera_height, gravity
    {up_cam, vp_check_deg, vertical_vp_cam, body_up_cam, body_up_deg, up_hint_from}, method
    {intrinsics, motion, floor}, motion_stats, contacts, meta``.
    """
    cfg = load_config(cfg or {}, require_videos=False)
    log = log or get_logger("calibrate")
    video = read_video_json(video_json)
    intr = read_intrinsics(intrinsics_json)
    K = intr["K"]
    W, H = int(intr["width"]), int(intr["height"])
    if (W, H) != (int(video["width"]), int(video["height"])):
        raise InputError(intrinsics_json, f"intrinsics are for {W}x{H} frames but video.json says "
                                          f"{video['width']}x{video['height']}: rerun the intrinsics")
    frame_paths = _frame_paths(video_json, video)
    mask_paths = _mask_paths(segment_dir, frame_paths)
    lm = read_landmarks(landmarks_npz)
    T = lm["T"]
    valid = lm["valid"]
    if not valid.any():
        raise InputError(landmarks_npz, "no frame with a person: the floor cannot be fitted from foot contacts")
    fps = float(video.get("fps") or 30.0)
    times = lm.get("frame_times")
    if times is None:
        ft = video.get("frame_times")
        times = np.asarray(ft, dtype=np.float64) if ft is not None and len(ft) == T else None

    # --- static or moving ---------------------------------------------------------------
    sc = cfg.get("static_camera", "auto")
    if sc == "auto":
        if len(frame_paths) >= 2:
            static, mstats = decide_static(frame_paths, mask_paths, log=log)
        else:
            static, mstats = True, {"undetermined": True, "reason": "fewer than two frames"}
        mstats["decided_by"] = "background_motion"
    else:
        static, mstats = bool(sc), {"decided_by": "config"}
    log.info("camera: %s (%s)", "static" if static else "moving", mstats["decided_by"])

    P, groups, heights = foot_points(lm)
    body_up = body_up_hint(lm["joints_cam"], valid)

    # --- vertical vanishing direction of the median frame (up hint and cross-check) -------
    vp_dir, mid = None, None
    if frame_paths:
        mid = min((len(frame_paths) - 1) // 2, T - 1)
        img = cv2.imread(os.fspath(frame_paths[mid]), cv2.IMREAD_GRAYSCALE)
        m = _load_gray(mask_paths[mid]) if mask_paths and mask_paths[mid] is not None else None
        if img is not None:
            vp_dir = geo.vertical_vanishing_direction(img, K, mask=m)

    sfm_info = None
    cam0_from_cam = None
    if static:
        pts_frame, joints_frame, vp_frame = P, lm["joints_cam"], vp_dir
    else:
        if len(frame_paths) != T:
            raise InputError(landmarks_npz, f"{T} landmark frames but {len(frame_paths)} frames: "
                                            "the moving-camera path needs one landmark row per frame")
        sfm = sfm_poses(frame_paths, mask_paths, K, W, H, log)
        # the metric scale from the depth of the feet: first from every frame's lowest foot
        # points, then again from the still feet found with that scale (camera-frame foot
        # speeds mean nothing when the camera moves)
        cand = geo.select_contact_points(P, valid, fps, groups, heights=heights, up=body_up,
                                         max_speed=np.inf, times=times)
        for _ in range(2):
            scale, sinfo = sfm_metric_scale(sfm, cand, K, W)
            cam0_from_cam = _cam0_from_cam(sfm, scale)
            Rt, tt = cam0_from_cam[:, :3, :3], cam0_from_cam[:, None, :3, 3]
            pts_frame = np.einsum("tij,tkj->tki", Rt, P) + tt
            joints_frame = np.einsum("tij,tkj->tki", Rt, lm["joints_cam"]) + tt
            up0 = body_up_hint(joints_frame, valid)
            still = geo.select_contact_points(pts_frame, valid, fps, groups, heights=heights, up=up0,
                                              times=times)
            if len(still["frames"]) < MIN_CONTACTS:
                break
            cand = geo.select_contact_points(P, np.isin(np.arange(T), still["frames"]) & valid, fps,
                                             groups, heights=heights, up=body_up, max_speed=np.inf)
        vp_frame = None if vp_dir is None else cam0_from_cam[mid, :3, :3] @ vp_dir
        sfm_info = {**sinfo, "n_images": sfm["n_images"], "n_registered": int(sfm["registered"].sum()),
                    "n_points": int(len(sfm["points"])), "stride": sfm["stride"]}
    body_frame = body_up_hint(joints_frame, valid)

    # the up hint for degenerate contacts: the vertical vanishing direction when it agrees
    # with the body's vertical, else the body's vertical
    up_frame, up_from = body_frame, "body"
    if vp_frame is not None and (body_frame is None or geo.angle_deg(vp_frame, body_frame) <= UP_HINT_VP_MAX_DEG):
        up_frame, up_from = vp_frame, "vertical_vp"

    contacts = geo.select_contact_points(pts_frame, valid, fps, groups, heights=heights, up=body_frame,
                                         times=times)
    contact_method = "still_feet"
    if len(contacts["points"]) < MIN_CONTACTS:
        log.warning("only %d still-foot frames: using the lowest foot point of every valid frame",
                    len(contacts["points"]))
        contacts = _lowest_points(pts_frame, groups, heights, body_frame, valid)
        contact_method = "lowest_feet"
    floor = geo.fit_floor(contacts["points"], up_hint=up_frame)
    n, d = floor["normal"], floor["d"]
    if floor["degenerate"]:
        log.info("the contacts do not span an area (%s, spread %s m): floor normal from the %s",
                 floor["degenerate"], np.round(floor["spread"], 3).tolist(),
                 "up hint (" + up_from + ")" if floor["normal_from"] == "up_hint" else floor["normal_from"])
    world_from_cam0 = geo.world_from_floor(n, d)
    if static:
        cam2world = world_from_cam0
        cam_height = geo.camera_height(n, d)
    else:
        cam2world = world_from_cam0[None] @ cam0_from_cam
        cam_height = float(cam2world[0, 2, 3])
    log.info("floor: %d of %d contacts within %.0f cm (rms %.1f cm), camera height %.3f m",
             floor["n_inliers"], floor["n_points"], 100 * geo.FLOOR_INLIER_M, 100 * floor["rms"], cam_height)

    # --- gravity cross-check -------------------------------------------------------------
    vp_check = None
    if vp_frame is not None:
        vp_check = geo.angle_deg(n, vp_frame)
        if vp_check > VP_CHECK_WARN_DEG:
            log.warning("the floor normal is %.1f deg from the vertical vanishing direction "
                        "(more than %.0f): check the floor fit", vp_check, VP_CHECK_WARN_DEG)
        else:
            log.info("floor normal vs vertical vanishing direction: %.1f deg", vp_check)
    body_deg = geo.angle_deg(n, body_frame) if body_frame is not None else None

    record = {
        "K": K.tolist(),
        "width": W,
        "height": H,
        "static": bool(static),
        "cam2world": cam2world.tolist(),
        "floor": {
            "normal_cam": n.tolist(),
            "d_cam": float(d),
            "n_points": floor["n_points"],
            "n_inliers": floor["n_inliers"],
            "rms_m": floor["rms"],
            "normal_from": floor["normal_from"],
            "degenerate": floor["degenerate"],
            "spread_m": floor["spread"],
            "inlier_threshold_m": geo.FLOOR_INLIER_M,
            "frame": "camera" if static else "camera_0",
        },
        "camera_height": cam_height,
        "gravity": {
            "up_cam": n.tolist(),
            "vp_check_deg": vp_check,
            "vertical_vp_cam": None if vp_frame is None else vp_frame.tolist(),
            "body_up_cam": None if body_frame is None else body_frame.tolist(),
            "body_up_deg": body_deg,
            "up_hint_from": up_from if floor["normal_from"] == "up_hint" else None,
        },
        "method": {"intrinsics": intr.get("method"), "motion": "static" if static else "sfm",
                   "floor": "foot_contacts"},
        "motion_stats": {**mstats, **({"sfm": sfm_info} if sfm_info else {})},
        "contacts": {"n": int(len(contacts["frames"])), "n_frames": int(len(np.unique(contacts["frames"]))),
                     "selection": contact_method, "max_speed_mps": geo.CONTACT_MAX_SPEED,
                     "heights_m": CONTACT_HEIGHTS},
        "meta": {"producer": PRODUCER, "version": __version__, "units": "m",
                 "frame": "cam2world: camera (OpenCV: x right, y down, z forward) -> world (z up, floor z = 0)",
                 "n_frames": T},
    }
    write_json(out_json, record)
    extra = "static camera" if static else "moving camera (SfM)"
    if floor["normal_from"] == "up_hint":
        extra += f"; up hint: {up_from}"
    plot_floor(plot_png, contacts, floor, cam2world if static else cam2world[0],
               None if static else cam2world, title_extra=extra)
    return record


# ----------------------------------------------------------------------------------------
# The floor plot
# ----------------------------------------------------------------------------------------

def plot_floor(path, contacts: dict, floor: dict, cam2world0: np.ndarray, trajectory=None,
               title_extra: str = "") -> None:
    """Top view of the contacts in floor coordinates (inliers / outliers), a side view
    (camera, floor, contacts) and the residual histogram."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    M = np.asarray(cam2world0)
    X = np.asarray(contacts["points"]).reshape(-1, 3)
    Xw = X @ M[:3, :3].T + M[:3, 3]
    inl = np.asarray(floor["inliers"], bool)
    res = np.asarray(floor["residuals"], dtype=np.float64)
    h = float(M[2, 3])
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.8))
    a = ax[0]
    a.scatter(Xw[inl, 0], Xw[inl, 1], s=10, c="tab:green", label=f"inliers ({inl.sum()})")
    a.scatter(Xw[~inl, 0], Xw[~inl, 1], s=14, c="tab:red", marker="x", label=f"outliers ({(~inl).sum()})")
    tr = None if trajectory is None else np.asarray(trajectory)[:, :3, 3]
    fwd = M[:3, :3] @ np.array([0.0, 0.0, 1.0])  # the optical axis in the world
    if tr is not None:
        a.plot(tr[:, 0], tr[:, 1], "-", c="tab:blue", lw=1, label="camera path")
    a.plot([0], [0], "^", c="tab:blue", ms=10, label="camera (foot)")
    L = max(0.5, 0.15 * float(np.ptp(Xw[:, 1]) if len(Xw) else 1.0))
    a.arrow(0, 0, L * fwd[0], L * fwd[1], head_width=0.05 * L, color="tab:blue")
    a.set_xlabel("world x (m)")
    a.set_ylabel("world y (m, camera forward)")
    a.set_title("foot contacts on the floor (top view)")
    a.axis("equal")
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="best")
    b = ax[1]
    b.axhline(0, c="k", lw=1.5, label="floor z = 0")
    b.scatter(Xw[inl, 1], Xw[inl, 2], s=10, c="tab:green")
    b.scatter(Xw[~inl, 1], Xw[~inl, 2], s=14, c="tab:red", marker="x")
    b.plot([0], [h], "s", c="tab:blue", ms=9, label=f"camera ({h:.2f} m)")
    b.arrow(0, h, 0.6 * fwd[1], 0.6 * fwd[2], head_width=0.05, color="tab:blue")
    if tr is not None:
        b.plot(tr[:, 1], tr[:, 2], "-", c="tab:blue", lw=1)
    b.set_xlabel("world y (m, forward)")
    b.set_ylabel("height z (m)")
    b.set_title("side view")
    b.axis("equal")
    b.grid(alpha=0.3)
    b.legend(fontsize=8, loc="best")
    c = ax[2]
    r = res[np.isfinite(res)] * 100
    if len(r):
        lim = max(3 * 100 * geo.FLOOR_INLIER_M, float(np.percentile(np.abs(r), 98)))
        c.hist(np.clip(r, -lim, lim), bins=40, range=(-lim, lim), color="tab:gray")
    for s in (-1, 1):
        c.axvline(s * 100 * geo.FLOOR_INLIER_M, c="tab:red", ls="--", lw=1)
    c.set_xlabel("signed distance to the plane (cm)")
    c.set_ylabel("contacts")
    c.set_title(f"residuals (inlier band +-{100 * geo.FLOOR_INLIER_M:.0f} cm)")
    fig.suptitle(f"floor fit: camera height {h:.3f} m, rms {100 * floor['rms']:.1f} cm, "
                 f"{floor['n_inliers']}/{floor['n_points']} inliers, normal from {floor['normal_from']}"
                 + (f" ({floor['degenerate']})" if floor.get("degenerate") else "")
                 + (f"; {title_extra}" if title_extra else ""))
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
