"""Stage ``depth``: a metric depth map of the detect stage's image, in the camera frame.

Output folder ``out_dir`` (``<results>/<video>/depth/``), published atomically::

    depth.npz   depth (H, W) float32, metres along the camera's z axis, NaN where unknown;
                source (H, W) uint8 (SOURCE_CODES); meta (JSON string: frame "camera", units "m",
                image, method, per-object planes and the person-probe checks)
    depth.png   the depth in colour (turbo, near = red), unknown black, with a colour bar

**Geometric (the default).** No learned monocular depth can be had here, so the room's own
geometry gives it (single-view metrology):

1. The floor: every floor pixel's ray cut with z = 0.
2. Each object stands on the floor: each of its columns stands vertically on its own contact
   (the floor under the column's lowest mask pixel), so a box's front and side faces both keep
   their depth; the contacts' line on the floor (a vertical plane) is recorded, for the probe. An object cut by the bottom of the picture has no
   visible contact: its lowest visible pixels are used, and ``contact_visible`` says so.
3. A moving camera's SfM cloud (``camera/sfm_points.npz``): the points inside an object's mask
   scale its depth along the rays (:func:`sfm_correction`).
4. The person as a depth probe (static camera): over the frames, where the raw motion's body
   projects into an object's mask, it is either seen (the person mask covers it: the body is in
   front, the object farther) or hidden (the object is in front, nearer). The plane is moved
   along its normal to agree with most of those frames; ``person_probe`` records the votes.

**ONNX (``depth_backend: onnx``).** A Depth-Anything-style model the user supplies
(``depth_model``: input 1x3xSxS RGB, ImageNet-normalised; output 1xSxS or 1x1xSxS relative
inverse depth). Its output is affine in inverse depth, so scale and shift are fitted by least
squares to the floor's geometric inverse depth (and the objects' contact planes), and depth is
1 / (a d + b) where that is positive.
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.formats import read_camera_json, read_json_record
from pipeline.logging import get_logger
from scenemi.core.io.atomic import publish_dir, temp_dir_for, write_npz
from scenemi.errors import InputError

from stages.detect import regions as R

PRODUCER = "stages.depth"
SOURCE_CODES = {"unknown": 0, "floor": 1, "object": 2, "person": 3, "sfm": 4, "learned": 5}
CONTACT_STEP_FRAC = 0.15    # a column ending this much of the mask's height above its neighbours' ...
CONTACT_WINDOW_FRAC = 0.15  # ... lowest within this fraction of the mask's width does not reach the floor
PROBE_FRAMES = 60          # frames of the raw motion used by the person probe
PROBE_VERTICES = 800       # body vertices per frame it projects
PROBE_MIN_VOTES = 20       # pixel-frames an object needs before the probe moves it
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


# ------------------------------------------------------------------------------------ geometry
def floor_contacts(mask: np.ndarray, fdepth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(columns, rows, floor depth) of where an object stands: the floor just below the lowest
    mask pixel of each of its columns (columns whose floor is unknown are left out).

    A column whose lowest pixel ends well above its neighbours' (more than ``CONTACT_STEP_FRAC``
    of the mask's height above the lowest within ``CONTACT_WINDOW_FRAC`` of its width on either
    side) does not reach the floor: a strip of a cabinet's top seen past its front corner, cast
    onto the floor, lands a metre behind it. It takes the contact line of the nearby columns
    that do, carried on."""
    H, W = mask.shape
    cols = np.nonzero(mask.any(0))[0]
    if not len(cols):
        return cols, cols, np.zeros(0)
    bottom = H - 1 - np.argmax(mask[::-1, cols], axis=0)
    rows_m = np.nonzero(mask.any(1))[0]
    step = max(3.0, CONTACT_STEP_FRAC * (rows_m[-1] - rows_m[0] + 1))
    win = max(2, int(round(CONTACT_WINDOW_FRAC * (cols[-1] - cols[0] + 1))))
    full = np.full(W, -1)
    full[cols] = bottom
    pad = np.concatenate([np.full(win, -1), full, np.full(win, -1)])
    lowest = np.lib.stride_tricks.sliding_window_view(pad, 2 * win + 1).max(1)[cols]
    reach = bottom >= lowest - step
    if reach.any() and not reach.all():
        # the contact line of the nearby columns that reach the floor, carried on (a line fitted
        # to their bottoms within three windows), so a face's slope in the picture is kept
        src, sb = cols[reach], bottom[reach].astype(np.float64)
        bottom = bottom.astype(np.float64)
        for i in np.flatnonzero(~reach):
            near = np.abs(src - cols[i]) <= 3 * win
            if near.sum() >= 2 and np.ptp(src[near]) > 0:
                a, b = np.polyfit(src[near], sb[near], 1)
                bottom[i] = a * cols[i] + b
            else:
                bottom[i] = sb[np.abs(src - cols[i]).argmin()]
        bottom = np.clip(np.round(bottom), 0, H - 1).astype(int)
    rows = np.minimum(bottom + 1, H - 1)
    d = fdepth[rows, cols]
    ok = np.isfinite(d)
    return cols[ok], rows[ok], d[ok]


