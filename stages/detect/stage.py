"""Stage ``detect``: the objects of the room in the picture, from two sources merged.

Output folder ``out_dir`` (``<results>/<video>/detect/``), published atomically::

    objects.json        {"image", "width", "height", "camera_frame", "objects": [{"id", "label",
                         "label_source", "score", "box", "mask", "mask_area", "sources",
                         "touches_frame", "floor_lines"}], "floor_mask", "n_objects", "floor": {...},
                         "structure": null or [{"box", "verdict", "why", "parallax", "wall"}],
                         "floor_lines": [{"box", "inner_px", "continued_px", "verdict"}],
                         "unseen_dropped": [{"label", "box", "unseen"}], "meta"}
    masks/obj00.png     one 8-bit mask per object (255 = object), full image size
    floor.png           the floor's mask
    overlay.jpg         the image with the floor tinted and each object outlined and labelled

The image is the background plate (``segment/background.jpg``) for a static camera; for a moving
one, frame 0 with its person mask left out (the plate of a moving camera mixes views).

Sources (:mod:`stages.detect.regions` for the first):

1. **Regions** (class-agnostic, the default's backbone): the floor grown from the raw motion's
   foot contacts, and the non-floor regions whose lower edge meets it; a region standing taller
   than ``WALL_HEIGHT_M`` is a wall, one lower than ``FLAT_HEIGHT_M`` a patch of floor: both are
   left out. Two regions one above the other that pixels of their colour link (a stool's seat and
   base, the pole between them) are one (:func:`regions.join_bridged`). Label ``unknown`` unless a
   detector names it; score: the fraction of its lower edge that meets the floor (or the frame).
   With a moving camera, :mod:`stages.detect.structure` then tests each region against later
   frames and the SfM cloud: a patch lying on the floor or the foot of a wall is left out too,
   and ``structure`` records every region's verdict. A region that no detector names is left out
   as floor where the floor's straight lines run on through it (:func:`regions.floor_lines_test`:
   the dark patches of a textured floor); ``floor_lines`` records each such region's test.
2. **Learned detectors** (:mod:`stages.detect.learned`: CenterNet COCO-80 and MediaPipe's
   Objectron SSD, ONNX, config ``detectors``). Each detection's box becomes a mask by GrabCut;
   one that overlaps a region (mask IoU >= ``MERGE_IOU`` or most of it inside) names that
   region, the others become objects of their own. People, and classes that are none of ours
   (footwear, vehicles), are dropped. Where the floor mask has grown over a detection's box
   and upright edges run inside it (:func:`regions.floor_hides`: a cabinet of the floor's
   colours), GrabCut runs there without the floor and the mask is cut out of the floor
   (``floor.hid``).

An object whose mask lies mostly (``UNSEEN_MAX_FRAC``) on pixels the static camera's plate never
saw (the segment stage's ``background_unseen.png``: a person who never moved away, inpainted) is
left out (``unseen_dropped``): what stands there was not seen, only smeared in.

Masks are those of the working copy (640 px), scaled back.
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.formats import read_camera_json
from pipeline.paths import BACKGROUND_UNSEEN
from pipeline.logging import get_logger
from scenemi.core.io.atomic import publish_dir, temp_dir_for, write_json
from scenemi.errors import InputError

from stages.geometry import detect_segments, project_points, vertical_segments

from . import regions as R

PRODUCER = "stages.detect"
MERGE_IOU = 0.3          # a detection and a region with this mask IoU are one object
MERGE_INSIDE = 0.6       # ... or with this much of the detection's mask inside the region
DEFAULT_DETECTORS = ("centernet", "objectron")
DEFAULT_THRESHOLDS = {"centernet": 0.3, "objectron": 0.15}
DROP_LABELS = ("person",)
WALL_HEIGHT_M = 2.4      # a region standing taller than this is a wall, not furniture
WALL_CUT_HEIGHT_M = 1.8  # ... or this tall where the picture's top edge cuts it
FLAT_HEIGHT_M = 0.1      # a region lower than this is floor to a walking body (a rug, a shadow)
UNSEEN_MAX_FRAC = 0.5    # an object with this much of its mask there is the inpainting's, not seen


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(path, "not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _image_and_camera(segment_dir: Path, frames_dir: Path | None, cam: dict):
    """(image, person mask or None, cam2world (4, 4), what it is)."""
    M = cam["cam2world_array"]
    if cam.get("static", True) or M.ndim == 2:
        path = segment_dir / "background.jpg"
        return _read_image(path), None, (M if M.ndim == 2 else M[0]), "background"
    if frames_dir is None:
        raise InputError(segment_dir, "a moving camera needs the frames folder (frame 0 is the image)")
    img = _read_image(frames_dir / "000000.jpg")
    pm = cv2.imread(str(segment_dir / "person" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    return img, (None if pm is None else pm > 127), M[0], "frame 0"


def _unseen(segment_dir: Path, what: str, w: int, h: int) -> np.ndarray | None:
    """The background plate's never-seen pixels at working size (None: a moving camera's frame,
    or a segment folder from before the mask was written)."""
    if what != "background":
        return None
    path = segment_dir / BACKGROUND_UNSEEN
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    if m is None:
        return None
    return cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST) > 127


def _load_motion_contacts(motion_npz):
    from scenemi.core.motion import load_motion

    m = load_motion(motion_npz)
    if m.meta.get("frame", "world") != "world":
        raise InputError(motion_npz, f"the raw motion must be in the world frame, its meta says {m.meta.get('frame')!r}")
    return R.foot_contacts(m.joints, m.fps, m.valid)


def _learned(img_full: np.ndarray, names, thresholds, log) -> list:
    """Detections of the configured learned detectors (empty when none is configured)."""
    if not names:
        return []
    from . import learned

    dets = learned.detect_learned(img_full, learned.load_detectors(tuple(names)), thresholds)
    log.info("detectors %s: %d detections (%s)", ", ".join(names), len(dets),
             ", ".join(f"{d.label}/{d.raw_label} {d.score:.2f}" for d in dets) or "none")
    # a detection whose class is none of ours ("Footwear", "Vehicle") can neither name a region
    # nor stand for furniture of its own
    return [d for d in dets if d.label not in DROP_LABELS and d.label != "unknown"]


def region_top_height(mask: np.ndarray, fdepth: np.ndarray, rays: np.ndarray, cam2world: np.ndarray) -> float:
    """Height above the floor (m) of a region's top, with every column standing on its own floor
    contact (:func:`stages.depth.column_depth`; ``rays``: :func:`regions.pixel_rays` of the
    image); NaN when no column reaches the floor."""
    from stages.depth import column_depth

    return top_height(column_depth(mask, fdepth, rays, cam2world), rays, cam2world)


def top_height(upright_depth: np.ndarray, rays: np.ndarray, cam2world: np.ndarray) -> float:
    """:func:`region_top_height` from the region's depth standing on its contacts (NaN outside)."""
    ok = np.isfinite(upright_depth)
    if not ok.any():
        return float("nan")
    z = (rays[ok] * upright_depth[ok, None]) @ cam2world[2, :3] + cam2world[2, 3]
    return float(np.percentile(z, 98))


