"""Reading the stage's inputs: JSON records, the extracted frames and the person masks."""
from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from pipeline.paths import frame_name
from scenemi.errors import InputError

from .. import geometry as geo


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