def contact_plane(mask: np.ndarray, fdepth: np.ndarray, rays: np.ndarray, cam2world: np.ndarray) -> dict | None:
    """The vertical plane (world frame) an object stands in: through the floor points under its
    mask's lowest pixel per column. Returns {"point", "normal" (horizontal, towards the camera),
    "contact_visible", "n_points"} or None when no column reaches the floor."""
    H, W = mask.shape
    cols, rows, d = floor_contacts(mask, fdepth)
    if len(cols) < 2:
        return None
    Pc = rays[rows, cols] * d[:, None]
    Pw = Pc @ cam2world[:3, :3].T + cam2world[:3, 3]
    xy = Pw[:, :2]
    c = xy.mean(0)
    # the contact line's direction: the principal axis of the floor points
    if len(xy) >= 3 and np.ptp(xy, 0).max() > 1e-3:
        _, _, vt = np.linalg.svd(xy - c, full_matrices=False)
        direction = vt[0]
    else:
        direction = np.array([1.0, 0.0])
    normal = np.array([-direction[1], direction[0], 0.0])
    cam_c = cam2world[:3, 3]
    if normal[:2] @ (cam_c[:2] - c) < 0:
        normal = -normal
    visible = float(np.mean(rows < H - 2))
    return {"point": [float(c[0]), float(c[1]), 0.0], "normal": normal.tolist(), "contact_visible": visible,
            "n_points": int(len(cols))}


def column_depth(mask: np.ndarray, fdepth: np.ndarray, rays: np.ndarray, cam2world: np.ndarray,
                 shift: np.ndarray | None = None) -> np.ndarray:
    """Depth of an object's pixels with every column standing vertically on its own floor
    contact (the floor under the column's lowest mask pixel): the point of the vertical line
    through that contact nearest to each pixel's ray. An L-shaped footprint (a box's front and
    side faces) keeps both faces, where one plane would tilt. ``shift`` (3,) moves every contact
    (the person probe's correction). Columns without a floor contact get NaN."""
    H, W = mask.shape
    out = np.full((H, W), np.nan)
    cols, rows, d = floor_contacts(mask, fdepth)
    if not len(cols):
        return out
    R_, C = cam2world[:3, :3], cam2world[:3, 3]
    X = (rays[rows, cols] * d[:, None]) @ R_.T + C                  # contacts, world
    if shift is not None:
        X = X + shift
    col_x = np.full(W, -1)
    col_x[cols] = np.arange(len(cols))
    vs, us = np.nonzero(mask & (col_x[None, :] >= 0))
    Xp = X[col_x[us]]
    dirs = rays[vs, us] @ R_.T                                      # per unit camera z
    # closest points of the ray C + t dirs and the line Xp + h z
    z = np.array([0.0, 0.0, 1.0])
    w0 = C - Xp
    a = np.einsum("ij,ij->i", dirs, dirs)
    b = dirs @ z
    dd = np.einsum("ij,ij->i", dirs, w0)
    e = w0 @ z
    den = a - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (b * e - dd) / den
    out[vs, us] = np.where((t > 0) & np.isfinite(t), t, np.nan)
    return out


