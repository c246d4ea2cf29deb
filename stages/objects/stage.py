"""Stage ``objects``: a mesh per detected object, placed in the world (z up, floor z = 0).

Inputs (the scene contracts of issue 14): ``detect/objects.json`` and its masks, ``depth/depth.npz``,
``camera/camera.json`` (K, image size, cam2world), the raw motion ``hmr/motion_raw.npz`` (world
frame; optional), the background plate (default ``<video>/segment/background.jpg``) and the
furniture catalogue (config ``furniture``: a library cache ``.npz`` or a catalogue folder; None: the
shipped CC0 catalogue, ``scenemi.data.rooms.SHIPPED_CATALOGUE``).

Per object, in this order (objects resting on another one after it):

- **catalogue** (the default backend) for the labels with a catalogue kind (chair, armchair,
  sofa, stool, bench, table, desk, bed, storage, toilet; ``couch`` -> sofa ...): retrieval and
  alignment by silhouette (:mod:`.retrieval`): the catalogue meshes of that kind and its near
  kinds, each turned, scaled and moved on the floor until its projection best matches the mask,
  the pixels hidden by the person or a nearer object not held against it, a candidate that
  enters the body's swept volume penalised. A best IoU under ``objects_min_iou`` falls back to
  the extrusion. When a near kind wins (a sofa mesh for Objectron's "Chair"), it names the object
  (``label_source`` "retrieval", ``detector_label`` the detector's).
- **unknown** (a region standing on the floor that no detector named): the catalogue shapes of
  every kind are searched the same way (scale within ``objects_unknown_scale_bounds``, 0.8-1.25,
  of their catalogue size); the best replaces the extruded block, and names the object by its
  kind (``label_source`` "retrieval"), when its mask IoU is at least ``objects_unknown_min_iou``
  (0.6) and ``objects_unknown_margin`` (0.1) above the block's. Only regions that the detect
  stage's floor-lines test found standing are searched, and none cut by the picture's edge.
  ``fit.unknown_search`` records the verdict.
- **extruded** for the others (box, tv, laptop, speaker, unknown ...; and every object when no
  catalogue is configured): the mask lifted with the depth map to a box standing on what is
  under it (:mod:`.extrude`): the floor, or the top of the object whose mask is right under its
  bottom edge at about the same depth (a laptop on a box).
- **external** (``objects_backend: external``) for every object: ``objects_external_command``
  makes a mesh from the object's crop and mask (:mod:`.external`), aligned like a catalogue
  candidate (scale around the height the mask shows).

Then the **human-aware completion** (:mod:`.completion`): where the raw motion sits or lies on
something no placed object carries, a ``support`` box of the right height under the body.

Outputs in ``out_dir`` (written into a temporary sibling folder, renamed into place at the end)::

    objects.json   {"frame": "world", "objects": [{id, label, label_source, [detector_label], source, catalogue_id,
                    catalogue_name, score, mask_iou, pose (4x4 object -> world), yaw_deg, scale,
                    size [w, d, h], centre [x, y, z], base_z, top_z, on, mesh, fit {...}}],
                    "meta": {...}}
    objNN.ply      one mesh per object, object frame (metres, z up, base on z = 0, centred on
                   x = y = 0, front +y); scale baked in, so ``pose`` is rigid
    overlay.jpg    every placed mesh's silhouette outline over the background plate

``mask_iou`` is the full-resolution IoU of the placed mesh's projection with the detect mask over
the visible pixels (those the person or a nearer object does not hide); null for supports (no
mask). ``score`` is the detector's score; for a support, the episode's length over 2 s (at most 1).
Pixels hidden by the person: where the segment stage's person masks (``segment/person/``, the
sibling of ``detect/``, or ``occlusion=`` a mask PNG) cover the pixel in at least
``objects_occlusion_fraction`` of the frames: the plate could not see there.
"""
from __future__ import annotations

import copy
import json
import logging
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.logging import get_logger
from scenemi import __version__
from scenemi.core.io.atomic import discard_dir, publish_dir, temp_dir_for, write_json
from scenemi.errors import InputError

from . import completion, extrude as ex, external as ext, retrieval as rt, walls
from .shapes import FreeSpace, Shape, from_item, from_mesh
from .silhouette import Camera, outline, render_silhouette, visible_iou

PRODUCER = "stages.objects"

#: Config keys of this stage and their defaults (plain keys of the workflow config).
DEFAULTS = {
    "objects_backend": "catalogue",          # catalogue | extrude | external
    "furniture": None,                       # library cache (.npz) or catalogue folder; None: the shipped one
    "objects_external_command": None,        # template, see stages.objects.external
    "objects_external_timeout_s": 600.0,
    "objects_external_format": "ply",
    "objects_external_up": "y",              # the generated mesh's up axis: y (glTF/OBJ) or z
    "objects_yaw_steps": rt.SEARCH["yaw_steps"],
    "objects_scale_bounds": list(rt.SEARCH["scale_bounds"]),
    "objects_collision_weight": rt.SEARCH["collision_weight"],
    "objects_near_kind_penalty": rt.SEARCH["near_kind_penalty"],
    "objects_refine_top": rt.SEARCH["refine_top"],
    "objects_max_candidates": rt.SEARCH["max_candidates"],
    "objects_render_max_side": rt.SEARCH["max_side"],
    "objects_min_iou": 0.25,
    "objects_occlusion_fraction": 0.9,
    "objects_support": True,
    "objects_walls": False,                  # the floor's far edge as upright slabs (.walls)
    "objects_chair_prior": True,             # Objectron's 3D chair box as a soft yaw prior
    "objects_yaw_prior_weight": 0.25,        # its weight (times its confidence) against the IoU
    "objects_yaw_prior_min_conf": 0.3,       # below it the box is as often turned front to back
    "objects_unknown_search": True,          # an unnamed object: a catalogue shape of any kind ...
    "objects_unknown_min_iou": 0.6,          # ... replaces its extruded block at this mask IoU ...
    "objects_unknown_margin": 0.1,           # ... and this much above the block's,
    "objects_unknown_scale_bounds": [0.8, 1.25],  # ... near its catalogue size
}
#: The world-scale evidence of the catalogue fits (:func:`scale_evidence`): at least this many
#: detector-named catalogue objects fitted at this mask IoU at least, none pinned at the search's
#: scale bounds (within this factor of them); a median scale off 1 by more than ``SCALE_WARN``
#: is logged as a warning.
SCALE_MIN_OBJECTS = 2
SCALE_MIN_IOU = 0.6
SCALE_PINNED = 1.02
SCALE_WARN = 0.05
#: ... and at least SCALE_MIN_OBJECTS of them within this fraction of their median: two fits that
#: disagree are of furniture not the catalogue's own (measured with the rendered rooms' items held
#: out: 0.87 and 0.78 in a right world, which would have set its stature to 1.82 m; in the rooms
#: furnished from the catalogue two fits agree within 1.1%, a third fitted as a near kind may not),
#: so they suggest nothing.
SCALE_AGREE = 0.05
#: Labels that are not objects of the scene.
DROP_LABELS = ("person",)
#: Resting on another object: at least this fraction of the pixels under the mask's bottom edge
#: belong to that object, whose depth there is within this distance of the bottom's depth.
ON_FRACTION = 0.5
ON_DEPTH_M = 0.2
#: Overlay: width at most, colours (BGR) per source.
OVERLAY_WIDTH = 1280
COLOURS = {"catalogue": (60, 200, 60), "extruded": (0, 165, 255), "external": (255, 160, 0),
           "support": (255, 0, 255), "wall": (200, 200, 200)}


