"""A tiny ray-cast room for the scene stages' tests: a textured floor, a back wall and boxes,
seen by a known camera, with exact depth and object masks, and a raw motion standing in it.

``room(tmp)`` writes what the stages read (``segment/background.jpg``, ``camera/camera.json``,
``hmr/motion_raw.npz``) and returns the truth (depth, masks, boxes, K, cam2world).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT, FOCAL = 320, 240, 260.0
CAMERA_HEIGHT, PITCH_DEG = 1.5, 15.0
WALL_Y = 5.0
#: (centre x, centre y, width x, depth y, height z, RGB)
BOXES = ((1.0, 3.0, 0.6, 0.5, 0.7, (170, 40, 35)), (-1.3, 3.6, 0.5, 0.5, 1.0, (30, 30, 34)))


def camera(pitch_deg: float = PITCH_DEG, height: float = CAMERA_HEIGHT):
    """K and cam2world of a camera at (0, 0, height) looking along +y, pitched down."""
    p = np.radians(pitch_deg)
    z = np.array([0.0, np.cos(p), -np.sin(p)])
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, :3] = np.stack([x, y, z], 1)
    M[:3, 3] = [0.0, 0.0, height]
    K = np.array([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]])
    return K, M


def raycast(K, M, boxes=BOXES, width=WIDTH, height=HEIGHT, seed=0, patch=None, textured=False):
    """(image RGB uint8, depth (camera z), label map: -1 nothing, 0 floor, 1 wall, 2+k box k).
    ``patch``: (x0, y0, x1, y1) a dark, mottled stretch of the floor (still label 0);
    ``textured``: the boxes' faces get a pattern (a moving camera's tests compare pixels)."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays_c = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    d = rays_c @ M[:3, :3].T
    C = M[:3, 3]
    t_best = np.full(u.shape, np.inf)
    label = np.full(u.shape, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -C[2] / d[..., 2]
        ok = (t > 0) & np.isfinite(t)
        t_best[ok], label[ok] = t[ok], 0
        t = (WALL_Y - C[1]) / d[..., 1]
        ok = (t > 0) & (t < t_best) & np.isfinite(t) & (C[2] + t * d[..., 2] >= 0)
        t_best[ok], label[ok] = t[ok], 1
        for k, (bx, by, sx, sy, sz, _) in enumerate(boxes):
            lo = np.array([bx - sx / 2, by - sy / 2, 0.0])
            hi = np.array([bx + sx / 2, by + sy / 2, sz])
            t0 = (lo - C) / d
            t1 = (hi - C) / d
            tn = np.minimum(t0, t1).max(-1)
            tf = np.maximum(t0, t1).min(-1)
            hit = (tn <= tf) & (tn > 0) & (tn < t_best)
            t_best[hit], label[hit] = tn[hit], 2 + k
    P = C + t_best[..., None] * d
    img = np.zeros((height, width, 3), np.float64)
    fl = label == 0
    # wood: warm, lit unevenly (brighter in the middle), with grain
    shade = 0.75 + 0.25 * np.exp(-((P[..., 0]) ** 2) / 4.0)
    grain = 0.06 * np.sin(9.0 * P[..., 0] + 2.0 * np.sin(3 * P[..., 1]))
    img[fl] = (np.array([150, 105, 70]) * (shade + grain)[..., None])[fl]
    if patch is not None:
        x0, y0, x1, y1 = patch
        pm = fl & (P[..., 0] >= x0) & (P[..., 0] <= x1) & (P[..., 1] >= y0) & (P[..., 1] <= y1)
        mottle = 0.5 + 0.25 * np.sin(23.0 * P[..., 0]) * np.sin(19.0 * P[..., 1] + 1.0)
        img[pm] = (np.array([60, 60, 70]) * mottle[..., None])[pm]
    wl = label == 1
    img[wl] = np.array([222, 222, 218]) * (0.92 + 0.05 * np.sin(P[..., 0]))[wl][:, None]
    for k, b in enumerate(boxes):
        m = label == 2 + k
        pattern = 1.0 if not textured else (0.8 + 0.2 * np.sin(17.0 * (P[..., 0] + P[..., 1]))
                                            * np.sin(21.0 * P[..., 2]))[m][:, None]
        img[m] = np.array(b[5], np.float64) * pattern
    img += rng.normal(0, 2.0, img.shape)
    depth = np.where(np.isfinite(t_best), t_best, np.nan)   # rays_c has z = 1: t is camera z
    return np.clip(img, 0, 255).astype(np.uint8), depth, label


def motion_standing(n: int = 60, at=(0.0, 2.3)):
    """A raw motion standing still at ``at`` (world), feet on the floor."""
    from scenemi.core.motion import Motion
    from scenemi.core.skeleton import NUM_JOINTS, Skeleton

    sk = Skeleton.default()
    L = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
    rest = sk.rest_joints()
    # the rest pose is y up: turn it to z up (x, y, z) -> (x, -z, y)
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    L[:, 0] = R
    lowest = (rest @ R.T)[:, 2].min()
    transl = np.tile([at[0], at[1], -lowest + 0.05], (n, 1))
    return Motion(L, transl, sk, 30.0, np.ones(n, bool), {"frame": "world"})


def room(tmp: Path, boxes=BOXES, motion_at=(0.0, 2.3)) -> dict:
    """Write segment/background.jpg, camera/camera.json and hmr/motion_raw.npz under ``tmp``."""
    from scenemi.core.motion import save_motion

    K, M = camera()
    img, depth, label = raycast(K, M, boxes)
    (tmp / "segment").mkdir(parents=True, exist_ok=True)
    (tmp / "camera").mkdir(exist_ok=True)
    (tmp / "hmr").mkdir(exist_ok=True)
    cv2.imwrite(str(tmp / "segment" / "background.jpg"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 95])
    (tmp / "camera" / "camera.json").write_text(json.dumps(
        {"K": K.tolist(), "width": WIDTH, "height": HEIGHT, "static": True, "cam2world": M.tolist(),
         "camera_height": CAMERA_HEIGHT}))
    motion = motion_standing(at=motion_at)
    save_motion(tmp / "hmr" / "motion_raw.npz", motion)
    return {"K": K, "cam2world": M, "image": img, "depth": depth, "label": label, "boxes": boxes,
            "motion": motion, "segment": tmp / "segment", "camera_json": tmp / "camera" / "camera.json",
            "motion_npz": tmp / "hmr" / "motion_raw.npz"}


def moving_room(tmp: Path, boxes=BOXES, patch=(-0.2, 2.6, 0.6, 4.2), n_frames: int = 46, slide_m: float = 1.2,
                motion_at=(0.0, 2.3)) -> dict:
    """:func:`room` seen by a camera that slides ``slide_m`` sideways (+x) over ``n_frames``:
    ``frames/NNNNNN.jpg``, a camera.json with one cam2world per frame (``static`` false), textured
    boxes and a dark floor ``patch`` that a region test alone takes for an object."""
    from scenemi.core.motion import save_motion

    K, M0 = camera()
    cams = np.repeat(M0[None], n_frames, 0)
    cams[:, 0, 3] = np.linspace(0.0, slide_m, n_frames)
    for d in ("segment", "camera", "hmr", "frames"):
        (tmp / d).mkdir(parents=True, exist_ok=True)
    img0 = None
    for t in range(n_frames):
        img, _, _ = raycast(K, cams[t], boxes, seed=t, patch=patch, textured=True)
        cv2.imwrite(str(tmp / "frames" / f"{t:06d}.jpg"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        img0 = img if img0 is None else img0
    cv2.imwrite(str(tmp / "segment" / "background.jpg"), cv2.cvtColor(img0, cv2.COLOR_RGB2BGR))
    (tmp / "camera" / "camera.json").write_text(json.dumps(
        {"K": K.tolist(), "width": WIDTH, "height": HEIGHT, "static": False, "cam2world": cams.tolist(),
         "camera_height": CAMERA_HEIGHT}))
    motion = motion_standing(n=n_frames, at=motion_at)
    save_motion(tmp / "hmr" / "motion_raw.npz", motion)
    return {"K": K, "cams": cams, "boxes": boxes, "patch": patch, "segment": tmp / "segment",
            "camera_json": tmp / "camera" / "camera.json", "motion_npz": tmp / "hmr" / "motion_raw.npz",
            "frames": tmp / "frames"}