def probe_vertices(motion, body, frames: np.ndarray) -> np.ndarray:
    """(F, V', 3) world body vertices of the probed frames, about ``PROBE_VERTICES`` a frame:
    posed once for every object the probe tests."""
    V = np.asarray(body.pose(motion.local_rotmats[frames], motion.transl[frames], motion.skeleton))
    return V[:, ::max(1, V.shape[1] // PROBE_VERTICES)]


def person_probe(mask: np.ndarray, plane: dict, K: np.ndarray, cam2world: np.ndarray, V: np.ndarray, person_masks,
                 frames: np.ndarray) -> dict:
    """Votes of the raw motion's body on where an object stands: for each probed frame and each
    body vertex that projects into the object's mask, is it seen (person mask set there: the body
    is in front) or hidden? Returns the votes and the signed shift along the plane's normal
    (towards the camera positive) that the majority asks for (0 when too few votes or they agree
    with the plane already). ``V``: :func:`probe_vertices` of ``frames``."""
    H, W = mask.shape
    w2c = np.linalg.inv(cam2world)
    n, p = np.asarray(plane["normal"]), np.asarray(plane["point"])
    seen_front, hidden_front = [], []
    for k, f in enumerate(frames):
        pm = person_masks(f)
        if pm is None:
            continue
        Pc = V[k] @ w2c[:3, :3].T + w2c[:3, 3]
        z = Pc[:, 2]
        ok = z > 0.1
        uv = (Pc[ok] @ K.T)[:, :2] / z[ok, None]
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        ui, vi = ui[inside], vi[inside]
        Pw = V[k][ok][inside]
        hit = mask[vi, ui]
        if not hit.any():
            continue
        # signed distance of the vertex from the plane, towards the camera positive
        sd = (Pw[hit] - p) @ n
        seen = pm[vi[hit], ui[hit]]
        seen_front.append(sd[seen]), hidden_front.append(sd[~seen])
    sd_seen = np.concatenate(seen_front) if seen_front else np.zeros(0)
    sd_hidden = np.concatenate(hidden_front) if hidden_front else np.zeros(0)
    shift = 0.0
    # seen vertices must be in front of the object (sd > 0), hidden ones behind it (sd < 0)
    if len(sd_seen) + len(sd_hidden) >= PROBE_MIN_VOTES:
        cands = np.unique(np.r_[0.0, sd_seen, sd_hidden])
        # the plane offset o (plane moved by o towards the camera) that agrees with the most votes
        agree = [(np.sum(sd_seen > o) + np.sum(sd_hidden < o), -abs(o), o) for o in cands]
        best = max(agree)
        if best[0] > np.sum(sd_seen > 0) + np.sum(sd_hidden < 0):
            shift = float(best[2])
    return {"seen": int(len(sd_seen)), "hidden": int(len(sd_hidden)),
            "seen_behind_plane": int(np.sum(sd_seen <= 0)), "hidden_in_front_of_plane": int(np.sum(sd_hidden >= 0)),
            "shift_m": shift}


# ------------------------------------------------------------------------------------ backends
SFM_MIN_POINTS = 8          # SfM points an object needs inside its mask before they move it
SFM_RATIO_RANGE = (0.5, 2.0)


def sfm_correction(objects: list[dict], depth: np.ndarray, source: np.ndarray, points_world: np.ndarray,
                   K: np.ndarray, cam2world: np.ndarray) -> list[dict]:
    """Moving cameras: the SfM cloud's points that fall inside an object's mask (and in front of
    the camera) measure its depth; the object's depth is scaled along the rays by the median
    ratio of theirs to its own (in ``SFM_RATIO_RANGE``; objects with fewer than
    ``SFM_MIN_POINTS`` are left as they are). Changes ``depth`` in place; returns one record per
    object."""
    H, W = depth.shape
    w2c = np.linalg.inv(cam2world)
    Pc = points_world @ w2c[:3, :3].T + w2c[:3, 3]
    z = Pc[:, 2]
    ok = z > 0.1
    uv = (Pc[ok] @ K.T)[:, :2] / z[ok, None]
    ui, vi, zi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int), z[ok]
    inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    ui, vi, zi = ui[inside], vi[inside], zi[inside]
    out = []
    for o in objects:
        m = o["mask"] & (source == SOURCE_CODES["object"])
        hit = m[vi, ui] & np.isfinite(depth[vi, ui])
        rec = {"id": o["id"], "points": int(hit.sum()), "ratio": None}
        if hit.sum() >= SFM_MIN_POINTS:
            ratio = float(np.clip(np.median(zi[hit] / depth[vi[hit], ui[hit]]), *SFM_RATIO_RANGE))
            depth[m] *= ratio
            rec["ratio"] = ratio
        out.append(rec)
    return out


def geometric_depth(objects: list[dict], floor: np.ndarray, K: np.ndarray, cam2world: np.ndarray, width: int,
                    height: int, probe=None, log=None) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Depth and source maps from the floor and the objects' contact planes (see the module
    docstring). ``objects``: dicts with "id" and "mask" (bool, full size); ``probe(mask, plane)``:
    the person probe (None: off). Returns depth, source, per-object plane records."""
    rays = R.pixel_rays(K, width, height)
    fdepth = R.floor_depth(K, cam2world, width, height, rays=rays)
    depth = np.full((height, width), np.nan, np.float32)
    source = np.zeros((height, width), np.uint8)
    fl = floor & np.isfinite(fdepth)
    depth[fl], source[fl] = fdepth[fl], SOURCE_CODES["floor"]
    planes, recs = [], []
    for o in objects:
        pl = contact_plane(o["mask"], fdepth, rays, cam2world)
        if pl is None:
            planes.append({"id": o["id"], "plane": None, "why": "no column of the mask reaches the floor"})
            continue
        shift = None
        if probe is not None:
            pr = probe(o["mask"], pl)
            pl["person_probe"] = pr
            if pr["shift_m"]:
                shift = pr["shift_m"] * np.asarray(pl["normal"])
                pl["point"] = (np.asarray(pl["point"]) + shift).tolist()
        d = column_depth(o["mask"], fdepth, rays, cam2world, shift)
        recs.append((float(np.nanmedian(d[o["mask"]])) if np.isfinite(d[o["mask"]]).any() else np.inf, o, d))
        planes.append({"id": o["id"], "plane": pl})
    # far to near, so that a nearer object's pixels win where masks overlap
    for _, o, d in sorted(recs, key=lambda r: -r[0]):
        m = o["mask"] & np.isfinite(d)
        depth[m], source[m] = d[m], SOURCE_CODES["object"]
    return depth, source, planes


class OnnxDepth:
    """A user's Depth-Anything-style ONNX model: RGB in, relative inverse depth out."""

    def __init__(self, path: str | os.PathLike, threads: int = 1):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "depth model not found (config 'depth_model')")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads)
        try:
            self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise InputError(self.path, f"not a loadable ONNX model ({type(e).__name__}: {e})") from None
        inp = self.session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or shape[1] != 3:
            raise InputError(self.path, f"expected an input 1x3xSxS, got {shape}")
        self.input_name = inp.name
        self.size = (int(shape[2]) if isinstance(shape[2], int) else 518, int(shape[3]) if isinstance(shape[3], int) else 518)

    def __call__(self, image_rgb: np.ndarray) -> np.ndarray:
        """(H, W) relative inverse depth at the image's size."""
        H, W = image_rgb.shape[:2]
        x = cv2.resize(image_rgb, (self.size[1], self.size[0]), interpolation=cv2.INTER_CUBIC).astype(np.float32) / 255.0
        x = ((x - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]
        out = np.asarray(self.session.run(None, {self.input_name: np.ascontiguousarray(x, np.float32)})[0], np.float32)
        out = out.reshape(out.shape[-2:])
        return cv2.resize(out, (W, H), interpolation=cv2.INTER_LINEAR)


def align_inverse_depth(rel: np.ndarray, ref_depth: np.ndarray, ref_mask: np.ndarray) -> tuple[np.ndarray, dict]:
    """Metric depth from a relative inverse depth: a, b minimising |a rel + b - 1/ref| over the
    reference pixels (robust: two rounds, the worst 20% dropped). NaN where a rel + b <= 0."""
    ok = ref_mask & np.isfinite(ref_depth) & (ref_depth > 0) & np.isfinite(rel)
    if ok.sum() < 10:
        raise ValueError("too few reference pixels (floor, objects) to align the learned depth")
    x, y = rel[ok].astype(np.float64), 1.0 / ref_depth[ok].astype(np.float64)
    keep = np.ones(len(x), bool)
    for _ in range(2):
        A = np.stack([x[keep], np.ones(keep.sum())], 1)
        a, b = np.linalg.lstsq(A, y[keep], rcond=None)[0]
        r = np.abs(a * x + b - y)
        keep = r <= np.quantile(r, 0.8)
    inv = a * rel + b
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(inv > 1e-6, 1.0 / inv, np.nan).astype(np.float32)
    rel_err = np.abs(d[ok] - ref_depth[ok]) / ref_depth[ok]
    return d, {"scale": float(a), "shift": float(b), "reference_pixels": int(ok.sum()),
               "median_rel_error": float(np.nanmedian(rel_err))}


# ------------------------------------------------------------------------------------ pictures
def depth_png(depth: np.ndarray, path: Path, max_m: float | None = None) -> None:
    """Turbo-coloured depth (near red, far blue), unknown black, a colour bar on the right."""
    ok = np.isfinite(depth)
    hi = max_m or (float(np.nanpercentile(depth[ok], 98)) if ok.any() else 1.0)
    lo = float(np.nanmin(depth[ok])) if ok.any() else 0.0
    t = np.clip((np.nan_to_num(depth, nan=hi) - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~ok] = 0
    H = img.shape[0]
    bar = cv2.applyColorMap(np.linspace(255, 0, H).astype(np.uint8)[:, None].repeat(24, 1), cv2.COLORMAP_TURBO)
    pad = np.full((H, 90, 3), 255, np.uint8)
    for frac in (0.0, 0.5, 1.0):
        y = int(np.clip(frac * (H - 1), 12, H - 4))
        cv2.putText(pad, f"{lo + frac * (hi - lo):.1f} m", (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), np.concatenate([img, bar, pad], 1))


# ------------------------------------------------------------------------------------ stage
def _read_detect(detect_dir: Path) -> dict:
    p = detect_dir / "objects.json"
    rec = read_json_record(p, "detect")
    for k in ("width", "height", "objects", "floor_mask"):
        if k not in rec:
            raise InputError(p, f"missing key {k!r}")
    return rec


def read_mask(path: Path, width: int, height: int) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise InputError(path, "not a readable mask image")
    if m.shape != (height, width):
        raise InputError(path, f"mask is {m.shape[1]}x{m.shape[0]}, expected {width}x{height}")
    return m > 127


def run(detect_dir: str | os.PathLike, camera_json: str | os.PathLike, motion_npz: str | os.PathLike | None,
        out_dir: str | os.PathLike, cfg: dict | None = None, log: logging.Logger | None = None,
        segment_dir: str | os.PathLike | None = None) -> dict:
    """The depth map (see the module docstring). ``cfg``: ``depth_backend`` ("geometric" or
    "onnx"), ``depth_model`` (the ONNX file), ``depth_person_probe`` (bool). ``segment_dir``
    (person masks and the background plate) enables the person probe and the ONNX backend's
    image. Returns the meta record."""
    cfg = dict(cfg or {})
    log = log or get_logger(PRODUCER)
    detect_dir, out_dir = Path(detect_dir), Path(out_dir)
    t0 = time.perf_counter()
    det = _read_detect(detect_dir)
    cam = read_camera_json(camera_json)
    W, H = int(det["width"]), int(det["height"])
    if (W, H) != (cam["width"], cam["height"]):
        raise InputError(camera_json, f"camera is {cam['width']}x{cam['height']} but detect's image is {W}x{H}")
    M = cam["cam2world_array"]
    M = M if M.ndim == 2 else M[0]
    K = cam["K_array"]
    floor = read_mask(detect_dir / det["floor_mask"], W, H)
    objects = [{"id": o["id"], "mask": read_mask(detect_dir / o["mask"], W, H)} for o in det["objects"]]

    probe = None
    static = bool(cam.get("static", True)) and cam["cam2world_array"].ndim == 2
    if cfg.get("depth_person_probe", True) and motion_npz is not None and segment_dir is not None and static:
        from scenemi.core.body import BodyModel
        from scenemi.core.motion import load_motion

        motion = load_motion(motion_npz)
        body = BodyModel.load()
        frames = np.unique(np.linspace(0, len(motion) - 1, min(PROBE_FRAMES, len(motion))).round().astype(int))
        frames = frames[motion.valid[frames]] if motion.valid is not None else frames
        pdir = Path(segment_dir) / "person"

        def person_mask(f):
            path = pdir / f"{f:06d}.png"
            if not path.is_file():
                return None
            m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            return None if m is None or m.shape != (H, W) else m > 127

        V = probe_vertices(motion, body, frames)

        def probe(mask, plane):  # noqa: F811
            return person_probe(mask, plane, K, M, V, person_mask, frames)

    depth, source, planes = geometric_depth(objects, floor, K, M, W, H, probe=probe, log=log)
    sfm = None
    if cam.get("sfm_points"):
        pts_path = Path(camera_json).with_name(cam["sfm_points"])
        try:
            with np.load(pts_path) as z:
                pts = np.asarray(z["points"], np.float64)
        except (OSError, KeyError, ValueError) as e:
            raise InputError(pts_path, f"not a readable SfM point file ({e})") from None
        sfm = sfm_correction(objects, depth, source, pts, K, M)
        for r in sfm:
            if r["ratio"] is not None:
                log.info("%s: %d SfM points in its mask, depth scaled by %.2f", r["id"], r["points"], r["ratio"])
    for p in planes:
        pr = (p.get("plane") or {}).get("person_probe")
        if pr:
            log.info("%s: person probe %d seen / %d hidden body points, plane moved %.2f m", p["id"], pr["seen"],
                     pr["hidden"], pr["shift_m"])
    method = cfg.get("depth_backend", "geometric")
    align = None
    if method == "onnx":
        if not cfg.get("depth_model"):
            raise InputError(camera_json, "depth_backend 'onnx' needs config 'depth_model' (an ONNX file)")
        if segment_dir is None:
            raise InputError(detect_dir, "the onnx depth backend needs the background plate (segment_dir)")
        img = cv2.imread(str(Path(segment_dir) / "background.jpg"))
        if img is None:
            raise InputError(Path(segment_dir) / "background.jpg", "not a readable image")
        rel = OnnxDepth(cfg["depth_model"])(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        try:
            learned, align = align_inverse_depth(rel, depth, source > 0)
        except ValueError as e:
            raise InputError(cfg["depth_model"], f"{e}") from None
        # the learned map fills what geometry leaves unknown, and replaces the objects' planes
        fill = (source != SOURCE_CODES["floor"]) & np.isfinite(learned)
        depth[fill], source[fill] = learned[fill], SOURCE_CODES["learned"]
        log.info("onnx depth aligned: scale %.4g, shift %.4g, median error %.1f%% on %d reference pixels",
                 align["scale"], align["shift"], 100 * align["median_rel_error"], align["reference_pixels"])
    meta = {"frame": "camera", "units": "m", "image": det.get("image", "background"), "method": method,
            "codes": SOURCE_CODES, "planes": planes, "align": align, "sfm": sfm, "producer": PRODUCER,
            "known_fraction": float(np.isfinite(depth).mean()), "seconds": round(time.perf_counter() - t0, 2)}
    tmp = temp_dir_for(out_dir)
    try:
        write_npz(tmp / "depth.npz", meta, depth=depth.astype(np.float32), source=source)
        depth_png(depth, tmp / "depth.png")
        publish_dir(tmp, out_dir)
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("depth (%s): %.0f%% of the pixels known, %d object planes, %.1f s", method,
             100 * meta["known_fraction"], sum(p.get("plane") is not None for p in planes), meta["seconds"])
    return meta