# ----------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------

def options(cfg: dict | None) -> dict:
    """This stage's keys of ``cfg`` with their defaults filled in (other keys are ignored)."""
    cfg = dict(cfg or {})
    out = {k: cfg.get(k, v) for k, v in DEFAULTS.items()}
    if out["objects_backend"] not in ("catalogue", "extrude", "external"):
        raise InputError(None, f"config key 'objects_backend': {out['objects_backend']!r} is not one of "
                               "catalogue, extrude, external")
    if out["objects_backend"] == "external" and not out["objects_external_command"]:
        raise InputError(None, "config key 'objects_backend' is 'external' but 'objects_external_command' is not set")
    for key in ("objects_support", "objects_walls"):
        if isinstance(out[key], str):        # "--config objects_support=false" is a string
            out[key] = out[key].strip().lower() in ("1", "true", "yes", "on")
    lo, hi = [float(v) for v in out["objects_scale_bounds"]]
    if not 0 < lo <= 1 <= hi:
        raise InputError(None, f"config key 'objects_scale_bounds': {lo}, {hi} must bracket 1")
    return out


def read_detect(detect_dir: str | os.PathLike) -> dict:
    """``detect/objects.json`` with each object's mask loaded (``obj["mask_array"]``, bool)."""
    d = Path(detect_dir)
    p = d / "objects.json"
    if not p.is_file():
        raise InputError(p, "no such file (the detect stage's objects.json)")
    try:
        rec = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(p, f"not JSON ({exc})") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("objects"), list):
        raise InputError(p, "no 'objects' list")
    try:
        W, H = int(rec["width"]), int(rec["height"])
    except (KeyError, TypeError, ValueError):
        raise InputError(p, "'width' and 'height' (the image size) are missing") from None
    ids = set()
    for i, o in enumerate(rec["objects"]):
        if not isinstance(o, dict) or "id" not in o or "mask" not in o:
            raise InputError(p, f"object {i}: needs 'id' and 'mask'")
        if o["id"] in ids:
            raise InputError(p, f"object id {o['id']!r} twice")
        ids.add(o["id"])
        mp = d / o["mask"]
        m = cv2.imread(str(mp), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise InputError(mp, f"missing or unreadable mask of object {o['id']}")
        if m.shape != (H, W):
            raise InputError(mp, f"mask of object {o['id']} is {m.shape[1]}x{m.shape[0]}, objects.json says {W}x{H}")
        o["mask_array"] = m > 127
    return rec


def read_depth(depth_npz, shape: tuple[int, int], log) -> np.ndarray | None:
    """The depth map (H, W) float (NaN unknown), resized (nearest) to ``shape`` if it differs."""
    if depth_npz is None:
        return None
    p = Path(depth_npz)
    if not p.is_file():
        raise InputError(p, "no such file (the depth stage's depth.npz)")
    try:
        with np.load(p, allow_pickle=False) as z:
            depth = np.asarray(z["depth"], np.float32)
    except KeyError:
        raise InputError(p, "no 'depth' array") from None
    except Exception as exc:
        raise InputError(p, f"not a readable .npz ({type(exc).__name__}: {exc})") from None
    if depth.ndim != 2:
        raise InputError(p, f"depth has shape {depth.shape}, want (H, W)")
    if depth.shape != tuple(shape):
        log.warning("depth is %dx%d, the detect image %dx%d: resized (nearest)", depth.shape[1], depth.shape[0],
                    shape[1], shape[0])
        depth = cv2.resize(depth, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    return depth


def read_camera(camera_json, width: int, height: int, log) -> Camera:
    """The camera of the background plate at the detect image's size (a moving camera: frame 0)."""
    from stages.geometry import scale_intrinsics

    p = Path(camera_json)
    if not p.is_file():
        raise InputError(p, "no such file (the calibrate stage's camera.json)")
    try:
        rec = json.loads(p.read_text())
        K = np.asarray(rec["K"], float).reshape(3, 3)
        M = np.asarray(rec["cam2world"], float)
        cw, ch = int(rec["width"]), int(rec["height"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(p, f"needs K, cam2world, width, height ({type(exc).__name__}: {exc})") from None
    if M.ndim == 3:
        if not rec.get("static", False):
            log.info("moving camera: the objects are placed with the first frame's pose (detect's image is frame 0)")
        M = M[0]
    if M.shape != (4, 4) or not np.isfinite(M).all() or not np.isfinite(K).all():
        raise InputError(p, "cam2world must be a 4x4 (or one per frame) and K a finite 3x3")
    if (cw, ch) != (width, height):
        K = scale_intrinsics(K, (cw, ch), (width, height))
    return Camera(K, M, width, height)


def person_occlusion(segment_dir: Path, shape: tuple[int, int], fraction: float, max_frames: int = 60):
    """Pixels the person covers in at least ``fraction`` of the frames (``segment/person/*.png``,
    at most ``max_frames`` evenly spaced), dilated by 0.5% of the image: where the background
    plate never saw the scene. None without person masks."""
    files = sorted((segment_dir / "person").glob("*.png")) if segment_dir is not None else []
    if not files:
        return None
    idx = np.unique(np.linspace(0, len(files) - 1, min(max_frames, len(files))).round().astype(int))
    acc = np.zeros(shape, np.float32)
    n = 0
    for i in idx:
        m = cv2.imread(str(files[i]), cv2.IMREAD_GRAYSCALE)
        if m is None:
            continue
        if m.shape != tuple(shape):
            m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        acc += m > 127
        n += 1
    if n == 0:
        return None
    occ = (acc >= fraction * n).astype(np.uint8)
    r = max(1, round(0.005 * max(shape)))
    return cv2.dilate(occ, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0


# ----------------------------------------------------------------------------------------------
# Object order, occlusion between objects, what an object stands on
# ----------------------------------------------------------------------------------------------

def _bottom_row(mask: np.ndarray) -> int:
    rows = np.flatnonzero(mask.any(1))
    return int(rows[-1]) if len(rows) else -1


def _median_depth(mask: np.ndarray, depth: np.ndarray | None) -> float | None:
    if depth is None:
        return None
    v = depth[mask]
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else None


def resting_on(objs: list[dict], depth: np.ndarray | None) -> dict:
    """``{id: id of the object it may rest on}`` for the objects without a catalogue kind whose
    bottom edge sits on another object's mask (``ON_FRACTION`` of the pixels right under it) at
    about the same depth (``ON_DEPTH_M``; no depth map: the masks alone). The image cannot tell
    resting on from hidden behind; :func:`_lands_on` checks it once the one below is placed."""
    out = {}
    H = objs[0]["mask_array"].shape[0] if objs else 0
    for a in objs:
        if rt.catalogue_kind(a.get("label")) is not None:
            continue                                    # furniture stands on the floor
        m = a["mask_array"]
        cols = np.flatnonzero(m.any(0))
        if len(cols) == 0:
            continue
        bottom = H - 1 - np.argmax(m[::-1, cols], axis=0)              # lowest row of each column
        below = np.minimum(bottom[None] + np.arange(1, 4)[:, None], H - 1)   # 3 rows under it
        best, frac = None, 0.0
        for b in objs:
            if b is a:
                continue
            hit = b["mask_array"][below, cols[None]]
            f = float(hit.mean())
            if f > frac:
                best, frac = b, f
        if best is None or frac < ON_FRACTION:
            continue
        if _behind(m, best["mask_array"], cols, bottom):
            continue                                    # its bottom is hidden by the other's top edge
        if depth is not None:
            da = depth[bottom, cols]
            db = depth[below[-1], cols]
            ok = np.isfinite(da) & np.isfinite(db)
            if ok.sum() >= 3 and abs(float(np.median(da[ok] - db[ok]))) > ON_DEPTH_M:
                continue                                # in front of it, not on it
        out[a["id"]] = best["id"]
    return out


def _behind(a: np.ndarray, b: np.ndarray, cols: np.ndarray, bottom: np.ndarray) -> bool:
    """Whether ``a``'s bottom edge is ``b``'s top outline (``a`` stands behind ``b``, which hides
    its base) rather than inside ``b``'s top face (``a`` rests on it): beside ``a``, just left
    and right of it, ``b``'s top row is at ``a``'s bottom row, not above it. Undecided (False)
    where ``b`` does not show beside ``a``."""
    H, W = b.shape
    c0, c1 = int(cols.min()), int(cols.max())
    w = max(3, (c1 - c0) // 4)
    flank = np.concatenate([np.arange(c0 - w, c0 - 2), np.arange(c1 + 3, c1 + w + 1)])
    flank = flank[(flank >= 0) & (flank < W)]
    flank = flank[b[:, flank].any(0)] if len(flank) else flank
    if len(flank) < 2:
        return False
    top_b = np.argmax(b[:, flank], axis=0)
    return bool(np.median(top_b) >= np.median(bottom) - 1)


def _order(objs: list[dict], on: dict) -> list[dict]:
    """Objects on the floor first, then those resting on one already placed (cycles: the floor)."""
    done, order = set(), []
    pending = list(objs)
    while pending:
        nxt = [o for o in pending if on.get(o["id"]) is None or on[o["id"]] in done]
        if not nxt:                                     # a cycle: break it
            for o in pending:
                on.pop(o["id"], None)
            nxt = pending
        for o in nxt:
            order.append(o)
            done.add(o["id"])
        pending = [o for o in pending if o["id"] not in done]
    return order


def _lands_on(cam: Camera, mask: np.ndarray, below: dict, top: float, tol: float = 0.1) -> bool:
    """Whether ``mask``'s bottom edge, cast onto the plane ``z = top``, lands on the placed object
    ``below`` (at least half of it within its footprint, ``tol`` metres of slack). An object
    resting on another meets it there; one hidden behind it lands beyond its far side."""
    pts, _ = rt.contact_points(cam, mask, None, top)
    if len(pts) == 0:
        return False
    M = np.asarray(below["pose"], float)
    q = (pts[:, :2] - M[:2, 3]) @ M[:2, :2]                # world -> the object's frame (rigid)
    w, d, _ = below["size"]
    inside = (np.abs(q[:, 0]) <= w / 2 + tol) & (np.abs(q[:, 1]) <= d / 2 + tol)
    return bool(inside.mean() >= 0.5)


def hidden_for(obj: dict, objs: list[dict], person: np.ndarray | None) -> np.ndarray | None:
    """The pixels not held against ``obj``'s fit: the person's, and those of every object whose
    mask reaches lower in the image (nearer, for objects on the floor)."""
    m = obj["mask_array"]
    hid = None if person is None else person.copy()
    b = _bottom_row(m)
    for o in objs:
        if o is obj or _bottom_row(o["mask_array"]) <= b:
            continue
        hid = o["mask_array"].copy() if hid is None else (hid | o["mask_array"])
    if hid is not None:
        hid &= ~m
    return hid


# ----------------------------------------------------------------------------------------------
# The stage
# ----------------------------------------------------------------------------------------------

def _full_iou(cam: Camera, shape: Shape, params, base_z: float, mask: np.ndarray, hidden) -> tuple[float, np.ndarray]:
    V = rt.place(shape.vertices, params, base_z)
    sil = render_silhouette(cam, V, shape.faces, cull=False)
    return visible_iou(sil, mask, hidden), sil


def _record(obj_id: str, label: str, source: str, shape: Shape, params, base_z: float, **extra) -> dict:
    yaw, x, y, ls = [float(v) for v in params]
    s = math.exp(ls)
    V = shape.vertices * s
    M = rt.pose_matrix(yaw, x, y, base_z)
    W = V @ M[:3, :3].T + M[:3, 3]
    size = (V.max(0) - V.min(0)).tolist()
    rec = {"id": obj_id, "label": label, "source": source, "catalogue_id": shape.catalogue_id,
           "catalogue_name": shape.name or None, "score": None, "mask_iou": None,
           "pose": [[round(float(v), 6) for v in row] for row in M],
           "yaw_deg": round(math.degrees((yaw + math.pi) % (2 * math.pi) - math.pi), 3), "scale": round(s, 4),
           "size": [round(v, 4) for v in size], "centre": [round(float(v), 4) for v in (W.min(0) + W.max(0)) / 2],
           "base_z": round(float(base_z), 4), "top_z": round(float(W[:, 2].max()), 4), "mesh": f"{obj_id}.ply"}
    rec.update(extra)
    return rec


def _top_of(rec: dict, shape: Shape) -> float:
    """Height of the surface an object offers to what rests on it (world z)."""
    if shape.top_height is not None:
        return rec["base_z"] + shape.top_height * rec["scale"]
    return rec["top_z"]


def _write_mesh(path: Path, shape: Shape, scale: float) -> None:
    import trimesh

    m = trimesh.Trimesh(shape.vertices * scale, shape.faces, process=False)
    m.export(str(path), file_type="ply")


def _load_library(opt: dict, library, log):
    if library is not None:
        return library
    from scenemi.data.rooms import SHIPPED_CATALOGUE, FurnitureLibrary

    path = opt["furniture"] or SHIPPED_CATALOGUE

    t0 = time.perf_counter()
    lib = FurnitureLibrary.open(path)
    log.info("furniture catalogue %s: %d items (%.1f s)", path, len(lib), time.perf_counter() - t0)
    return lib


def scale_evidence(records: list[dict], body_height_m: float | None, scale_bounds, log=None) -> dict:
    """What the catalogue fits say about the world's scale. Every catalogue item has its real size,
    and the search scales it (``scale``) to match its mask in this world, whose metric scale comes
    from the person (``subject_height_m`` or BlazePose's own size, about 1.6 m for everyone). If
    the world is k times too large, the furniture fits at about k times its size. Only objects a
    detector named count (an unnamed one's kind is the search's guess; one renamed by a near
    kind still counts: a detector saw a seat there), fitted well (mask IoU at
    least ``SCALE_MIN_IOU``: a poor fit's scale says nothing), and none whose scale sits at the
    search's bounds. At least ``SCALE_MIN_OBJECTS`` of them must agree, within ``SCALE_AGREE`` of
    their median: furniture that is not the catalogue's own fits at scales that scatter, and says
    nothing about the world. Returns ``{"objects", "scales", "median_scale", "agreeing",
    "body_height_m", "suggested_subject_height_m", "disagrees"}`` (the suggestion None without
    agreeing evidence, the median None with fewer than two objects; ``disagrees``: agreeing fits
    whose median is more than ``SCALE_WARN`` off 1). Not applied: the
    stature is the world's scale; this tells the user when the two disagree
    (:mod:`pipeline.world_scale` acts on it)."""
    lo, hi = (float(v) for v in scale_bounds)
    scales = [float(r["scale"]) for r in records
              if r["source"] == "catalogue" and (r.get("label_source") != "retrieval" or r.get("detector_label"))
              and float(r.get("mask_iou") or 0.0) >= SCALE_MIN_IOU
              and lo * SCALE_PINNED < float(r["scale"]) < hi / SCALE_PINNED]
    out = {"objects": len(scales), "scales": [round(v, 4) for v in scales], "median_scale": None,
           "agreeing": 0, "body_height_m": None if body_height_m is None else round(float(body_height_m), 4),
           "suggested_subject_height_m": None, "disagrees": False}
    if len(scales) < SCALE_MIN_OBJECTS:
        return out
    k = float(np.median(scales))
    out["median_scale"] = round(k, 4)
    out["agreeing"] = int(sum(abs(v / k - 1.0) <= SCALE_AGREE for v in scales))
    if out["agreeing"] < SCALE_MIN_OBJECTS:
        if log is not None:
            log.info("the %d catalogue fits disagree about the world's scale (%s): no evidence either way (furniture "
                     "not the catalogue's own?)", len(scales), ", ".join(f"{v:.2f}" for v in scales))
        return out
    out["disagrees"] = abs(k - 1.0) > SCALE_WARN
    if body_height_m is not None:
        out["suggested_subject_height_m"] = round(float(body_height_m) / k, 3)
    if log is not None and out["disagrees"]:
        log.warning("the %d catalogue objects fit at a median %.2f times their real size: the world (its scale "
                    "from the person%s) may be %d%% too %s%s%s", len(scales), k,
                    "" if body_height_m is None else f", {body_height_m:.2f} m tall", round(100 * abs(k - 1.0)),
                    "large" if k > 1 else "small",
                    "" if body_height_m is None else
                    f"; a person of {body_height_m / k:.2f} m would agree with them (config subject_height_m)",
                    # measured with the rendered rooms' own items held out: a catalogue item of
                    # another size fits at another scale (a right world called 18% too small)
                    "; this holds only if the furniture is the catalogue's own, not just of its kinds")
    return out


def _free_space(motion_npz, log):
    """(motion or None, FreeSpace or None)."""
    if motion_npz is None:
        return None, None
    from scenemi.core.motion import load_motion

    motion = load_motion(motion_npz)
    if motion.meta.get("frame", "world") != "world":
        raise InputError(motion_npz, f"the motion is in the {motion.meta.get('frame')!r} frame; this stage needs "
                                     "the world frame (hmr/motion_raw.npz)")
    if not np.any(motion.valid):
        log.warning("%s: no valid frame: no body free space, no support", motion_npz)
        return None, None
    t0 = time.perf_counter()
    free = FreeSpace.from_motion(motion)
    log.info("body free space: %d voxels of %.0f cm from %s (%.2f s)", free.n_voxels, 100 * free.voxel,
             Path(motion_npz).name, time.perf_counter() - t0)
    return motion, free


def run(detect_dir: str | os.PathLike, depth_npz: str | os.PathLike | None, camera_json: str | os.PathLike,
        motion_npz: str | os.PathLike | None, out_dir: str | os.PathLike, cfg: dict | None = None,
        log: logging.Logger | None = None, *, background: str | os.PathLike | None = None,
        occlusion: str | os.PathLike | None = None, library=None) -> dict:
    """Meshes for the detected objects, placed in the world; see the module doc.

    Args:
        detect_dir: the detect stage's folder (``objects.json`` + masks).
        depth_npz: ``depth/depth.npz`` (None: no depth; contacts and front planes only).
        camera_json: ``camera/camera.json``.
        motion_npz: ``hmr/motion_raw.npz`` (None: no collision test, no completion).
        out_dir: the ``objects/`` folder to write (atomically).
        cfg: the workflow config or part of it (the ``objects_*`` keys of :data:`DEFAULTS`).
        log: a logger (default: ``stages.objects``).
        background: the background plate (default: ``segment/background.jpg`` beside ``detect/``).
        occlusion: a mask PNG of the pixels the person hides (default: from ``segment/person/``).
        library: a :class:`~scenemi.data.rooms.FurnitureLibrary` (instead of ``furniture``).
    Returns the ``objects.json`` record.
    """
    log = log or get_logger(PRODUCER)
    opt = options(cfg)
    t_start = time.perf_counter()
    detect_dir, out_dir = Path(detect_dir), Path(out_dir)
    det = read_detect(detect_dir)
    W, H = int(det["width"]), int(det["height"])
    cam = read_camera(camera_json, W, H, log)
    depth = read_depth(depth_npz, (H, W), log)
    objs = [o for o in det["objects"] if str(o.get("label", "unknown")).lower() not in DROP_LABELS]
    dropped = len(det["objects"]) - len(objs)
    video_dir = detect_dir.resolve().parent
    bg_path = Path(background) if background is not None else video_dir / "segment" / "background.jpg"
    if det.get("image") == "frame 0":   # a moving camera: detect looked at frame 0, not the plate
        bg_path = video_dir / "frames" / "000000.jpg"
    plate = cv2.imread(str(bg_path), cv2.IMREAD_COLOR) if bg_path.is_file() else None
    if background is not None and plate is None:
        raise InputError(bg_path, "missing or unreadable background plate")
    if plate is not None and plate.shape[:2] != (H, W):
        plate = cv2.resize(plate, (W, H), interpolation=cv2.INTER_AREA)
    if occlusion is not None:
        om = cv2.imread(str(occlusion), cv2.IMREAD_GRAYSCALE)
        if om is None:
            raise InputError(occlusion, "missing or unreadable occlusion mask")
        person = cv2.resize(om, (W, H), interpolation=cv2.INTER_NEAREST) > 127
    else:
        person = person_occlusion(video_dir / "segment", (H, W), float(opt["objects_occlusion_fraction"]))
    motion, free = _free_space(motion_npz, log)
    backend = opt["objects_backend"]
    lib = _load_library(opt, library, log) if backend == "catalogue" else None
    shapes = [from_item(it) for it in lib] if lib is not None else []
    if backend == "catalogue" and not shapes:
        log.warning("the furniture catalogue (config key furniture) is empty: every object is extruded")
    if plate is None and backend == "external":
        raise InputError(bg_path, "the external backend needs the background plate (its crops)")
    log.info("objects: %d detected%s, backend %s, person-hidden pixels: %s", len(objs),
             f" ({dropped} person dropped)" if dropped else "", backend,
             "none" if person is None else f"{int(person.sum())}")
    if not objs:
        log.info("no objects detected: objects.json gets an empty list")

    search_kw = dict(yaw_steps=int(opt["objects_yaw_steps"]), scale_bounds=tuple(float(v) for v in opt["objects_scale_bounds"]))
    tmp = temp_dir_for(out_dir)
    scratch = None
    try:
        on = resting_on(objs, depth)
        order = _order(objs, on)
        by_id = {str(o["id"]): o for o in objs}
        records, placed, skipped = {}, {}, []
        for k, o in enumerate(order, start=1):
            oid, label = str(o["id"]), str(o.get("label", "unknown"))
            mask = o["mask_array"]
            hidden = hidden_for(o, objs, person)
            base_z, base_on = 0.0, None
            if on.get(oid) in placed:
                top = _top_of(records[on[oid]], placed[on[oid]][0])
                if _lands_on(cam, mask, records[on[oid]], top):
                    base_on, base_z = on[oid], top
                    if hidden is not None:      # what carries it does not hide its contact
                        hidden &= ~by_id[base_on]["mask_array"]
                else:
                    log.info("%s %s: its bottom edge meets %s in the image but lands beyond its top: on the floor",
                             oid, label, on[oid])
            t0 = time.perf_counter()
            kind = rt.catalogue_kind(label)
            try:
                if backend == "external":
                    if scratch is None:
                        scratch = Path(tempfile.mkdtemp(prefix="scenemi-objects-"))
                    rec, shape, params = _external(o, oid, label, mask, hidden, cam, depth, free, plate, base_z,
                                                   opt, search_kw, scratch, log)
                elif kind is not None and shapes:
                    rec, shape, params = _catalogue(o, oid, label, kind, mask, hidden, cam, depth, free, shapes,
                                                    base_z, opt, search_kw, log, plate=plate)
                elif label == "unknown" and shapes and opt["objects_unknown_search"]:
                    rec, shape, params = _unknown(o, oid, mask, hidden, cam, depth, free, shapes, base_z, opt,
                                                  search_kw, log, plate)
                else:
                    rec, shape, params = _extruded(oid, label, kind, mask, hidden, cam, depth, base_z)
            except InputError:
                raise                       # bad input or a failed external command: the user must know
            except (ValueError, np.linalg.LinAlgError) as exc:
                log.warning("[%d/%d] %s %s: skipped (%s)", k, len(order), oid, label, exc)
                skipped.append({"id": oid, "label": label, "reason": str(exc)})
                continue
            iou, _ = _full_iou(cam, shape, params, base_z, mask, hidden)
            rec.update(score=None if o.get("score") is None else float(o["score"]), mask_iou=round(float(iou), 4),
                       label_source="retrieval" if rec["label"] != label else o.get("label_source"), on=base_on)
            rec["fit"]["seconds"] = round(time.perf_counter() - t0, 3)
            records[oid], placed[oid] = rec, (shape, float(math.exp(params[3])))
            log.info("[%d/%d] %s %s: %s%s yaw %.1f deg, scale %.2f, size %s m, mask IoU %.3f%s (%.2f s)", k,
                     len(order), oid, label, rec["source"],
                     f" {shape.catalogue_id} ({shape.name})" if shape.catalogue_id else "", rec["yaw_deg"],
                     rec["scale"], "x".join(f"{v:.2f}" for v in rec["size"]), iou,
                     f", on {base_on} at z {base_z:.2f}" if base_on else "", rec["fit"]["seconds"])

        # --- human-aware completion --------------------------------------------------------
        supports_meta = []
        if motion is not None and opt["objects_support"]:
            from scenemi.core.body import BodyModel

            sups = completion.find_supports(motion, BodyModel.load())
            n = 1 + max([int(s[3:]) for s in records if s[:3] == "obj" and s[3:].isdigit()]
                        + [int(str(o["id"])[3:]) for o in det["objects"]
                           if str(o["id"])[:3] == "obj" and str(o["id"])[3:].isdigit()] + [-1])
            for sup in sups:
                by = completion.is_supported(sup, list(records.values()))
                meta = {k2: sup[k2] for k2 in ("type", "frames", "top", "centre", "height_from")}
                if by is not None:
                    log.info("support (%s, frames %d-%d, top %.2f m): carried by %s", sup["type"], *sup["frames"],
                             sup["top"], by)
                    supports_meta.append({**meta, "carried_by": by})
                    continue
                sid = f"obj{n:02d}"
                n += 1
                shape, params = completion.support_shape(sup, sid)
                dur = (sup["frames"][1] - sup["frames"][0] + 1) / float(motion.fps)
                rec = _record(sid, "support", "support", shape, params, 0.0,
                              fit={"support": {**meta, "yaw_deg": round(math.degrees(sup["yaw"]), 2)}})
                rec.update(score=round(min(1.0, dur / 2.0), 3), label_source="motion", on=None)
                records[sid], placed[sid] = rec, (shape, 1.0)
                supports_meta.append({**meta, "added": sid})
                log.info("support (%s, frames %d-%d): no object carries it: added %s, %.2fx%.2f m, top %.2f m",
                         sup["type"], *sup["frames"], sid, sup["size"][0], sup["size"][1], sup["top"])

        # --- walls: the floor's far edge ---------------------------------------------------------
        walls_meta = []
        if opt["objects_walls"]:
            joints = None if motion is None else np.asarray(motion.joints)[np.asarray(motion.valid, bool)]
            for k, foot in enumerate(walls.walls_of_floor(det.get("floor") or {}, cam, joints)):
                meta = {"line": k, "columns": foot["columns"]}
                if "dropped" in foot:
                    log.info("wall %d (far-edge line of %d columns): dropped: %s", k, foot["columns"], foot["dropped"])
                    walls_meta.append({**meta, "dropped": foot["dropped"]})
                    continue
                wid = f"wall{k}"
                shape, params = walls.wall_shape(foot, wid)
                rec = _record(wid, "wall", "wall", shape, params, 0.0,
                              fit={"wall": {"foot": [[round(float(v), 4) for v in foot[e]] for e in ("p0", "p1")],
                                            "normal": [round(float(v), 4) for v in foot["normal"]],
                                            "pushed_m": foot["pushed_m"]}})
                rec.update(score=foot["score"], label_source="far edge", on=None)
                records[wid], placed[wid] = rec, (shape, 1.0)
                walls_meta.append({**meta, "added": wid, "pushed_m": foot["pushed_m"]})
                log.info("wall %d: %s, %.2f m long, %.2f m from the camera%s", k, wid, rec["size"][0],
                         float(np.dot(cam.centre[:2] - foot["p0"], foot["normal"])),
                         f", moved back {foot['pushed_m']:.2f} m behind the raw body" if foot["pushed_m"] else "")

        world_scale = scale_evidence(list(records.values()), None if motion is None else motion.skeleton.height(),
                                     opt["objects_scale_bounds"], log)

        # --- outputs -------------------------------------------------------------------------
        ordered = [records[str(o["id"])] for o in det["objects"] if str(o["id"]) in records] + \
                  [r for r in records.values() if r["source"] in ("support", "wall")]
        for r in ordered:
            shape, s = placed[r["id"]]
            _write_mesh(tmp / r["mesh"], shape, s)
        _overlay(tmp / "overlay.jpg", plate, cam, ordered, placed, objs, H, W)
        result = {
            "frame": "world",
            "objects": ordered,
            "meta": {"producer": PRODUCER, "version": __version__, "units": "m",
                     "frame": "world (z up, floor z = 0); pose: object frame -> world; meshes in the object frame "
                              "(base on z = 0, centred on x = y = 0, front +y)",
                     "backend": backend, "n_detected": len(det["objects"]), "n_dropped": dropped,
                     "world_scale": world_scale,
                     "n_objects": len(ordered), "skipped": skipped, "supports": supports_meta, "walls": walls_meta,
                     "catalogue": None if lib is None else {"path": str(opt["furniture"] or "shipped"),
                                                            "items": len(lib), "fingerprint": lib.fingerprint},
                     "image": {"width": W, "height": H, "background": str(bg_path) if plate is not None else None},
                     "person_hidden_px": None if person is None else int(person.sum()),
                     "motion": None if motion_npz is None else str(motion_npz),
                     "options": {k: v for k, v in opt.items()},
                     "seconds": round(time.perf_counter() - t_start, 2)},
        }
        write_json(tmp / "objects.json", result)
        publish_dir(tmp, out_dir)
    except BaseException:
        discard_dir(tmp, out_dir)
        raise
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    log.info("objects: %d placed (%s), %d skipped, in %.1f s", len(ordered),
             ", ".join(f"{sum(r['source'] == s for r in ordered)} {s}" for s in ("catalogue", "extruded", "external",
                                                                                 "support", "wall")
                       if any(r["source"] == s for r in ordered)) or "none", len(skipped), result["meta"]["seconds"])
    return result


_CHAIR_MODEL: list = []        # Objectron's chair box model, loaded once per process


def chair_yaw_prior(plate_bgr, mask: np.ndarray, box, cam, opt: dict, oid: str, log) -> tuple[dict | None, tuple | None]:
    """Objectron's 3D box of a chair (:mod:`stages.detect.objectron3d`) as a world yaw: (record,
    (yaw rad, weight) or None when its confidence is under ``objects_yaw_prior_min_conf``).
    A missing or broken model gives no prior and a warning, not a failed stage."""
    from stages.detect.objectron3d import ChairBox3D, fit_upright

    try:
        if not _CHAIR_MODEL:
            _CHAIR_MODEL.append(ChairBox3D())
        if box is None:
            ys, xs = np.nonzero(mask)
            box = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
        kp, pres = _CHAIR_MODEL[0].box_keypoints(cv2.cvtColor(plate_bgr, cv2.COLOR_BGR2RGB), box)
        f = fit_upright(kp, cam.K, cam.cam2world, score=pres)
    except (InputError, ValueError) as exc:
        log.warning("%s: no chair yaw prior (%s)", oid, exc)
        return None, None
    rec = {"yaw_deg": round(float(f.yaw_deg), 2), "confidence": round(float(f.confidence), 3),
           "presence": round(float(pres), 4), "rms_px": round(float(f.rms_px), 2),
           "used": bool(f.confidence >= float(opt["objects_yaw_prior_min_conf"]))}
    prior = (math.radians(f.yaw_deg), float(opt["objects_yaw_prior_weight"]) * float(f.confidence)) if rec["used"] else None
    return rec, prior


def _catalogue(o, oid, label, kind, mask, hidden, cam, depth, free, shapes, base_z, opt, search_kw, log, plate=None,
               block=None):
    """The catalogue fit of one object, or its extruded block when there is none (``block``: that
    block already made, as (record, shape, params); its record is copied, not changed)."""
    def fallback():
        if block is None:
            return _extruded(oid, label, kind, mask, hidden, cam, depth, base_z)
        return copy.deepcopy(block[0]), block[1], block[2]

    try:
        target = rt.make_target(cam, mask, hidden, depth, free, base_z=base_z,
                                max_side=int(opt["objects_render_max_side"]),
                                collision_weight=float(opt["objects_collision_weight"]), plate=plate)
    except ValueError as exc:                   # too small at the search resolution, no contact
        log.info("%s %s: no silhouette search (%s): extruded instead", oid, label, exc)
        rec, shape, params = fallback()
        rec["fit"]["fallback_from_catalogue"] = str(exc)
        return rec, shape, params
    prior_rec = None
    if kind in ("chair", "armchair") and plate is not None and opt["objects_chair_prior"]:
        prior_rec, target.yaw_prior = chair_yaw_prior(plate, mask, o.get("box"), cam, opt, oid, log)
    best, ranking = rt.retrieve(target, shapes, kind, refine_top=int(opt["objects_refine_top"]),
                                near_kind_penalty=float(opt["objects_near_kind_penalty"]),
                                max_candidates=int(opt["objects_max_candidates"]), **search_kw)
    if best is None or best.iou < float(opt["objects_min_iou"]):
        why = "no catalogue item of that kind" if best is None else \
            f"best catalogue fit {best.shape.id} has IoU {best.iou:.2f} < objects_min_iou"
        log.info("%s %s: %s: extruded instead", oid, label, why)
        rec, shape, params = fallback()
        rec["fit"]["fallback_from_catalogue"] = why
        return rec, shape, params
    fit = {"method": "silhouette", "score": round(float(best.score), 4), "search_iou": round(float(best.iou), 4),
           "collision": round(float(best.collision), 4), "evals": best.evals, "search_seconds": round(best.seconds, 3),
           "ms_per_eval": round(1e3 * best.seconds / max(best.evals, 1), 3), "contact": target.contact_method,
           "trusted_sides": [s for s, t in zip(("left", "right", "top", "bottom"), target.trusted) if t],
           "kind": kind, "ranking": ranking[:5], "yaw_prior": prior_rec, "shading": best.shading}
    # the kind that fits names the object: an unnamed one's (ANY_KIND), or a near kind that fits
    # clearly better (its score carries the near-kind penalty): the detectors cannot tell seats
    # apart (Objectron calls a sofa "Chair")
    named = label if best.shape.kind == kind else best.shape.kind
    rec = _record(oid, named, "catalogue", best.shape, best.params, base_z, fit=fit)
    if named != label and kind != rt.ANY_KIND:
        rec["detector_label"] = label
    return rec, best.shape, best.params


def _unknown(o, oid, mask, hidden, cam, depth, free, shapes, base_z, opt, search_kw, log, plate=None):
    """An object no detector named (a region standing on the floor): its extruded block, unless a
    catalogue shape of any kind fits the mask at least ``objects_unknown_min_iou`` and
    ``objects_unknown_margin`` better than the block (full-resolution mask IoU); then that shape,
    labelled with its kind. Only a region that detect's floor-lines test found standing is
    searched, and not one cut by the picture's edge: a mask with an open side fits nearly anything
    (a chair at IoU 0.89 on a floor patch at the bottom of scene_side)."""
    rec, shape, params = _extruded(oid, "unknown", None, mask, hidden, cam, depth, base_z)
    if o.get("touches_frame"):
        rec["fit"]["unknown_search"] = {"skipped": "the region touches the picture's edge"}
        return rec, shape, params
    if o.get("floor_lines") != "standing":
        # a shape of furniture needs evidence that something stands there: the detect stage's
        # floor-lines test found the region's own upright or crossing edges. Undecided regions
        # (too few lines) were all false on the rendered clips (pan's cloud-floor patches became
        # a bedside table, two of scene_side's an armchair), the real ones all "standing"
        rec["fit"]["unknown_search"] = {"skipped": f"no evidence that it stands (floor lines: {o.get('floor_lines')})"}
        return rec, shape, params
    block_iou, _ = _full_iou(cam, shape, params, base_z, mask, hidden)
    # a shape of a guessed kind explains the object only near its real size: false objects (floor
    # patches) took an armchair or a chair at the search's 0.7 bound on scene_side and pan
    near = {**search_kw, "scale_bounds": tuple(float(v) for v in opt["objects_unknown_scale_bounds"])}
    crec, cshape, cparams = _catalogue(o, oid, "unknown", rt.ANY_KIND, mask, hidden, cam, depth, free, shapes,
                                       base_z, opt, near, log, plate=plate, block=(rec, shape, params))
    if crec["source"] != "catalogue":
        rec["fit"]["unknown_search"] = {"skipped": crec["fit"].get("fallback_from_catalogue")}
        return rec, shape, params
    iou, _ = _full_iou(cam, cshape, cparams, base_z, mask, hidden)
    taken = iou >= float(opt["objects_unknown_min_iou"]) and iou >= block_iou + float(opt["objects_unknown_margin"])
    verdict = {"catalogue_id": cshape.catalogue_id, "kind": cshape.kind, "mask_iou": round(float(iou), 4),
               "block_mask_iou": round(float(block_iou), 4), "taken": bool(taken)}
    log.info("%s unknown: best catalogue shape of any kind %s (%s) at mask IoU %.3f, the extruded block %.3f: %s",
             oid, cshape.catalogue_id, cshape.kind, iou, block_iou, "taken" if taken else "the block kept")
    if not taken:
        rec["fit"]["unknown_search"] = verdict
        return rec, shape, params
    crec["fit"]["unknown_search"] = verdict
    return crec, cshape, cparams


def _extruded(oid, label, kind, mask, hidden, cam, depth, base_z):
    blocked = rt.blocked_pixels(mask.shape, hidden, 2)
    shape, params, info = ex.extrude(cam, mask, depth, shape_id=oid, kind=kind or "other", base_z=base_z,
                                     blocked=blocked)
    rec = _record(oid, label, "extruded", shape, params, base_z, fit={"method": "extrusion", **info})
    return rec, shape, params


def _external(o, oid, label, mask, hidden, cam, depth, free, plate, base_z, opt, search_kw, scratch, log):
    box = o.get("box")
    if box is None:
        ys, xs = np.nonzero(mask)
        box = [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]
    mesh = ext.generate_mesh(opt["objects_external_command"], plate, mask, box, oid, label, scratch / oid,
                             timeout_s=float(opt["objects_external_timeout_s"]),
                             fmt=opt["objects_external_format"], log=log)
    # metric height from the mask lifted onto the floor (a generated mesh has no size of its own)
    try:
        lift = ex.lift_mask(cam, mask, depth, base_z=base_z, blocked=rt.blocked_pixels(mask.shape, hidden, 2))
        height = max(float(np.percentile(lift["points"][:, 2], 99)) - base_z, 0.05)
    except ValueError:
        height = 1.0
    try:
        shape = from_mesh(mesh, oid, kind=rt.catalogue_kind(label) or "other", up=opt["objects_external_up"],
                          height=height)
    except ValueError as exc:
        raise ext.ExternalMeshError(None, f"object {oid}: unusable mesh from the external command: {exc}") from None
    target = rt.make_target(cam, mask, hidden, depth, free, base_z=base_z,
                            max_side=int(opt["objects_render_max_side"]),
                            collision_weight=float(opt["objects_collision_weight"]), plate=plate)
    fit_ = rt.align(target, shape, **search_kw)
    fit = {"method": "silhouette", "score": round(float(fit_.score), 4), "search_iou": round(float(fit_.iou), 4),
           "collision": round(float(fit_.collision), 4), "evals": fit_.evals, "search_seconds": round(fit_.seconds, 3),
           "contact": target.contact_method, "height_from_mask": round(height, 4),
           "mesh_faces": int(len(shape.faces)), "shading": fit_.shading}
    rec = _record(oid, label, "external", shape, fit_.params, base_z, fit=fit)
    return rec, shape, fit_.params


def _overlay(path: Path, plate, cam: Camera, records, placed, objs, H: int, W: int) -> None:
    """Every placed mesh's silhouette outline (colour by source) and each detect mask's outline
    (thin white) over the plate (grey when there is none)."""
    img = plate.copy() if plate is not None else np.full((H, W, 3), 96, np.uint8)
    th = max(1, round(max(H, W) / 640))
    used = []                                   # label rectangles drawn so far (no overprinting)
    for o in objs:
        cv2.drawContours(img, outline(o["mask_array"]), -1, (255, 255, 255), 1, cv2.LINE_AA)
    for r in records:
        shape, s = placed[r["id"]]
        M = np.asarray(r["pose"])
        V = (shape.vertices * s) @ M[:3, :3].T + M[:3, 3]
        sil = render_silhouette(cam, V, shape.faces, cull=False)
        col = COLOURS.get(r["source"], (0, 255, 255))
        cnt = outline(sil)
        cv2.drawContours(img, cnt, -1, col, th + 1, cv2.LINE_AA)
        if cnt:
            x, y, _, _ = cv2.boundingRect(np.concatenate(cnt))
            iou = "" if r["mask_iou"] is None else f" {r['mask_iou']:.2f}"
            txt = f"{r['id']} {r['label']}{iou}"
            (tw, tht), _ = cv2.getTextSize(txt, cv2.FONT_HERSHEY_SIMPLEX, 0.45 * th, th)
            y = max(tht + 2, y - 4)
            while any(x < ux + uw and ux < x + tw and y - tht - 2 < uy and uy - uh - 2 < y for ux, uy, uw, uh in used):
                y += tht + 4                    # below the label already there
            used.append((x, y, tw, tht))
            cv2.putText(img, txt, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * th, (0, 0, 0), 3 * th, cv2.LINE_AA)
            cv2.putText(img, txt, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * th, col, th, cv2.LINE_AA)
    if W > OVERLAY_WIDTH:
        img = cv2.resize(img, (OVERLAY_WIDTH, round(H * OVERLAY_WIDTH / W)), interpolation=cv2.INTER_AREA)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 90]):
        raise OSError(f"{path}: could not write the overlay")
