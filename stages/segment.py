"""Stage ``segment``: frames -> person masks, people tracks, background plate, overlay.

Output folder ``out_dir`` (``<results>/<video>/segment/``), published atomically (written into a
hidden temporary sibling folder that is renamed onto ``out_dir`` at the end)::

    person/000000.png ...   8-bit person mask per frame (255 = person), slightly dilated
    segment.json            per-frame person fraction, the people tracks, the one followed
    background.jpg          background plate (static camera): temporal median of person-free pixels
    overlay.jpg             contact sheet: masks tinted, the main track's box

Masks: the per-pixel maximum of two MediaPipe person probabilities (both models ship in the
mediapipe wheel), thresholded at ``mask_threshold`` and dilated by ``DILATE_FRACTION`` of the
image's longer side:

- selfie segmentation, landscape model (``selfie_segmentation_landscape.tflite``): every person in
  the picture, but made for people close to the camera: on a full-body dancer (the HuMoR studio
  clip) it loses the feet and lower legs in most frames and, in some frames, the whole person
  (frame 40 of that clip: max probability 0.4, an empty mask);
- BlazePose's segmentation mask (``pose_landmark_full.tflite``, video mode): the one person
  BlazePose tracks, full body with the feet, stable from frame to frame (4.4-4.6% of that clip's
  pixels in every frame).

Their union keeps every person (selfie) and the whole of the main one (pose). The cost is about
30 ms a frame for the pose model (720p, this 2-core CPU) on top of 7 ms for the selfie model.

Tracks: the connected components of each mask (smaller than ``MIN_COMPONENT_FRACTION`` of the
image are ignored) are linked across frames by mask IoU (on a 1/4-resolution label map; greedy,
one-to-one, IoU >= ``LINK_IOU``; a track may skip up to ``MAX_GAP`` frames). The main track is the
one with the largest sum of areas over its frames (large and long). ``n_people`` counts the
tracks that look like a person of their own (``PEOPLE_RULE``); the hmr stage crops to the main
track when it is above 1.

Background plate: for at most ``PLATE_FRAMES`` evenly spaced frames, the per-pixel, per-channel
median of the values where the (further dilated) mask is free; pixels never free are filled by
inpainting (``cv2.INPAINT_TELEA``); ``background.coverage`` is the fraction of pixels seen free at
least once, and ``background_unseen.png`` marks the others. A plate frame in which the masks
miss the main person (:func:`hide_missed_person`) is not free near that person's boxes in the
frames around it (``background.frames_missing_person``): on a rendered clip the masks missed an
unclothed body for its first 15 frames, while it stood still, and the plate showed it. The
camera is assumed static here (the calibrate stage decides later whether it is).

``segment.json``::

    {"n_frames", "width", "height", "person_fraction": [per frame], "tracks": [{"id", "frames",
     "mean_area", "total_area", "bbox_per_frame": [[x0, y0, x1, y1], ...] (one per entry of
     frames)}], "main_track": id | null, "main_bbox": [[x0, y0, x1, y1] | null per frame],
     "n_people", "people_rule", "method", "threshold", "dilate_px", "background": {"method",
     "coverage", "frames_used", "frames_missing_person", "unseen_mask"}, "meta": {...}}

Areas are in pixels; boxes in pixels of the frames, ``x1``/``y1`` exclusive.
"""
from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from pipeline.config import load_config
from pipeline.formats import read_video_json
from pipeline.logging import get_logger, progress
from pipeline.paths import BACKGROUND_UNSEEN, frame_name
from scenemi import __version__
from scenemi.errors import InputError
from scenemi.core.io.atomic import discard_dir, publish_dir, temp_dir_for, write_json

PRODUCER = "stages.segment"
METHOD = "max(mediapipe selfie_segmentation landscape, mediapipe pose segmentation mask)"
#: Mask dilation radius as a fraction of the image's longer side (at least 2 px).
DILATE_FRACTION = 0.004
#: Components smaller than this fraction of the image are noise, not people.
MIN_COMPONENT_FRACTION = 0.001
#: Track linking: minimum mask IoU, and how many frames a track may be unseen and still continue.
LINK_IOU = 0.2
MAX_GAP = 10
#: Downsampling of the label maps used for linking.
LINK_STRIDE = 4
#: A track is a person of its own when seen in at least this fraction of the frames (and 3) with
#: a mean area of at least this fraction of the main track's.
PEOPLE_RULE = {"min_frames_fraction": 0.1, "min_frames": 3, "min_area_ratio": 0.1}
#: Background plate: frames used at most, extra dilation of the masks (fraction of the longer side).
PLATE_FRAMES = 60
#: ... and at most this many bytes of frames held for it (fewer frames for very large images).
PLATE_BYTES = 1 << 30
PLATE_DILATE_FRACTION = 0.01
#: A plate frame without the main person's mask hides the person's nearest boxes, grown by this
#: fraction of their size on every side.
MISSED_GROW = 0.5
OVERLAY_TILES = 4
OVERLAY_TILE_WIDTH = 480


