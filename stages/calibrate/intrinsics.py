"""Intrinsics (``camera/intrinsics.json``): config, calibration file, vanishing points, FOV prior."""
from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np

from pipeline.config import load_config
from pipeline.formats import read_video_json
from pipeline.logging import get_logger
from scenemi import __version__
from scenemi.errors import InputError
from scenemi.core.io.atomic import atomic_path, write_json

from .. import geometry as geo
from .inputs import _frame_paths, _load_gray, _mask_paths, _read_json, _spread_indices

PRODUCER = "stages.calibrate"

#: Frames (spread over the clip, the median one first) whose line segments calibrate.
VP_N_FRAMES = 3
#: RANSAC runs (seeds) per frame; every successful run must agree.
VP_RANSAC_RUNS = 2
#: At least this many runs must succeed, and their focal lengths must agree within
#: ``VP_MAX_REL_SPREAD`` ((max - min) / median).
VP_MIN_RUNS = 2
VP_MAX_REL_SPREAD = 0.05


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



def _vp_calibrate(frames, masks, width: int, height: int) -> dict:
    """Focal length from vanishing points on a few frames; diagnostics for intrinsics.json.

    First with the segments held to their vanishing point in angle too (``VP_INLIER_DEG``): on
    the rendered clips of static cameras that takes the focal length from 1.7-3.7% off to within
    0.4%. Where its runs do not agree (moving cameras: blur, fewer long lines) the distance test
    alone decides, as before (``inliers`` says which)."""
    segs = []
    for fi, img in frames:
        m = masks.get(fi) if masks else None
        segs.append((fi, geo.detect_segments(img, mask=m)))
    diag = _vp_runs(segs, width, height, geo.VP_INLIER_DEG)
    if not diag["accepted"]:
        first = diag
        diag = _vp_runs(segs, width, height, None)
        diag["angle_test"] = {"runs": first["runs"], "reason": first["reason"]}
    return diag


def _vp_runs(segs, width: int, height: int, inlier_deg: float | None) -> dict:
    runs = []
    ok_runs = []
    for fi, seg in segs:
        for seed in range(VP_RANSAC_RUNS):
            r = geo.estimate_focal_from_vps(seg, width, height, seed=seed, inlier_deg=inlier_deg)
            runs.append({"frame": fi, "seed": seed, "ok": r["ok"], "f": r["f"],
                         "f_hypothesis": r["f_hypothesis"], "f_rel_std": r["f_rel_std"],
                         "n_inliers": r["n_inliers"], "n_segments": r["n_segments"],
                         "reason": r["reason"]})
            if r["ok"]:
                ok_runs.append((fi, r, seg))
    fs = np.array([r["f"] for r in runs if r["ok"]], dtype=np.float64)
    diag = {"frames": [fi for fi, _ in segs], "runs": runs, "f": None, "rel_spread": None,
            "accepted": False, "reason": None, "inliers": "distance" if inlier_deg is None else "distance and angle",
            "constants": {"VP_RANSAC_ITERS": geo.VP_RANSAC_ITERS, "VP_INLIER_PX": geo.VP_INLIER_PX,
                          "VP_INLIER_DEG": inlier_deg,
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
