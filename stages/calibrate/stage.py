"""The ``calibrate`` job: the camera-motion model, the floor and an upright world -> ``camera/camera.json``.

The camera-motion model degrades instead of failing (``camera.json`` ``method.motion`` and
``camera_motion.reason`` say which and why; the log says what failed and what took its place):

1. ``static``: the background does not move (:func:`.motion.decide_static`) or the config says so;
2. ``sfm``: a moving camera whose structure from motion registers most frames, finds the floor
   in its cloud and gets a metric scale from the person that agrees over the frames, with a
   camera path free of jumps and a person's world speed that agrees with their legs' own;
3. ``rotation``: otherwise the camera's rotation from background tracks (pan, tilt, handheld
   shake), no translation;
4. ``static`` again when not even the rotation can be tracked (too little texture), with a warning.

Then the world: contacts (still feet, else the foot-height minima of each step, else the lowest
foot of every frame), the floor through them, upright (:func:`.world.upright_floor`: up is the
head's side; a normal more than 15 deg from the body's vertical or the image's up, from its
vertical and horizontal lines (:func:`stages.geometry.image_up`), is replaced by it), z up, floor z = 0, origin under the first camera; camera height,
head height and head-above-toes checked and logged. With the ``sfm`` model the cloud goes beside
``camera.json`` as ``sfm_points.npz`` (world frame, metric; ``camera.json``'s ``sfm_points`` names
it, null otherwise): the depth stage checks the objects' depth by it.
"""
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
from scenemi.core.io.atomic import write_json, write_npz
from scenemi.core.metrics import PATH_SMOOTH_S, smooth_path
from scenemi.core.skeleton import JOINT_INDEX

from .. import geometry as geo
from ..geometry import select_contact_points
from .intrinsics import PRODUCER, read_intrinsics
from .inputs import _frame_paths, _load_gray, _mask_paths
from .motion import decide_static, track_rotations
from .plots import plot_camera_motion, plot_floor
from .sfm import (SFM_MIN_REGISTERED_FRAC, SfmRejected, _cam0_from_cam, sfm_floor_plane, sfm_floor_scale,
                  sfm_metric_scale, sfm_poses)
from .world import (CONTACT_HEIGHTS, VP_BODY_MAX_DEG, VP_CHECK_WARN_DEG, body_speed, body_up_hint, choose_contacts, foot_points,
                    read_landmarks, upright_floor, world_checks)

#: The rotation model stands when the tracker measured at least this fraction of the frames.
ROT_MIN_MEASURED_FRAC = 0.5
SFM_POINTS_FILE = "sfm_points.npz"   # beside camera.json: the SfM cloud, world frame (sfm model only)
#: SfM path check: a frame-to-frame camera step faster than
#: ``JUMP_FACTOR * max(body speed p95, 1 m/s) + 1 m/s`` is a jump (a failed reconstruction).
JUMP_FACTOR = 3.0
#: SfM agreement check: when the person or their legs move faster than this (m/s), the
#: person's world speed over their legs' own speed must lie in ``SPEED_RATIO_RANGE``.
SPEED_CHECK_MIN_MPS = 0.7
SPEED_RATIO_RANGE = (0.5, 2.0)