# ----------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------

def iter_frames(frames_dir: Path, n: int, indices=None, transform=None):
    """Yield ``(index, BGR image or transform(image))`` reading one frame ahead in a thread."""
    indices = range(n) if indices is None else list(indices)

    def load(i):
        p = frames_dir / frame_name(i)
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(p, "missing or unreadable frame")
        return img if transform is None else transform(i, img)

    with ThreadPoolExecutor(max_workers=1) as pool:
        it = iter(indices)
        pending = []
        for _ in range(2):
            i = next(it, None)
            if i is not None:
                pending.append((i, pool.submit(load, i)))
        while pending:
            i, fut = pending.pop(0)
            nxt = next(it, None)
            if nxt is not None:
                pending.append((nxt, pool.submit(load, nxt)))
            yield i, fut.result()


# ----------------------------------------------------------------------------------------
# Masks and tracks
# ----------------------------------------------------------------------------------------

def _segmenters():
    """(selfie segmentation landscape, BlazePose full with segmentation, video mode)."""
    from mediapipe.python.solutions import pose, selfie_segmentation

    return (selfie_segmentation.SelfieSegmentation(model_selection=1),
            pose.Pose(static_image_mode=False, model_complexity=1, enable_segmentation=True))


def person_probability(selfie, pose, rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 person probability: the max of the selfie and the pose segmentation masks."""
    prob = selfie.process(rgb).segmentation_mask
    if pose is not None:
        pm = pose.process(rgb).segmentation_mask
        if pm is not None:
            prob = np.maximum(prob, pm)
    return prob


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


class _Tracker:
    """Links per-frame connected components into tracks by mask IoU (low resolution)."""

    def __init__(self, iou: float = LINK_IOU, max_gap: int = MAX_GAP):
        self.iou, self.max_gap = iou, max_gap
        self.tracks: list[dict] = []
        self._last: dict[int, tuple[int, np.ndarray]] = {}  # id -> (frame, low-res mask)

    def update(self, frame: int, low: np.ndarray, comps: list[tuple[int, int, list[int]]]) -> None:
        """``low``: the frame's label map subsampled by ``stride``; ``comps``: (label, area, bbox)
        of its kept components."""
        masks = [low == lab for lab, _, _ in comps]
        live = [tid for tid, (f, _) in self._last.items() if frame - f <= self.max_gap + 1]
        pairs = []
        for ci, m in enumerate(masks):
            for tid in live:
                prev = self._last[tid][1]
                inter = np.count_nonzero(m & prev)
                if inter:
                    union = np.count_nonzero(m | prev)
                    iou = inter / union
                    if iou >= self.iou:
                        pairs.append((iou, ci, tid))
        pairs.sort(reverse=True)
        used_c, used_t, match = set(), set(), {}
        for iou, ci, tid in pairs:
            if ci in used_c or tid in used_t:
                continue
            used_c.add(ci)
            used_t.add(tid)
            match[ci] = tid
        for ci, (lab, area, bbox) in enumerate(comps):
            tid = match.get(ci)
            if tid is None:
                tid = len(self.tracks)
                self.tracks.append({"id": tid, "frames": [], "areas": [], "bbox_per_frame": []})
            tr = self.tracks[tid]
            tr["frames"].append(frame)
            tr["areas"].append(int(area))
            tr["bbox_per_frame"].append(bbox)
            self._last[tid] = (frame, masks[ci])
        for tid in [t for t, (f, _) in self._last.items() if frame - f > self.max_gap + 1]:
            del self._last[tid]  # gone for good


def _components(mask: np.ndarray, min_area: int):
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    comps = []
    for lab in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[lab])
        if area >= min_area:
            comps.append((lab, area, [x, y, x + w, y + h]))
    return labels, comps


def summarize_tracks(raw: list[dict], n_frames: int) -> tuple[list[dict], int | None, int]:
    """Track records for segment.json, the main track id and the number of people."""
    tracks = []
    for tr in raw:
        areas = np.asarray(tr["areas"], dtype=np.float64)
        tracks.append({"id": tr["id"], "frames": tr["frames"], "mean_area": float(areas.mean()),
                       "total_area": float(areas.sum()), "area_per_frame": tr["areas"],
                       "bbox_per_frame": tr["bbox_per_frame"]})
    if not tracks:
        return tracks, None, 0
    main = max(tracks, key=lambda t: (t["total_area"], len(t["frames"])))
    min_frames = max(PEOPLE_RULE["min_frames"], PEOPLE_RULE["min_frames_fraction"] * n_frames)
    min_frames = min(min_frames, n_frames)
    people = [t for t in tracks
              if len(t["frames"]) >= min_frames and t["mean_area"] >= PEOPLE_RULE["min_area_ratio"] * main["mean_area"]]
    n_people = max(1, len(people))
    return tracks, main["id"], n_people


# ----------------------------------------------------------------------------------------
# Background plate
# ----------------------------------------------------------------------------------------

def hide_missed_person(free: np.ndarray, frame_idx, main_bbox: list, width: int, height: int,
                       grow: float = MISSED_GROW) -> list[int]:
    """Plate frames in which the main person's mask is missing are not free where the person
    probably was (changed in place): near the main track's boxes of the nearest frames before and
    after, grown by ``grow`` times their size. A person the masks miss for a while (an unclothed
    body, an odd pose) otherwise enters the plate wherever it stood still in those frames.

    ``free``: (k, H, W) bool, one row per plate frame ``frame_idx[k]``; ``main_bbox``: one box
    (x0, y0, x1, y1) or None per video frame. Returns the plate frames changed."""
    seen = np.array([b is not None for b in main_bbox], bool)
    if not seen.any():          # nobody tracked: nothing to hide from
        return []
    where = np.flatnonzero(seen)
    changed = []
    for k, f in enumerate(frame_idx):
        if seen[f]:
            continue
        near = []
        before, after = where[where < f], where[where > f]
        if len(before):
            near.append(main_bbox[before[-1]])
        if len(after):
            near.append(main_bbox[after[0]])
        for x0, y0, x1, y1 in near:
            gx, gy = grow * (x1 - x0), grow * (y1 - y0)
            a0, a1 = max(0, int(x0 - gx)), min(width, int(np.ceil(x1 + gx)))
            b0, b1 = max(0, int(y0 - gy)), min(height, int(np.ceil(y1 + gy)))
            free[k, b0:b1, a0:a1] = False
        changed.append(int(f))
    return changed


def temporal_median(frames: np.ndarray, free: np.ndarray, rows_per_chunk: int = 64):
    """Per-pixel, per-channel median over time of the values where ``free``.

    Args:
        frames: (N, H, W, C) uint8.
        free: (N, H, W) bool, True where the background is seen.
    Returns:
        (plate (H, W, C) uint8, covered (H, W) bool). Uncovered pixels are 0 in the plate.
    The median of k values is the lower median (the ``(k-1)//2``-th smallest); vectorised by
    sorting with the masked-out values moved past the end (256 added, in uint16).
    """
    N, H, W, C = frames.shape
    plate = np.zeros((H, W, C), np.uint8)
    count = free.sum(0)  # (H, W)
    for r0 in range(0, H, rows_per_chunk):
        r1 = min(H, r0 + rows_per_chunk)
        v = np.empty((r1 - r0, W, C, N), np.uint16)  # time last: sorting a contiguous axis is fast
        v[...] = frames[:, r0:r1].transpose(1, 2, 3, 0)
        v += (~free[:, r0:r1].transpose(1, 2, 0))[:, :, None, :].astype(np.uint16) << 8  # 256.. sorts last
        v.sort(axis=-1)
        k = count[r0:r1]
        idx = np.maximum(k - 1, 0) // 2  # (h, W)
        med = np.take_along_axis(v, np.broadcast_to(idx[:, :, None, None], (r1 - r0, W, C, 1)), axis=-1)[..., 0]
        plate[r0:r1] = np.where(k[..., None] > 0, med, 0).astype(np.uint8)
    return plate, count > 0


# ----------------------------------------------------------------------------------------
# Overlay
# ----------------------------------------------------------------------------------------

def _overlay(tmp: Path, frames_dir: Path, n: int, main_bbox, tracks, main_id, width, height) -> None:
    picks = sorted(set(np.linspace(0, n - 1, min(n, OVERLAY_TILES)).round().astype(int).tolist()))
    tw = OVERLAY_TILE_WIDTH
    th = max(1, round(tw * height / width))
    s = tw / width
    boxes = {}  # frame -> [(bbox, is_main)]
    for tr in tracks:
        for f, b in zip(tr["frames"], tr["bbox_per_frame"]):
            boxes.setdefault(f, []).append((b, tr["id"] == main_id))
    cols = min(len(picks), 2) if len(picks) > 2 else len(picks)
    rows = int(np.ceil(len(picks) / cols))
    sheet = np.zeros((rows * th, cols * tw, 3), np.uint8)
    for slot, k in enumerate(picks):
        img = cv2.imread(str(frames_dir / frame_name(k)), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(tmp / "person" / f"{k:06d}.png"), cv2.IMREAD_GRAYSCALE)
        if img is None or mask is None:
            continue
        tile = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        m = cv2.resize(mask, (tw, th), interpolation=cv2.INTER_NEAREST) > 127
        tint = tile.copy()
        tint[m] = (0.5 * tint[m] + 0.5 * np.array([60, 200, 60])).astype(np.uint8)
        tile = tint
        for b, is_main in boxes.get(k, []):
            p0 = (int(b[0] * s), int(b[1] * s))
            p1 = (int(b[2] * s) - 1, int(b[3] * s) - 1)
            cv2.rectangle(tile, p0, p1, (0, 0, 255) if is_main else (0, 215, 255), 2 if is_main else 1)
        label = f"#{k}" + ("" if main_bbox[k] is not None else "  (main track unseen)")
        cv2.putText(tile, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(tile, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
        r, c = divmod(slot, cols)
        sheet[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = tile
    if not cv2.imwrite(str(tmp / "overlay.jpg"), sheet, [cv2.IMWRITE_JPEG_QUALITY, 90]):
        raise OSError(f"{tmp / 'overlay.jpg'}: could not write the image")


# ----------------------------------------------------------------------------------------
# The stage
# ----------------------------------------------------------------------------------------

def run(video_json: str | os.PathLike, out_dir: str | os.PathLike, cfg: dict | None = None,
        log: logging.Logger | None = None) -> dict:
    """Person masks, tracks, background plate and overlay of the frames of ``video_json``.

    ``cfg``: the workflow config or part of it (``mask_threshold``). Returns the segment.json
    record (also written to ``out_dir/segment.json``).
    """
    cfg = load_config(dict(cfg or {}), require_videos=False)
    log = log or get_logger(PRODUCER)
    video_json, out_dir = Path(video_json), Path(out_dir)
    rec = read_video_json(video_json)
    frames_dir = video_json.parent
    n, W, H = rec["n_frames"], rec["width"], rec["height"]
    thr = float(cfg["mask_threshold"])
    dilate_px = max(2, round(DILATE_FRACTION * max(W, H)))
    kernel = _disk(dilate_px)
    min_area = max(16, round(MIN_COMPONENT_FRACTION * W * H))
    n_plate = max(1, min(n, PLATE_FRAMES, PLATE_BYTES // (W * H * 4)))
    plate_idx = np.unique(np.linspace(0, n - 1, n_plate).round().astype(int))
    plate_pos = {int(i): k for k, i in enumerate(plate_idx)}
    plate_radius = max(dilate_px, round(PLATE_DILATE_FRACTION * max(W, H)))
    plate_kernel = _disk(plate_radius)
    ds = LINK_STRIDE

    tmp = temp_dir_for(out_dir)
    t_start = time.perf_counter()
    try:
        (tmp / "person").mkdir()
        selfie, pose = _segmenters()
        tracker = _Tracker()
        person_fraction = np.zeros(n)
        plate_frames = np.zeros((len(plate_idx), H, W, 3), np.uint8)
        plate_free = np.zeros((len(plate_idx), H, W), bool)

        def prep(i, img):
            if img.shape[:2] != (H, W):
                raise InputError(frames_dir / frame_name(i), f"frame is {img.shape[1]}x{img.shape[0]}, "
                                                             f"video.json says {W}x{H}")
            return img, cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

        png = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
               cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]  # 1.5 ms a 720p mask, ~3 KB

        def post(i, img, prob):
            """Mask, PNG, components and plate mask of one frame (in a worker thread)."""
            mask = cv2.dilate((prob > thr).astype(np.uint8) * 255, kernel)
            if not cv2.imwrite(str(tmp / "person" / f"{i:06d}.png"), mask, png):
                raise OSError(f"{tmp}: could not write mask {i}")
            labels, comps = _components(mask, min_area)
            k = plate_pos.get(i)
            free = None
            if k is not None:
                plate_frames[k] = img
                free = cv2.dilate(mask, plate_kernel) == 0
            return i, np.count_nonzero(mask) / mask.size, labels[::ds, ::ds].copy(), comps, k, free

        def collect(fut):
            i, frac, low, comps, k, free = fut.result()
            person_fraction[i] = frac
            tracker.update(i, low, comps)
            if k is not None:
                plate_free[k] = free

        try:
            desc = f"segment {frames_dir.resolve().parent.name}"
            with progress(total=n, desc=desc, logger=log, unit="frame") as bar, \
                    ThreadPoolExecutor(max_workers=1) as workers:
                pending = []
                for i, (img, rgb) in iter_frames(frames_dir, n, transform=prep):
                    prob = person_probability(selfie, pose, rgb)
                    pending.append(workers.submit(post, i, img, prob))
                    if len(pending) > 2:
                        collect(pending.pop(0))
                    bar.update(1)
                for fut in pending:
                    collect(fut)
        finally:
            selfie.close()
            pose.close()

        tracks, main_id, n_people = summarize_tracks(tracker.tracks, n)
        main_bbox: list = [None] * n
        if main_id is not None:
            tr = tracks[main_id]
            for f, b in zip(tr["frames"], tr["bbox_per_frame"]):
                main_bbox[f] = b

        missed = hide_missed_person(plate_free, plate_idx, main_bbox, W, H)
        if missed:
            log.info("background: %d of %d plate frames have no mask of the main person; their pixels "
                     "near its boxes in the frames around them are not used", len(missed), len(plate_idx))
        plate, covered = temporal_median(plate_frames, plate_free)
        coverage = float(covered.mean())
        unseen = (~covered).astype(np.uint8) * 255
        if not covered.all():
            plate = cv2.inpaint(plate, unseen, 5, cv2.INPAINT_TELEA)
        if not cv2.imwrite(str(tmp / "background.jpg"), plate, [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise OSError(f"{tmp}: could not write background.jpg")
        # what the plate never saw (inpainted): the detect stage finds no object there
        if not cv2.imwrite(str(tmp / BACKGROUND_UNSEEN), unseen, png):
            raise OSError(f"{tmp}: could not write {BACKGROUND_UNSEEN}")
        del plate_frames, plate_free

        _overlay(tmp, frames_dir, n, main_bbox, tracks, main_id, W, H)
        elapsed = time.perf_counter() - t_start
        record = {
            "n_frames": n,
            "width": W,
            "height": H,
            "person_fraction": [round(float(v), 6) for v in person_fraction],
            "tracks": tracks,
            "main_track": main_id,
            "main_bbox": main_bbox,
            "n_people": n_people if main_id is not None else 0,
            "people_rule": PEOPLE_RULE,
            "method": METHOD,
            "threshold": thr,
            "dilate_px": dilate_px,
            "masks": "person/%06d.png",
            "background": {"method": "temporal median of person-free pixels (static camera assumed), "
                                     "inpainted where never free",
                           "coverage": round(coverage, 6), "frames_used": [int(i) for i in plate_idx],
                           "frames_missing_person": missed, "unseen_mask": BACKGROUND_UNSEEN,
                           "mask_dilate_px": plate_radius},
            "meta": {"producer": PRODUCER, "version": __version__, "units": "pixels",
                     "link": {"iou": LINK_IOU, "max_gap": MAX_GAP, "stride": ds},
                     "min_component_px": min_area, "seconds": round(elapsed, 3),
                     "fps": round(n / elapsed, 2) if elapsed > 0 else None},
        }
        write_json(tmp / "segment.json", record)
        publish_dir(tmp, out_dir)
    except BaseException:
        discard_dir(tmp, out_dir)
        raise

    seen = sum(1 for f in person_fraction if f > 0)
    if main_id is None:
        log.warning("%s: no person seen in any of the %d frames", video_json, n)
    else:
        mt = tracks[main_id]
        log.info("%s: %d track(s), %d person-like (n_people=%d); following track %d (%d of %d frames, "
                 "mean area %.1f%% of the image); person pixels in %d frames", video_json, len(tracks),
                 n_people, n_people, main_id, len(mt["frames"]), n, 100 * mt["mean_area"] / (W * H), seen)
    log.info("%s: background plate coverage %.2f%% (%d frames); %.1f frames/s; wrote %s", video_json,
             100 * coverage, len(plate_idx), n / elapsed if elapsed > 0 else float("nan"), out_dir)
    return record
