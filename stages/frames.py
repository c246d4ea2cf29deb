"""Stage ``frames``: a video file or an image folder -> numbered JPEG frames + ``video.json``.

Output folder (published atomically, see below)::

    out_dir/000000.jpg, 000001.jpg, ...   the frames, in time order
    out_dir/video.json                   the record (see pipeline.formats)
    out_dir/preview.jpg                  a 4x2 contact sheet of evenly spaced frames with their times

Frame-rate rule (docs/workflow.md, "frames"), with ``target = cfg["fps"]`` (30 by default) and a
tolerance of 1% (``RATE_TOLERANCE``):

- ``downsample``: the source is faster than the target (60, 59.94, 120 fps...). For each output
  time ``t0 + k / target`` within the clip, the nearest source frame (by its timestamp) is
  written: never blended, never written twice. ``fps`` = target.
- ``keep``: the source is at the target rate within 1% (29.97 for 30). Every frame is kept;
  ``fps`` = the target (nominal) and ``frame_times`` hold the true source times.
- ``slower``: the source is slower than the target (10, 24 fps...). Every frame is kept with its
  own timestamp, ``fps`` = the source rate. Frames are never duplicated to fake the target
  rate; later stages put the motion on the target grid (in-betweening fills the gaps).

``frame_times`` are seconds in the source timeline (a video's first frame is at 0; PROX names
give their own clock), ``source_frame_indices`` the index of each written frame in the source.

Video sources are read with ``cv2.VideoCapture``; the source rate comes from ``CAP_PROP_FPS``
(checked against the frame timestamps, ``CAP_PROP_POS_MSEC``, which are used instead when it
is missing or more than 25% off; 30 with a warning when neither is usable; see
:func:`estimate_fps`). Each frame's time is its
timestamp when the stream gives increasing ones, else index / rate.

Image folders (``.jpg/.jpeg/.png`` directly inside, or a PROX recording ``<rec>/Color/``):
natural sort order; times from PROX names (``s001_frame_00001__00.00.00.029`` = hh.mm.ss.mmm)
when every name has one (source rate: :func:`estimate_fps` of those times, so millisecond
rounding and dropped frames do not change the rule), else ``i / cfg["image_fps"]``; every
image must have the same size.

Atomicity: everything is written into a hidden temporary sibling folder which is renamed onto
``out_dir`` at the end (an old ``out_dir`` is replaced only then). A failing or interrupted run
leaves nothing under the final name (an existing old result stays untouched; an empty
``out_dir`` pre-created by the workflow engine is removed).

Errors are :class:`~scenemi.errors.InputError` naming the file: missing or unreadable source,
not a video (corrupt container), zero decodable frames, images of different sizes.
"""
from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from pipeline.config import load_config
from pipeline.logging import get_logger, progress
from pipeline.paths import IMAGE_EXTENSIONS, frame_name
from scenemi import __version__
from scenemi.errors import InputError
from scenemi.core.io.atomic import discard_dir, publish_dir, temp_dir_for, write_json

PRODUCER = "stages.frames"
#: Relative tolerance within which a source counts as "at the target rate".
RATE_TOLERANCE = 0.01
#: Grid of the preview sheet (columns, rows) and the width of one tile in pixels.
PREVIEW_GRID = (4, 2)
PREVIEW_TILE_WIDTH = 320

_PROX_TIME = re.compile(r"__(\d+)\.(\d+)\.(\d+)\.(\d+)$")  # ..._frame_00001__00.00.00.029


@dataclass
class _Item:
    index: int        # index in the source
    time: float       # seconds in the source timeline
    image: np.ndarray  # BGR uint8


# ----------------------------------------------------------------------------------------
# Frame-rate rule
# ----------------------------------------------------------------------------------------

def rate_rule(source_fps: float, target_fps: float) -> tuple[str, float]:
    """``(rule, output fps)`` for a source rate: ``downsample``, ``keep`` or ``slower``."""
    if source_fps > target_fps * (1 + RATE_TOLERANCE):
        return "downsample", float(target_fps)
    if source_fps >= target_fps * (1 - RATE_TOLERANCE):
        return "keep", float(target_fps)
    return "slower", float(source_fps)


