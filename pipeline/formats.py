"""The ONE reader of each small record that several stages share.

``frames/video.json`` (written by :mod:`stages.frames`), read by segment, intrinsics, calibrate,
hmr and raw_motion through :func:`read_video_json`::

    fps                   float   rate of the extracted frames
    n_frames              int     frames 000000.jpg .. written next to it
    width, height         int     size of the extracted frames (pixels)
    source                str     the input video file or image folder
    source_fps            float   rate of the source (null: unknown)
    frame_times           list    time of each extracted frame in the source (seconds)
    source_frame_indices  list    index of each extracted frame in the source
    kind                  str     "video" or "images"
    source_width/height   int     size of the source frames (intrinsics given in source pixels
                                  are scaled from it)
    meta                  dict    producer, version, ...
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from scenemi.errors import InputError

#: Every key of video.json.
VIDEO_JSON_KEYS = ("fps", "n_frames", "width", "height", "source", "source_fps", "frame_times",
                   "source_frame_indices", "kind", "source_width", "source_height", "meta")


def _positive_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def read_json_record(path: str | os.PathLike, made_by: str) -> dict:
    """A small JSON record (an object) that stage ``made_by`` writes; InputError naming the file
    when it is missing, unreadable or not an object."""
    path = Path(path)
    try:
        rec = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, f"no such file (run the {made_by} stage first)") from None
    except (OSError, ValueError) as e:
        raise InputError(path, f"not a readable {path.name} ({e})") from None
    if not isinstance(rec, dict):
        raise InputError(path, f"not a {path.name} record (expected a JSON object)")
    return rec


def read_video_json(path: str | os.PathLike) -> dict:
    """``frames/video.json`` as a dict, checked: ``n_frames``, ``width``, ``height`` positive
    integers, ``fps`` a positive number, ``frame_times`` (when present) one per frame; older or
    hand-written records get ``source_width/height`` = the frame size and ``frame_times`` =
    ``i / fps``."""
    path = Path(path)
    rec = read_json_record(path, "frames")
    for k in ("n_frames", "width", "height"):
        if not _positive_int(rec.get(k)):
            raise InputError(path, f"'{k}' missing or not a positive integer")
    fps = rec.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not math.isfinite(fps) or fps <= 0:
        raise InputError(path, f"'fps' missing or not a positive number (got {fps!r})")
    n = rec["n_frames"]
    times = rec.get("frame_times")
    if times is None:
        rec["frame_times"] = [i / fps for i in range(n)]
    elif not isinstance(times, list) or len(times) != n:
        raise InputError(path, f"'frame_times' must list one time per frame ({n}), got "
                               f"{len(times) if isinstance(times, list) else type(times).__name__}")
    for k, d in (("source_width", "width"), ("source_height", "height")):
        if not rec.get(k):
            rec[k] = rec[d]
        elif not _positive_int(rec[k]):
            raise InputError(path, f"'{k}' is not a positive integer (got {rec[k]!r})")
    return rec


def read_rule_seconds(path) -> float | None:
    """Wall seconds (``s``, the first run) of a Snakemake ``benchmark:`` file
    (``<results>/benchmarks/<stage>/<video>.tsv``); None when it is missing or unreadable."""
    import csv

    try:
        with open(path) as f:
            return float(next(csv.DictReader(f, delimiter="\t"))["s"])
    except (OSError, StopIteration, KeyError, ValueError):
        return None


def read_camera_json(path: str | os.PathLike) -> dict:
    """``camera/camera.json`` (written by :mod:`stages.calibrate`) as a dict, checked: ``K`` a 3x3,
    ``width``/``height`` positive integers, ``cam2world`` one 4x4 or one per frame with orthonormal
    rotations. Adds ``K_array`` (3, 3) and ``cam2world_array`` ((4, 4) or (T, 4, 4)) as numpy."""
    import numpy as np

    path = Path(path)
    rec = read_json_record(path, "calibrate")
    for k in ("width", "height"):
        if not _positive_int(rec.get(k)):
            raise InputError(path, f"'{k}' missing or not a positive integer")
    try:
        K = np.asarray(rec["K"], dtype=np.float64)
        M = np.asarray(rec["cam2world"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(path, f"'K' and 'cam2world' must be numeric matrices ({e})") from None
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"'K' must be a 3x3 intrinsic matrix with positive focal lengths, got {K.tolist()}")
    if M.shape[-2:] != (4, 4) or M.ndim not in (2, 3) or not np.isfinite(M).all():
        raise InputError(path, f"'cam2world' must be one 4x4 or a list of them, got shape {M.shape}")
    R = M[..., :3, :3]
    if np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max() > 1e-4:
        raise InputError(path, "cam2world rotations are not orthonormal")
    rec["K_array"], rec["cam2world_array"] = K, M
    return rec