def split_walls(regions: list, fdepth: np.ndarray, K: np.ndarray, cam2world: np.ndarray) -> tuple[list, list]:
    """(furniture, left out): a region whose top stands higher than ``WALL_HEIGHT_M`` above its
    floor contact, or that the picture's top edge cuts already above ``WALL_CUT_HEIGHT_M``, is a
    wall (or the room's edge), not something a person sits on or walks round; one lower than
    ``FLAT_HEIGHT_M`` is a patch of floor (a rug, a shadow) to a walking body."""
    keep, out = [], []
    rays = R.pixel_rays(K, fdepth.shape[1], fdepth.shape[0]) if regions else None
    for r in regions:
        h = region_top_height(r[0], fdepth, rays, cam2world)
        cut = bool(r[0][0].any())
        wall = np.isfinite(h) and (h > WALL_HEIGHT_M or (cut and h > WALL_CUT_HEIGHT_M))
        flat = np.isfinite(h) and h < FLAT_HEIGHT_M
        (out if wall or flat else keep).append(r)
    return keep, out


def _clusters(members: list[tuple], iou: float = MERGE_IOU) -> list[list[tuple]]:
    """Detections (d, mask) grouped by mask overlap: two detectors' boxes on one object are one."""
    groups: list[list[tuple]] = []
    for d, dm in sorted(members, key=lambda m: -m[0].score):
        for g in groups:
            rep = g[0][1]
            if (rep & dm).sum() / max((rep | dm).sum(), 1) >= iou:
                g.append((d, dm))
                break
        else:
            groups.append([(d, dm)])
    return groups