def _select(items: Iterable[_Item], rule: str, target_fps: float) -> Iterator[_Item]:
    """Stream the frames to write. ``downsample``: for each output time ``t0 + k/target`` up
    to the last frame's time, the source frame nearest to it (ties: the earlier), each source
    frame at most once. Other rules: every frame. Holds at most two frames in memory."""
    if rule != "downsample":
        yield from items
        return
    step = 1.0 / target_fps
    eps = 1e-9
    prev: _Item | None = None
    t0: float | None = None
    k = 0
    last = -1  # source index of the last written frame
    for cur in items:
        if t0 is None:
            t0 = cur.time
        while cur.time >= t0 + k * step - eps:
            slot = t0 + k * step
            if prev is not None and slot - prev.time <= cur.time - slot + eps:
                best = prev
            else:
                best = cur
            if best.index > last:
                last = best.index
                yield best
            k += 1
        prev = cur


def select_indices(times: list[float], source_fps: float, target_fps: float) -> list[int]:
    """The source indices :func:`run` writes for frames at ``times`` (pure, for tests/tools)."""
    rule, _ = rate_rule(source_fps, target_fps)
    items = (_Item(i, float(t), None) for i, t in enumerate(times))  # type: ignore[arg-type]
    return [it.index for it in _select(items, rule, target_fps)]


# ----------------------------------------------------------------------------------------
# Sources
# ----------------------------------------------------------------------------------------

@dataclass
class _Source:
    kind: str                 # "video" | "images"
    path: Path                # what was read (for a PROX recording: its Color/ folder)
    fps: float                # source frame rate
    time_source: str          # "pts" | "index" | "mixed" | "names" | "image_fps"
    count_hint: int | None    # number of source frames if known (progress total)
    items: Callable[[], Iterator[_Item]]
    close: Callable[[], None]
    stats: dict


def _natural_key(name: str):
    return tuple(int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name))


def _prox_time(stem: str) -> float | None:
    m = _PROX_TIME.search(stem)
    if not m:
        return None
    h, mi, s, frac = m.groups()
    return int(h) * 3600 + int(mi) * 60 + int(s) + int(frac) / 10 ** len(frac)


def _list_images(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir()
                   if p.is_file() and not p.name.startswith(".")
                   and p.suffix.lower().lstrip(".") in IMAGE_EXTENSIONS),
                  key=lambda p: _natural_key(p.name))


def _open_images(folder: Path, cfg: dict, log: logging.Logger) -> _Source:
    files = _list_images(folder)
    if not files and (folder / "Color").is_dir():  # a PROX recording folder given as <rec>/
        folder = folder / "Color"
        files = _list_images(folder)
    if not files:
        raise InputError(folder, "holds no images (." + ", .".join(IMAGE_EXTENSIONS) + ")")

    image_fps = float(cfg["image_fps"])
    named = [_prox_time(p.stem) for p in files]
    times: list[float]
    if all(t is not None for t in named):
        times = [float(t) for t in named]  # type: ignore[arg-type]
        diffs = np.diff(times)
        named_fps = estimate_fps(times) if len(times) > 1 and np.all(diffs > 0) else None
        if named_fps is not None:
            fps, time_source = named_fps, "names"
        elif len(times) == 1:
            fps, time_source = image_fps, "names"
        else:
            log.warning("%s: timestamps in the file names do not increase in name order; "
                        "using %g fps instead", folder, image_fps)
            times, fps, time_source = [i / image_fps for i in range(len(files))], image_fps, "image_fps"
    else:
        times, fps, time_source = [i / image_fps for i in range(len(files))], image_fps, "image_fps"

    stats: dict = {}

    def items() -> Iterator[_Item]:
        first: tuple[Path, int, int] | None = None
        for i, (p, t) in enumerate(zip(files, times)):
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(p, "cannot be read as an image (corrupt or not an image)")
            h, w = img.shape[:2]
            if first is None:
                first = (p, w, h)
                stats["size"] = (w, h)
            elif (w, h) != first[1:]:
                raise InputError(p, f"image is {w}x{h} but {first[0].name} is {first[1]}x{first[2]}: "
                                    "all images of a folder must have the same size")
            yield _Item(i, t, img)

    return _Source("images", folder, fps, time_source, len(files), items, lambda: None, stats)


