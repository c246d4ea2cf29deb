"""Stage ``raw_motion``: the pose-estimation motion, moved from the camera into the world and put
on the 30 fps grid.

Inputs: ``hmr/motion_cam.npz`` (camera frame, one pose per extracted frame), ``camera/camera.json``
(``cam2world``: one 4x4 for a static camera or one per frame) and ``frames/video.json`` (the time
of every frame). Outputs: ``hmr/motion_raw.npz`` (world frame: z up, floor z = 0) and
``hmr/motion_raw.bvh``.

Frames of a source slower than 30 fps land on their nearest 30 fps tick; the ticks between them
are marked ``valid = False`` (their pose is a copy of the nearest observed one only so the arrays
stay finite): they are what in-betweening fills, never duplicated observations.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from pipeline.formats import read_video_json
from scenemi.errors import InputError
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import export_bvh

GRID_FPS = 30.0


def load_cam2world(camera_json: str | Path, n_frames: int) -> np.ndarray:
    """(T, 4, 4) camera-to-world transforms from ``camera.json`` (static: one, repeated)."""
    try:
        cam = json.loads(Path(camera_json).read_text())
        M = np.asarray(cam["cam2world"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as e:
        raise InputError(camera_json, f"not a readable camera file ({e})") from None
    if M.shape == (4, 4):
        M = np.broadcast_to(M, (n_frames, 4, 4))
    if M.shape != (n_frames, 4, 4) or not np.isfinite(M).all():
        raise InputError(camera_json, f"cam2world must be one 4x4 or {n_frames} of them, got shape {M.shape}")
    R = M[:, :3, :3]
    if np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() > 1e-4:
        raise InputError(camera_json, "cam2world rotations are not orthonormal")
    return np.array(M)


def to_world(motion: Motion, cam2world: np.ndarray) -> Motion:
    """Apply per-frame rigid transforms (T,4,4) to a camera-frame motion."""
    R, t = cam2world[:, :3, :3], cam2world[:, :3, 3]
    L = motion.local_rotmats.copy()
    L[:, 0] = R @ L[:, 0]
    transl = np.einsum("tij,tj->ti", R, motion.transl) + t
    meta = {**motion.meta, "frame": "world", "up": "z"}
    return Motion(L, transl, motion.skeleton, motion.fps, motion.valid, meta)


def grid_ticks(frame_times, fps: float = GRID_FPS) -> np.ndarray:
    """The grid frame of each extracted frame: the ``fps`` grid starts at the first frame's time."""
    times = np.asarray(frame_times, dtype=np.float64)
    return np.rint((times - times[0]) * fps).astype(int)


def to_grid(motion: Motion, frame_times: np.ndarray, fps: float = GRID_FPS) -> Motion:
    """Put frames taken at ``frame_times`` (s) on the ``fps`` grid starting at the first frame."""
    if len(frame_times) != len(motion):
        raise InputError(None, f"{len(frame_times)} frame times for a motion of {len(motion)} frames")
    ticks = grid_ticks(frame_times, fps)
    if len(ticks) and np.all(np.diff(ticks) == 1) and ticks[0] == 0:
        return Motion(motion.local_rotmats, motion.transl, motion.skeleton, fps, motion.valid,
                      {**motion.meta, "fps": fps})
    if np.any(np.diff(ticks) < 1):
        raise InputError(None, "frame times are not increasing by at least one grid step; "
                               "a source faster than the grid should have been brought down by the frames stage")
    n = int(ticks[-1]) + 1
    # nearest observed frame for every tick, for finite arrays; observed ticks keep their validity
    nearest = np.clip(np.searchsorted(ticks, np.arange(n)), 0, len(ticks) - 1)
    prev = np.clip(nearest - 1, 0, len(ticks) - 1)
    closer_prev = np.abs(ticks[prev] - np.arange(n)) < np.abs(ticks[nearest] - np.arange(n))
    src = np.where(closer_prev, prev, nearest)
    valid = np.zeros(n, bool)
    valid[ticks] = motion.valid
    return Motion(motion.local_rotmats[src], motion.transl[src], motion.skeleton, fps, valid,
                  {**motion.meta, "fps": fps, "source_ticks": ticks.tolist()})


def run(motion_cam: str | Path, camera_json: str | Path, video_json: str | Path, out_npz: str | Path,
        out_bvh: str | Path, cfg: dict | None = None, log: logging.Logger | None = None) -> dict:
    log = log or logging.getLogger("stages.raw_motion")
    video = read_video_json(video_json)
    motion = load_motion(motion_cam)
    if motion.meta.get("frame") != "camera":
        raise InputError(motion_cam, f"expected a camera-frame motion, meta says frame={motion.meta.get('frame')!r}")
    world = to_grid(to_world(motion, load_cam2world(camera_json, len(motion))), video["frame_times"])
    J = world.joints[world.valid]
    summary = {
        "frames": len(world), "valid_frames": int(world.valid.sum()), "fps": world.fps,
        "height_m": round(world.skeleton.height(), 3),
        "lowest_joint_z_median_m": round(float(np.median(J[..., 2].min(-1))), 3) if len(J) else None,
    }
    save_motion(out_npz, world, producer="stages.raw_motion", source=str(motion_cam), camera=str(camera_json))
    export_bvh(out_bvh, world)
    log.info("raw motion in the world: %s", summary)
    return summary