def _split(region: np.ndarray, groups: list[list[tuple]]) -> list[np.ndarray]:
    """A region's pixels shared out among the objects detected in it: each pixel to the nearest
    object's detection mask (distance transform), so the region's outline is kept. A pixel inside
    two objects' masks goes to the nearer object, the one whose boxes reach lower in the picture
    (it stands nearer on the floor, so it hides the other there): a chair's backrest in front of a
    table's top is the chair's."""
    dist = []
    for g in groups:
        m = np.logical_or.reduce([dm for _, dm in g]) & region
        dist.append(cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3) if m.any()
                    else np.full(region.shape, np.inf, np.float32))
    # the tie-break is far below a pixel's distance step, so it only decides exact ties
    bottom = np.array([max(float(d.box[3]) for d, _ in g) for g in groups])
    rank = np.argsort(np.argsort(-bottom)).astype(np.float32)
    owner = np.argmin(np.stack(dist) + 1e-3 * rank[:, None, None], 0)
    return [region & (owner == k) for k in range(len(groups))]


def merge(regions: list[tuple[np.ndarray, float, bool]], dets: list, det_masks: list[np.ndarray]) -> list[dict]:
    """Objects from regions and detections (working-size masks): a detection that overlaps a
    region (mask IoU >= ``MERGE_IOU``, or ``MERGE_INSIDE`` of it inside) names it, the
    best-scoring one winning the label; a region that holds two or more detected objects (their
    masks apart) is shared out among them (a chair in front of a table is one region); the other
    detections are objects of their own. Returns dicts with 'mask', 'label', 'label_source',
    'score', 'sources', 'touches_frame'."""
    assigned: list[list[tuple]] = [[] for _ in regions]
    alone = []
    for d, dm in zip(dets, det_masks):
        if not dm.any():
            continue
        best, best_key = None, (0.0, 0.0)
        for k, (m, _, _) in enumerate(regions):
            inter = float((m & dm).sum())
            if not inter:
                continue
            iou = inter / float((m | dm).sum())
            inside = inter / float(dm.sum())
            if (iou >= MERGE_IOU or inside >= MERGE_INSIDE) and (iou, inside) > best_key:
                best, best_key = k, (iou, inside)
        (alone if best is None else assigned[best]).append((d, dm))
    objs = []
    for (m, sc, t), members in zip(regions, assigned):
        groups = _clusters(members)
        parts = _split(m, groups) if len(groups) >= 2 else [m]
        for k, part in enumerate(parts):
            o = {"mask": part, "label": "unknown", "label_source": "regions", "score": float(sc),
                 "sources": ["regions"], "touches_frame": bool(t)}
            for d, _ in (groups[k] if len(groups) >= 2 else members):
                if d.source not in o["sources"]:
                    o["sources"].append(d.source)
            named = groups[k] if len(groups) >= 2 else members
            if named:
                d = max((d for d, _ in named), key=lambda d: d.score)
                o.update(label=d.label, label_source=d.source, score=max(o["score"], float(d.score)))
            objs.append(o)
    for d, dm in alone:
        objs.append({"mask": dm, "label": d.label, "label_source": d.source, "score": float(d.score),
                     "sources": [d.source], "touches_frame": False})
    return objs


