"""The ``calibrate`` job: camera motion, floor and world -> ``camera/camera.json``."""
from __future__ import annotations

import logging
import os

import cv2
import numpy as np

from pipeline.config import load_config
from pipeline.formats import read_video_json
from pipeline.logging import get_logger
from scenemi import __version__
from scenemi.errors import InputError
from scenemi.io.atomic import write_json

from .. import geometry as geo
from .intrinsics import PRODUCER, read_intrinsics
from .inputs import _frame_paths, _load_gray, _mask_paths
from .motion import decide_static
from .plots import plot_floor
from .sfm import _cam0_from_cam, sfm_metric_scale, sfm_poses
from .world import (CONTACT_HEIGHTS, MIN_CONTACTS, UP_HINT_VP_MAX_DEG, VP_CHECK_WARN_DEG, _lowest_points, body_up_hint,
                    foot_points, read_landmarks)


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