def _apply(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Per-frame transforms M (T, 4, 4) applied to points X (T, K, 3)."""
    return np.einsum("tij,tkj->tki", M[:, :3, :3], X) + M[:, None, :3, 3]


def _rotation_only(R: np.ndarray) -> np.ndarray:
    M = np.repeat(np.eye(4)[None], len(R), 0)
    M[:, :3, :3] = R
    return M


def _smooth_speed(x: np.ndarray, valid: np.ndarray, fps: float) -> float | None:
    """Median speed (m/s) of a path (T, 3) smoothed as :func:`scenemi.core.metrics.smooth_path` does
    (0.5 s); None with too few valid frames for the window."""
    ok = np.asarray(valid, bool) & np.isfinite(x).all(1)
    if ok.sum() < round(PATH_SMOOTH_S * fps) + 2:
        return None
    v = np.linalg.norm(np.diff(smooth_path(x, fps, valid=ok), axis=0), axis=1) * fps
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else None


def check_sfm_path(M: np.ndarray, joints: np.ndarray, valid: np.ndarray, fps: float) -> dict:
    """The SfM camera path against the person (raises SfmRejected): no jump far beyond the
    person's own speed, and the person's world speed agreeing with their legs' speed."""
    up = body_up_hint(_apply(M, joints), valid)
    legs = body_speed(_apply(_rotation_only(M[:, :3, :3]), joints), valid, up, fps)
    world = _smooth_speed(_apply(M, joints)[:, JOINT_INDEX["pelvis"]], valid, fps)
    steps = np.linalg.norm(np.diff(M[:, :3, 3], axis=0), axis=1) * fps
    p95 = legs["p95_mps"] or 0.0
    limit = JUMP_FACTOR * max(p95, 1.0) + 1.0
    info = {"legs_speed_median_mps": legs["median_mps"], "legs_speed_p95_mps": legs["p95_mps"],
            "person_world_speed_mps": world, "camera_step_max_mps": float(steps.max()) if len(steps) else 0.0,
            "camera_step_limit_mps": limit}
    if len(steps) and steps.max() > limit:
        t = int(np.argmax(steps))
        raise SfmRejected(f"the camera path jumps {steps[t] / fps:.2f} m between frames {t} and {t + 1} "
                          f"({steps[t]:.1f} m/s, limit {limit:.1f} m/s from the person's own speed)")
    lm_ = legs["median_mps"]
    if world is not None and lm_ is not None and max(world, lm_) > SPEED_CHECK_MIN_MPS:
        ratio = world / max(lm_, 1e-6)
        info["speed_ratio"] = ratio
        if not SPEED_RATIO_RANGE[0] <= ratio <= SPEED_RATIO_RANGE[1]:
            raise SfmRejected(f"the person moves at {world:.2f} m/s in the reconstructed world but "
                              f"their legs say {lm_:.2f} m/s (ratio {ratio:.2f}, allowed "
                              f"{SPEED_RATIO_RANGE[0]}-{SPEED_RATIO_RANGE[1]})")
    return info


def camera_motion(frame_paths, mask_paths, K, W, H, lm, P, groups, heights, valid, fps,
                  log: logging.Logger, vp_dir=None, vp_frame: int | None = None) -> tuple[np.ndarray, dict]:
    """The moving camera's model: ``sfm`` when it stands, else ``rotation``, else ``static``.

    Returns ``(cam0_from_cam (T, 4, 4), info)``: metric poses of every camera in the first
    camera's frame, and ``{"model", "reason", "rotation", "sfm", "checks", "floor_normal_cam0"}``
    (the SfM cloud's floor normal in the first camera's frame, for the sfm model). ``vp_dir``:
    the image's up direction of frame ``vp_frame`` (camera frame; :func:`stages.geometry.image_up`),
    the sharper vertical to find the floor in the SfM cloud by.
    """
    T = lm["T"]
    J = lm["joints_cam"]
    info: dict = {"model": None, "reason": None, "rotation": None, "sfm": None, "checks": None,
                  "floor_normal_cam0": None}
    R_rot, rstats = track_rotations(frame_paths, mask_paths, K, log)
    info["rotation"] = rstats
    info["_tracked_rot"] = R_rot                     # for the picture, not for camera.json
    rot_ok = rstats["n_measured"] >= ROT_MIN_MEASURED_FRAC * T
    try:
        if rot_ok and rstats["pure_rotation"]:
            raise SfmRejected(f"skipped: the background moves as a pure rotation (median residual of all "
                              f"tracks {rstats['median_residual_all_px']:.2f} px), no parallax to measure a "
                              f"translation from")
        sfm = sfm_poses(frame_paths, mask_paths, K, W, H, log)
        n_reg = int(sfm["registered"].sum())
        info["sfm"] = {"n_images": sfm["n_images"], "n_registered": n_reg, "n_points": int(len(sfm["points"])),
                       "stride": sfm["stride"]}
        if n_reg < SFM_MIN_REGISTERED_FRAC * sfm["n_images"]:
            raise SfmRejected(f"it registered {n_reg} of {sfm['n_images']} frames (need "
                              f"{SFM_MIN_REGISTERED_FRAC:.0%})")
        up_w = body_up_hint(np.einsum("tji,tkj->tki", sfm["R"], J), valid)   # R^T: camera -> SfM world
        if up_w is None:
            raise SfmRejected("no upright body to tell the SfM floor by")
        if vp_dir is not None:  # sharper than the body's vertical, when the two roughly agree
            vp_w = sfm["R"][vp_frame].T @ vp_dir
            vp_w = vp_w * np.sign(vp_w @ up_w)
            if geo.angle_deg(vp_w, up_w) <= VP_BODY_MAX_DEG:
                up_w = vp_w
        try:
            plane = sfm_floor_plane(sfm, up_w)
        except SfmRejected as e:  # no floor in the cloud: the depth of the points at the feet
            log.info("structure from motion: %s; the metric scale from the depth at the feet instead", e)
            plane = None
            info["sfm"]["floor"] = str(e)
            lowest = select_contact_points(P, valid, fps, groups, heights=heights,
                                           up=body_up_hint(J, valid), max_speed=np.inf)
            scale, sinfo = sfm_metric_scale(sfm, lowest, K, W)
        else:
            scale, sinfo = sfm_floor_scale(sfm, P, heights, valid, plane)
        info["sfm"].update(sinfo)
        M = _cam0_from_cam(sfm, scale)
        # the cloud, metric, in the first camera's frame (the depth stage checks objects by it)
        info["_points_cam0"] = scale * (sfm["points"] - sfm["C"][0]) @ sfm["R"][0].T
        info["checks"] = check_sfm_path(M, J, valid, fps)
        if plane is not None:
            info["floor_normal_cam0"] = (sfm["R"][0] @ plane["normal"]).tolist()
        how = {"floor_plane": "the person's floor", "depth_near_feet": "the depth at the person's feet"}
        info.update(model="sfm", reason=f"structure from motion registered {n_reg} of {sfm['n_images']} "
                                        f"frames; metric scale {scale:.4g} m/unit from {how[sinfo['method']]}")
        log.info("camera model: sfm (%s)", info["reason"])
        return M, info
    except (InputError, SfmRejected) as e:
        why = e.problem if isinstance(e, InputError) else str(e)
        info["sfm"] = {**(info["sfm"] or {}), "rejected": why}
    if rot_ok:
        info.update(model="rotation", reason=f"structure from motion not used: {why}")
        log.warning("structure from motion not used (%s): the camera is modelled as rotating only "
                    "(pan, tilt, shake; no translation)", why)
        if rstats["parallax"]:
            info["reason"] += ("; the background shows parallax (the camera also travels), which a rotation "
                               "cannot represent: the world path will be bent and short")
            log.warning("the background shows parallax (median inlier fraction %.2f of the rotation fit): the "
                        "camera also travels, and the rotation-only world path will be bent and short. More "
                        "background texture in view, or fewer people in it, lets structure from motion work",
                        rstats["median_inlier_frac"])
        return _rotation_only(R_rot), info
    info.update(model="static", reason=f"the camera moves, but structure from motion failed ({why}) and "
                                       f"its rotation was tracked on only {rstats['n_measured']} of {T} frames")
    log.warning("%s: taking the camera as static. If the camera does move, pass intrinsics (config "
                "'intrinsics' or a calibration file) for better tracking; if it is in fact static, set "
                "static_camera: true", info["reason"])
    return np.repeat(np.eye(4)[None], T, 0), info


def run(video_json, segment_dir, landmarks_npz, intrinsics_json, out_json, plot_png,
        cfg: dict | None = None, log: logging.Logger | None = None, *, motion_png=None) -> dict:
    """Camera record (``camera/camera.json``), the floor plot (``camera/floor_fit.png``) and,
    with ``motion_png``, the camera-motion plot (``camera/camera_motion.png``).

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

    # --- the image's up direction, median frame (up hint and cross-check) ------------------
    # vertical vanishing directions sharpened by the horizontal lines (stages.geometry.image_up);
    # with none, a static camera starts from the body's vertical
    vp_dir, mid, up_info, up_from_image, img, m = None, None, None, "vertical_vp", None, None
    if frame_paths:
        mid = min((len(frame_paths) - 1) // 2, T - 1)
        img = cv2.imread(os.fspath(frame_paths[mid]), cv2.IMREAD_GRAYSCALE)
        m = _load_gray(mask_paths[mid]) if mask_paths and mask_paths[mid] is not None else None
        if img is not None:
            body0 = body_up_hint(lm["joints_cam"], valid) if static else None
            vp_dir, up_info = geo.image_up(img, K, mask=m, body_up=body0)
            if up_info["source"] == "scene_lines":
                fam = up_info["lines"]["families"]
                log.info("up from %d line segments (%s), %s", up_info["lines"]["n_segments"],
                         ", ".join(f"{f['segments']} {f['kind']}" for f in fam),
                         "from the body's vertical" if up_info["vertical_vp"] is None else
                         "%.2f deg from the best vertical vanishing direction (%d hypotheses)"
                         % (geo.angle_deg(vp_dir, up_info["vertical_vp"]), len(up_info["candidates"])))
                up_from_image = "scene_lines"
            elif up_info["source"] == "vertical_vp":
                log.info("up from the vertical vanishing direction; the horizontal lines do not sharpen it: %s",
                         "; ".join(c["reason"] or "" for c in up_info["candidates"]))
    vertical_vp = None if up_info is None or up_info["vertical_vp"] is None else np.asarray(up_info["vertical_vp"])

    # --- the camera-motion model: cam0_from_cam, metric, every frame ----------------------
    if static:
        cam0_from_cam = np.repeat(np.eye(4)[None], T, 0)
        cm = {"model": "static", "reason": "the config says so" if mstats["decided_by"] == "config"
              else mstats.get("reason") or "the background does not move",
              "rotation": None, "sfm": None, "checks": None, "floor_normal_cam0": None}
    else:
        if len(frame_paths) != T:
            raise InputError(landmarks_npz, f"{T} landmark frames but {len(frame_paths)} frames: "
                                            "the moving-camera path needs one landmark row per frame")
        cam0_from_cam, cm = camera_motion(frame_paths, mask_paths, K, W, H, lm, P, groups, heights, valid, fps, log,
                                          vp_dir=vp_dir, vp_frame=mid)
    model = cm["model"]
    pts_frame = _apply(cam0_from_cam, P)
    joints_frame = _apply(cam0_from_cam, lm["joints_cam"])
    vp_frame = None if vp_dir is None else cam0_from_cam[mid, :3, :3] @ vp_dir
    vertical_frame = None if vertical_vp is None else cam0_from_cam[mid, :3, :3] @ vertical_vp
    body_frame = body_up_hint(joints_frame, valid)

    # --- contacts, an upright floor, the world -------------------------------------------
    contacts, contact_method = choose_contacts(pts_frame, valid, fps, groups, heights, body_frame, times, log)
    scene_up = None if cm.get("floor_normal_cam0") is None else np.asarray(cm["floor_normal_cam0"])
    floor, upright = upright_floor(contacts["points"], body_frame, vp_frame, scene_up, log, vp_from=up_from_image)
    up_from = upright["reference"]
    n, d = floor["normal"], floor["d"]
    if floor["degenerate"]:
        log.info("the contacts do not span an area (%s, spread %s m): floor normal from the %s",
                 floor["degenerate"], np.round(floor["spread"], 3).tolist(), floor["normal_from"])
    world_from_cam0 = geo.world_from_floor(n, d)
    if model == "static":
        cam2world = world_from_cam0
        cam_height = geo.camera_height(n, d)
    else:
        cam2world = world_from_cam0[None] @ cam0_from_cam
        cam_height = float(cam2world[0, 2, 3])
    log.info("floor: %d of %d contacts (%s) within %.0f cm (rms %.1f cm), normal from %s, camera height %.3f m",
             floor["n_inliers"], floor["n_points"], contact_method, 100 * geo.FLOOR_INLIER_M, 100 * floor["rms"],
             floor["normal_from"], cam_height)

    # --- gravity cross-check and the world's sanity ----------------------------------------
    vp_check = None
    if vertical_frame is not None:
        vp_check = min(geo.angle_deg(n, vertical_frame), geo.angle_deg(n, -vertical_frame))
        if vp_check > VP_CHECK_WARN_DEG:
            log.warning("the floor normal is %.1f deg from the vertical vanishing direction (more than %.0f)",
                        vp_check, VP_CHECK_WARN_DEG)
        else:
            log.info("floor normal vs vertical vanishing direction: %.1f deg", vp_check)
    body_deg = geo.angle_deg(n, body_frame) if body_frame is not None else None
    joints_w = joints_frame @ world_from_cam0[:3, :3].T + world_from_cam0[:3, 3]
    checks = world_checks(joints_w, valid, cam_height)
    log.info("checks: camera height %.2f m, head above toes in %.1f%% of the valid frames, head height "
             "(p95) %.2f m, head over the soles %.2f m (median)", cam_height, 100 * checks["head_above_toes_frac"],
             checks["head_height_p95_m"], checks["head_over_sole_median_m"])
    if checks["head_above_toes_frac"] < 0.9:
        log.warning("the head is above the toes in only %.0f%% of the frames: the world may be wrong",
                    100 * checks["head_above_toes_frac"])
    if cam_height <= 0:
        log.warning("the camera is %.2f m below the floor: the floor fit may be wrong", -cam_height)

    record = {
        "K": K.tolist(),
        "width": W,
        "height": H,
        "static": model == "static",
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
            "frame": "camera" if model == "static" else "camera_0",
        },
        "camera_height": cam_height,
        "gravity": {
            "up_cam": n.tolist(),
            "vp_check_deg": vp_check,
            "vertical_vp_cam": None if vertical_frame is None else vertical_frame.tolist(),
            "lines_up_cam": None if up_from_image != "scene_lines" else vp_frame.tolist(),
            "lines": None if up_info is None else up_info["lines"],
            "up_candidates": None if up_info is None else up_info["candidates"],
            "body_up_cam": None if body_frame is None else body_frame.tolist(),
            "body_up_deg": body_deg,
            "up_hint_from": up_from if floor["normal_from"] in ("up_hint", "body", "vertical_vp", "scene_lines") else None,
            "upright": upright,
        },
        "method": {"intrinsics": intr.get("method"), "motion": model, "floor": "foot_contacts"},
        "camera_motion": cm,
        "checks": checks,
        "motion_stats": {**mstats, **({"sfm": cm["sfm"]} if cm["sfm"] else {})},
        "contacts": {"n": int(len(contacts["frames"])), "n_frames": int(len(np.unique(contacts["frames"]))),
                     "selection": contact_method, "max_speed_mps": geo.CONTACT_MAX_SPEED,
                     "heights_m": CONTACT_HEIGHTS},
        "meta": {"producer": PRODUCER, "version": __version__, "units": "m",
                 "frame": "cam2world: camera (OpenCV: x right, y down, z forward) -> world (z up, floor z = 0)",
                 "n_frames": T},
    }
    tracked = cm.pop("_tracked_rot", None)
    points_cam0 = cm.pop("_points_cam0", None)
    record["sfm_points"] = None
    if points_cam0 is not None and len(points_cam0):
        # beside camera.json: the SfM cloud in the world frame, metric
        pts_w = points_cam0 @ world_from_cam0[:3, :3].T + world_from_cam0[:3, 3]
        name = Path(out_json).with_name(SFM_POINTS_FILE)
        write_npz(name, {"frame": "world", "units": "m", "producer": PRODUCER}, points=pts_w.astype(np.float32))
        record["sfm_points"] = SFM_POINTS_FILE
    write_json(out_json, record)
    extra = {"static": "static camera", "sfm": "moving camera (SfM)", "rotation": "rotating camera"}[model]
    shown = None
    if img is not None:     # the frame the up direction came from, with the world over it
        shown = (img, K, cam2world if model == "static" else cam2world[mid])
    plot_floor(plot_png, contacts, floor, cam2world if model == "static" else cam2world[0],
               None if model == "static" else cam2world, title_extra=extra, frame=shown)
    if motion_png is not None:
        legs = body_speed(joints_w, valid, np.array([0.0, 0.0, 1.0]), fps)["per_frame"]
        plot_camera_motion(motion_png, cam2world, joints_w[:, JOINT_INDEX["pelvis"]], valid, fps, model,
                           cm["reason"] or "", legs_speed=legs,
                           tracked_rot=tracked if model == "sfm" else None)
    return record