def _overlay(img: np.ndarray, floor: np.ndarray, objs: list[dict]) -> np.ndarray:
    vis = img.copy()
    vis[floor] = (0.55 * vis[floor] + np.array([0, 100, 0])).astype(np.uint8)
    rng = np.random.default_rng(7)
    fs = 0.45 * max(1.0, img.shape[1] / 640)
    for o in objs:
        colour = tuple(int(c) for c in rng.integers(60, 255, 3))
        m = o["mask"].astype(np.uint8)
        vis[o["mask"]] = (0.65 * vis[o["mask"]] + 0.35 * np.array(colour)).astype(np.uint8)
        cnt, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(vis, cnt, -1, colour, 2)
        x0, y0, x1, y1 = o["box"]
        text = f"{o['id']} {o['label']} {o['score']:.2f}"
        cv2.putText(vis, text, (x0 + 2, max(12, y0 + 14)), cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(vis, text, (x0 + 2, max(12, y0 + 14)), cv2.FONT_HERSHEY_SIMPLEX, fs, colour, 1, cv2.LINE_AA)
    return vis


def _box(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


def split_by_structure(regions: list, fdepth: np.ndarray, K: np.ndarray, cams: np.ndarray, frames_dir: Path,
                       person_dir: Path, sfm_points: np.ndarray | None, log) -> tuple[list, list]:
    """A moving camera's regions (working scale), kept or left out by :mod:`.structure`: a patch
    lying on the floor (plane + parallax against a later frame) or the foot of a wall (the SfM
    cloud's surface goes on above it). Returns (kept, records of every test: the region's box
    at working scale, verdict, why, measurements)."""
    from stages.depth import column_depth

    from . import structure as S

    h, w = fdepth.shape
    rays = R.pixel_rays(K, w, h)
    load_frame, load_person = S.frame_loaders(frames_dir, person_dir, (w, h))
    keep, records = [], []
    for r in regions:
        up = column_depth(r[0], fdepth, rays, cams[0])        # standing on its contacts: both tests use it
        flat = S.floor_parallax(r[0], fdepth, rays, K, cams, load_frame, load_person, upright_depth=up)
        wall = None
        if flat["verdict"] != "floor" and sfm_points is not None and len(sfm_points):
            top = top_height(up, rays, cams[0])
            if np.isfinite(top):
                wall = S.wall_continuation(r[0], top, sfm_points, K, cams[0], up)
        verdict = "floor" if flat["verdict"] == "floor" else "wall" if wall and wall["verdict"] == "wall" else \
            "standing" if "standing" in (flat["verdict"], wall and wall["verdict"]) else "undecided"
        why = flat["why"] if verdict == "floor" else wall["why"] if verdict == "wall" else \
            "; ".join(x["why"] for x in (flat, wall) if x)
        records.append({"box": _box(r[0]), "verdict": verdict, "why": why, "parallax": flat, "wall": wall})
        if verdict in ("floor", "wall"):
            log.info("region at %s left out: %s (%s)", _box(r[0]), "a patch of the floor" if verdict == "floor"
                     else "the foot of a wall", why)
        else:
            keep.append(r)
    return keep, records


def run(segment_dir: str | os.PathLike, camera_json: str | os.PathLike, motion_npz: str | os.PathLike,
        out_dir: str | os.PathLike, cfg: dict | None = None, log: logging.Logger | None = None,
        frames_dir: str | os.PathLike | None = None) -> dict:
    """Objects of the picture (see the module docstring). ``cfg``: ``detectors`` (names of
    :mod:`stages.detect.learned` models; ``[]``: regions only), ``detector_thresholds``
    ({name: score}). Returns the objects.json record."""
    cfg = dict(cfg or {})
    log = log or get_logger(PRODUCER)
    segment_dir, out_dir = Path(segment_dir), Path(out_dir)
    t0 = time.perf_counter()
    cam = read_camera_json(camera_json)
    img, person, M, what = _image_and_camera(segment_dir, None if frames_dir is None else Path(frames_dir), cam)
    H, W = img.shape[:2]
    if (W, H) != (cam["width"], cam["height"]):
        raise InputError(camera_json, f"camera is {cam['width']}x{cam['height']} but the image is {W}x{H}")
    s = R.working_scale(W, H)
    work = R.to_work(img, s)
    Ks = R.scaled_K(cam["K_array"], s)
    h, w = work.shape[:2]
    contacts = _load_motion_contacts(motion_npz)
    # the floor is grown only so far beyond where the person stood (a wall's base beyond it
    # would otherwise be floor wherever it has the floor's colour); objects may stand farther
    reach = R.MAX_FLOOR_M
    if len(contacts):
        far = float(np.linalg.norm(contacts[:, :2] - M[:2, 3], axis=1).max())
        reach = min(R.MAX_FLOOR_M, R.FLOOR_REACH_FACTOR * far + R.FLOOR_REACH_MARGIN_M)
    fdepth = R.floor_depth(Ks, M, w, h)
    uv, z = project_points(contacts, Ks, M) if len(contacts) else (np.zeros((0, 2)), np.zeros(0))
    floor, finfo = R.floor_mask(work, R.floor_depth(Ks, M, w, h, max_floor_m=reach), uv[z > 0])
    finfo["reach_m"] = round(reach, 2)
    log.info("floor: %.0f%% of the picture, grown from %d foot contacts (%s)", 100 * finfo.get("fraction", 0.0),
             finfo["seeds"], finfo["seed_source"])
    edge, einfo = R.far_edge(floor)
    einfo["work_scale"] = s          # the lines are in working pixels: full-size pixels x s (objects' walls)
    regions = R.object_regions(floor, edge, fdepth, work)
    if person is not None:   # the person of a moving camera's frame is not furniture
        pw = R.to_work(person.astype(np.uint8), s, nearest=True).astype(bool)
        regions = [(m & ~pw, sc, t) for m, sc, t in regions if (m & ~pw).sum() > 0.5 * m.sum()]
    grown = [(R.grow_region(work, m, floor), sc, t) for m, sc, t in regions]
    # one object cut in two by a thin part (a stool's pole)
    joined, groups = R.join_bridged([m for m, _, _ in grown], work)
    if len(joined) < len(grown):
        log.info("regions: %d joined across a thin part of their colour into %d",
                 sum(len(g) for g in groups if len(g) > 1), sum(len(g) > 1 for g in groups))
    grown = [(m, max(grown[k][1] for k in g), any(grown[k][2] for k in g)) for m, g in zip(joined, groups)]
    grown, left_out = split_walls(grown, fdepth, Ks, M)
    log.info("regions: %d standing on the floor%s", len(grown),
             f" ({len(left_out)} left out: walls taller than {WALL_HEIGHT_M} m or floor patches lower than "
             f"{FLAT_HEIGHT_M} m)" if left_out else "")
    structure = None
    cams = cam["cam2world_array"]
    if what == "frame 0" and grown:
        sfm = None
        if cam.get("sfm_points"):
            sfm_path = Path(camera_json).with_name(cam["sfm_points"])
            if sfm_path.is_file():
                sfm = np.load(sfm_path)["points"]
            else:
                log.warning("%s: the SfM cloud is missing: no wall test", sfm_path)
        n0 = len(grown)
        grown, structure = split_by_structure(grown, fdepth, Ks, cams, Path(frames_dir), segment_dir / "person",
                                              sfm, log)
        log.info("moving camera: %d of %d regions stand (%s)", len(grown), n0,
                 ", ".join(f"{v} {sum(r['verdict'] == v for r in structure)}"
                           for v in ("floor", "wall", "standing", "undecided")
                           if any(r["verdict"] == v for r in structure)))
        for r in structure:            # boxes at full size, like the objects'
            r["box"] = [int(round(v / s)) for v in r["box"]]

    names = cfg.get("detectors", list(DEFAULT_DETECTORS))
    thresholds = {**DEFAULT_THRESHOLDS, **(cfg.get("detector_thresholds") or {})}
    dets = _learned(img, names, thresholds, log)
    # the RGB working copy goes in as it is, so its grey weighs red and blue as BGR would: the
    # floor-lines test's thresholds were set on that grey (with the luminance grey one of
    # scene_side's floor patches has more inner segments, 57% continued < 60%, and stands)
    segments = detect_segments(work, min_length=R.FLOOR_LINE_MIN_FRAC * np.hypot(h, w))
    boxes = [np.asarray(d.box, np.float64) * s for d in dets]
    vertical = vertical_segments(segments, Ks, M)
    # a detection the floor grew over (its colours): upright edges inside say it stands
    hid = [R.floor_hides(b, floor, segments, vertical) for b in boxes]
    det_masks = [R.box_mask(work, b, floor, trust_floor=not hd) for b, hd in zip(boxes, hid)]
    floor_hid = []
    for d, b, hd, dm in zip(dets, boxes, hid, det_masks):
        if hd and dm.any():
            floor &= ~dm
            floor_hid.append({"label": d.label, "box": [int(round(v)) for v in d.box]})
    if floor_hid:
        log.info("floor: it had grown over %d detected object(s) with upright edges (%s); those are cut out of it",
                 len(floor_hid), ", ".join(o["label"] for o in floor_hid))
    objs = merge(grown, dets, det_masks)
    # the plate's inpainted pixels (a person who never moved away): no object is seen there
    unseen = _unseen(segment_dir, what, w, h)
    unseen_dropped = []
    if unseen is not None and objs:
        keep = []
        for o in objs:
            frac = float(unseen[o["mask"]].mean()) if o["mask"].any() else 0.0
            if frac >= UNSEEN_MAX_FRAC:
                unseen_dropped.append({"label": o["label"], "box": [int(round(v / s)) for v in _box(o["mask"])],
                                       "unseen": round(frac, 3)})
            else:
                keep.append(o)
        if unseen_dropped:
            log.info("%d object(s) lie mostly where the plate never saw the room (inpainted): left out",
                     len(unseen_dropped))
        objs = keep
    # regions no detector named: a dark patch of a textured floor, whose lines run on through it?
    alone = [o for o in objs if o["sources"] == ["regions"]]
    floor_lines = []
    if alone:
        tests = R.floor_lines_test(work, floor, [o["mask"] for o in alone], segments)
        for o, t in zip(alone, tests):
            floor_lines.append({"box": [int(round(v / s)) for v in _box(o["mask"])], **t})
            o["floor_lines"] = t["verdict"]     # "standing": evidence that it stands (the objects stage)
        drop = {id(o) for o, t in zip(alone, tests) if t["verdict"] == "floor"}
        if drop:
            log.info("floor lines: %d of %d unnamed regions are floor (its lines run on through them)",
                     len(drop), len(alone))
        objs = [o for o in objs if id(o) not in drop]
    # full size, sorted left to right so that ids read like the picture
    for o in objs:
        o["mask"] = R.to_full(o["mask"], W, H)
    min_area = R.MIN_REGION_FRAC * W * H
    objs = [o for o in objs if o["mask"].sum() >= min_area]
    objs.sort(key=lambda o: _box(o["mask"])[0])
    for k, o in enumerate(objs):
        o["id"], o["box"] = f"obj{k:02d}", _box(o["mask"])
    floor_full = R.to_full(floor, W, H)
    if not objs:
        log.warning("no object found in the %s: the scene will be the floor only", what)

    tmp = temp_dir_for(out_dir)
    try:
        (tmp / "masks").mkdir()
        records = []
        for o in objs:
            cv2.imwrite(str(tmp / "masks" / f"{o['id']}.png"), o["mask"].astype(np.uint8) * 255)
            records.append({"id": o["id"], "label": o["label"], "label_source": o["label_source"],
                            "score": round(float(o["score"]), 4), "box": o["box"], "mask": f"masks/{o['id']}.png",
                            "mask_area": int(o["mask"].sum()), "sources": o["sources"],
                            "touches_frame": o["touches_frame"], "floor_lines": o.get("floor_lines")})
        cv2.imwrite(str(tmp / "floor.png"), floor_full.astype(np.uint8) * 255)
        cv2.imwrite(str(tmp / "overlay.jpg"), cv2.cvtColor(_overlay(img, floor_full, objs), cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 88])
        rec = {"image": what, "width": W, "height": H, "objects": records, "n_objects": len(records),
               "floor_mask": "floor.png", "structure": structure, "floor_lines": floor_lines,
               "unseen_dropped": unseen_dropped,
               "floor": {"fraction": finfo.get("fraction", 0.0), "seeds": finfo["seeds"], "reach_m": finfo["reach_m"],
                         "seed_source": finfo["seed_source"], "far_edge": einfo, "hid": floor_hid},
               "detectors": list(names), "detector_thresholds": {k: thresholds[k] for k in names if k in thresholds},
               "seconds": round(time.perf_counter() - t0, 2),
               "meta": {"producer": PRODUCER, "camera": str(camera_json), "motion": str(motion_npz)}}
        write_json(tmp / "objects.json", rec)
        publish_dir(tmp, out_dir)
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("detect: %d objects (%s) in %.1f s", len(records),
             ", ".join(f"{r['id']} {r['label']}" for r in records) or "none", rec["seconds"])
    return rec