def estimate_fps(times) -> float | None:
    """Frame rate from timestamps: 1 / the mean spacing of the regular intervals (those within
    0.5-1.5x the median), robust to dropped frames and to millisecond rounding of the times."""
    d = np.diff(np.asarray(times, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    if len(d) == 0:
        return None
    med = float(np.median(d))
    regular = d[(d > 0.5 * med) & (d < 1.5 * med)]
    fps = 1.0 / float(regular.mean())
    return fps if _valid_fps(fps) else None


def _valid_fps(fps: float) -> bool:
    return math.isfinite(fps) and 0 < fps <= 1000


def _probe_fps(path: Path, n: int = 32) -> float | None:
    """Frame rate from the timestamps of the first ``n`` frames (:func:`estimate_fps`)."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        ts = []
        for _ in range(n):
            if not cap.grab():
                break
            ts.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)
    finally:
        cap.release()
    return estimate_fps(ts)


def _open_video(path: Path, log: logging.Logger) -> _Source:
    if not os.access(path, os.R_OK):
        raise InputError(path, "cannot be read (permission denied)")
    if path.stat().st_size == 0:
        raise InputError(path, "is empty (0 bytes)")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise InputError(path, "cannot be opened as a video (unreadable file or corrupt container)")

    declared = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    probed = _probe_fps(path)
    if _valid_fps(declared) and (probed is None or abs(probed - declared) <= 0.25 * declared):
        fps = declared
    elif probed is not None:
        log.warning("%s: the container declares %g fps but the frame timestamps say %.3f fps; using the latter",
                    path, declared, probed)
        fps = probed
    else:
        log.warning("%s: no usable frame rate in the container or the timestamps; assuming 30 fps", path)
        fps = 30.0
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    stats: dict = {"pts": 0, "index": 0}

    def items() -> Iterator[_Item]:
        prev_t: float | None = None
        size = None
        i = 0
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            pos = cap.get(cv2.CAP_PROP_POS_MSEC)
            t = pos / 1000.0 if math.isfinite(pos) and pos >= 0 else None
            if t is None or (prev_t is not None and t <= prev_t):
                t = 0.0 if prev_t is None else prev_t + 1.0 / fps
                stats["index"] += 1
            else:
                stats["pts"] += 1
            if frame.ndim == 2:
                frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
            h, w = frame.shape[:2]
            if size is None:
                size = (w, h)
                stats["size"] = size
            elif (w, h) != size:
                raise InputError(path, f"frame {i} is {w}x{h} but the first frame is {size[0]}x{size[1]}: "
                                       "videos whose size changes are not supported")
            prev_t = t
            yield _Item(i, t, frame)
            i += 1

    return _Source("video", path, fps, "pts", count or None, items, cap.release, stats)


def _open(source: Path, cfg: dict, log: logging.Logger) -> _Source:
    if not source.exists():
        raise InputError(source, "no such file or folder")
    if source.is_dir():
        return _open_images(source, cfg, log)
    return _open_video(source, log)


# ----------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------

def _target_size(w: int, h: int, resize_max: int | None) -> tuple[int, int]:
    if not resize_max or max(w, h) <= resize_max:
        return w, h
    s = resize_max / max(w, h)
    return max(1, round(w * s)), max(1, round(h * s))


def _imwrite(path: Path, img: np.ndarray, quality: int) -> None:
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)]):
        raise OSError(f"{path}: could not write the image")


def _label(img: np.ndarray, text: str) -> None:
    scale = max(0.45, img.shape[1] / 500)
    th = max(1, round(scale * 2))
    org = (8, 8 + round(22 * scale))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), th + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), th, cv2.LINE_AA)


def _preview(folder: Path, times: list[float], width: int, height: int, quality: int) -> None:
    """A 4x2 sheet of evenly spaced frames, each labelled with its index and time."""
    cols, rows = PREVIEW_GRID
    n = len(times)
    tw = PREVIEW_TILE_WIDTH
    th = max(1, round(tw * height / width))
    sheet = np.zeros((rows * th, cols * tw, 3), np.uint8)
    picks = sorted(set(np.linspace(0, n - 1, min(n, cols * rows)).round().astype(int).tolist()))
    for slot, k in enumerate(picks):
        img = cv2.imread(str(folder / frame_name(k)), cv2.IMREAD_COLOR)
        if img is None:
            continue
        tile = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA if img.shape[1] > tw else cv2.INTER_LINEAR)
        _label(tile, f"#{k}  {times[k]:.2f} s")
        r, c = divmod(slot, cols)
        sheet[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = tile
    _imwrite(folder / "preview.jpg", sheet, quality)


def run(source: str | os.PathLike, out_dir: str | os.PathLike, cfg: dict | None = None,
        log: logging.Logger | None = None) -> dict:
    """Extract the frames of ``source`` (video file or image folder) into ``out_dir``.

    ``cfg``: the workflow config or any part of it (``fps``, ``max_frames``, ``image_fps``,
    ``jpeg_quality``, ``resize_max``; defaults for the rest). Returns the ``video.json``
    record (also written to ``out_dir/video.json``).
    """
    cfg = load_config({k: v for k, v in (cfg or {}).items()}, require_videos=False)
    log = log or get_logger(PRODUCER)
    source, out_dir = Path(source), Path(out_dir)
    target = float(cfg["fps"])
    max_frames = cfg["max_frames"]
    quality = cfg["jpeg_quality"]

    src = _open(source, cfg, log)
    rule, fps_out = rate_rule(src.fps, target)
    log.info("%s: %s, %.3f fps -> rule '%s' (target %g fps), output %g fps", source, src.kind, src.fps,
             rule, target, fps_out)

    try:
        tmp = temp_dir_for(out_dir)
    except BaseException:
        src.close()
        raise
    times: list[float] = []
    indices: list[int] = []
    n_read = 0
    size = out_size = None
    try:
        bar = progress(total=src.count_hint, desc=f"frames {source.name}", logger=log, unit="frame")
        try:
            def counted() -> Iterator[_Item]:
                nonlocal n_read
                for it in src.items():
                    n_read += 1
                    bar.update(1)
                    yield it

            for it in _select(counted(), rule, target):
                if size is None:
                    size = (it.image.shape[1], it.image.shape[0])
                    out_size = _target_size(*size, cfg["resize_max"])
                img = it.image
                if out_size != size:
                    img = cv2.resize(img, out_size, interpolation=cv2.INTER_AREA)
                _imwrite(tmp / frame_name(len(times)), img, quality)
                times.append(round(it.time, 6))
                indices.append(it.index)
                if max_frames is not None and len(times) >= max_frames:
                    break
        finally:
            bar.close()
            src.close()

        if not times:
            raise InputError(src.path, "contains no decodable frames" if src.kind == "video" else "no frames")
        if src.kind == "video":
            time_source = ("pts" if src.stats["index"] == 0 else
                           "index" if src.stats["pts"] == 0 else "mixed")
            if (src.count_hint and max_frames is None and n_read < 0.9 * src.count_hint):
                log.warning("%s: decoded %d of the %d frames the container announces (truncated file?)",
                            source, n_read, src.count_hint)
        else:
            time_source = src.time_source
        assert size is not None and out_size is not None
        record = {
            "fps": fps_out,
            "n_frames": len(times),
            "width": out_size[0],
            "height": out_size[1],
            "source": os.fspath(src.path),
            "source_fps": round(src.fps, 6),
            "frame_times": times,
            "source_frame_indices": indices,
            "kind": src.kind,
            "source_width": size[0],
            "source_height": size[1],
            "meta": {
                "producer": PRODUCER,
                "version": __version__,
                "units": "seconds",
                "rate_rule": rule,
                "target_fps": target,
                "time_source": time_source,
                "source_frames_read": n_read,
                "max_frames": max_frames,
                "resize_max": cfg["resize_max"],
                "jpeg_quality": quality,
                "frame_pattern": "%06d.jpg",
            },
        }
        write_json(tmp / "video.json", record)
        _preview(tmp, times, out_size[0], out_size[1], quality)
        publish_dir(tmp, out_dir)
    except BaseException:
        discard_dir(tmp, out_dir)
        raise
    log.info("%s: wrote %d frames (%dx%d, %g fps, %d source frames read) to %s", source, len(times),
             out_size[0], out_size[1], fps_out, n_read, out_dir)
    return record
