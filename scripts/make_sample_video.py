"""Render the sample videos and their ground truth (true camera, true motion, true scene).

Default (no ``--clip``): ``samples/videos/cmu_stand.mp4``, the pipeline's sample, as always.
``--clip NAME`` (repeatable, or ``--clip all``) renders the moving-camera clips into
``samples/world/`` instead. Every clip: our shipped body surface (``scenemi/assets/body_smpl22.npz``,
derived from the CC0 Anny assets) driven by a mocap fixture from ``tests/fixtures/mocap/``,
imported with :func:`scenemi.core.retarget.import_motion` (30 fps, SMPL-22, world z up, floor z = 0,
metres) and laid out in the room by a proper rotation about z plus a floor shift
(:func:`scenemi.data.render.place_motion`). Every frame of the imported motion is rendered exactly
once: no looping, no held frames. The renderer is :mod:`scenemi.data.render` (numpy).

``cmu_stand`` (static camera): CMU 01_01's first second; a checkerboard floor (0.5 m squares,
corners on multiples of 0.5 m) and a back wall y = ``wall.y`` (1 m panel seams, a dado line at
1 m). The camera stands 3.5 m (horizontally) from the subject's mean position, 1.3 m high, 25
degrees round from the subject's front (both floor directions have finite vanishing points),
looking slightly down at that mean position; 60 degrees horizontal field of view, 640x360, 30
fps; background 4x4, body 2x2 supersampled; H.264 CRF 28.

Moving-camera clips (``samples/world/<name>.mp4``, 640x360, 30 fps, 2x2 supersampled, texture
``checker+noise`` unless said otherwise; see ``samples/README.md``):

=============  ==============================================================================
track_walk     tracking shot 4 m to the side of a brisk walk (Bandai walk_angry_001), 1.4 m high
track_run      the same alongside a run (Bandai dash_happy_001)
handheld       near-static hand-held camera (2 deg, 3 cm seeded shake, 1-4 Hz), a person
               gesturing in place (Bandai guide_active_001)
pan            fixed camera panning to follow a walk across the view (Bandai walk_normal_001)
static_flat    static camera, texture ``none`` (flat colours): nothing for SfM to match
=============  ==============================================================================

The tracking camera follows a cubic fit of the pelvis and overtakes the subject by just enough
(``camera_path.lead_m`` at each end) for ``MIN_TRAVEL_M`` = 10 m of camera travel: no Bandai
dataset-1 take covers 10 m.

Scene clips (``--clip scene`` or ``--clip scene_room`` / ``scene_side``; their furniture comes from
``--furniture``, the CC0 catalogue folder ``furniture-cc0`` or its ``.npz`` cache, see
:class:`scenemi.data.rooms.FurnitureLibrary`; default ``$SCENEMI_FURNITURE``, else the shipped
catalogue when the package has one; all give the same items): ``samples/scene/<name>.mp4``, a static camera,
640x360, 30 fps, background 4x4 and frame 2x2 supersampled, H.264 CRF 23, furniture
(:class:`scenemi.data.render.PlacedItem`, ``SCENE_CLIPS``) standing in the room:

=============  ==============================================================================
scene_room     a walk across the room (Bandai walk_normal_001, frames 0-104, 3.5 s) between a
               sofa and a table (back, against the wall) and a chair and a built box (front; the
               walk passes behind the chair); camera in front, 2.0 m high; texture ``checker``
scene_side     a person gesturing and turning in place (Bandai guide_active_001, frames 0-119,
               4 s) among an armchair, shelves (storage), a desk and a bar stool, seen from the
               front left and higher (2.6 m); texture ``checker+noise``
=============  ==============================================================================

Each layout is checked before rendering (:func:`check_scene`): every body vertex of every frame
at least ``BODY_CLEARANCE_M`` (0.10 m) from every item (the items' SDF), the items
``ITEM_CLEARANCE_M`` apart and off the wall, every item and the body inside the image. Their
truth adds ``<name>.scene.json`` and ``<name>.scene.ply`` (:func:`scenemi.data.render.write_scene_truth`).

Outputs per clip (from the repository root): the video, ``samples/ground_truth/<name>.camera.json``
(K, size, cam2world: one 4x4 when static, else one per frame, the path's kind, travel and
rotation range) and ``samples/ground_truth/<name>.motion.npz`` (the true motion,
:func:`scenemi.core.motion.save_motion`, frame i = video frame i). The ground truth is for checking
the stages, never a pipeline input.

Run::

    python scripts/make_sample_video.py               # samples/videos/cmu_stand.mp4
    python scripts/make_sample_video.py --clip all    # samples/world/*.mp4
    python scripts/make_sample_video.py --clip scene [--furniture path/to/furniture-cc0]   # samples/scene/*.mp4

Deterministic: the same inputs and the same numpy/ffmpeg builds give byte-identical files.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scenemi.data import render  # noqa: E402
from scenemi.core.body import BodyModel  # noqa: E402
from scenemi.core.features import heading_angle  # noqa: E402
from scenemi.core.retarget import import_motion  # noqa: E402

GENERATOR = "scripts/make_sample_video.py"
MOCAP = Path("tests/fixtures/mocap")
BVH = MOCAP / "cmu_01_01_excerpt.bvh"
OUT = Path("samples/videos/cmu_stand.mp4")
WORLD = Path("samples/world")
TRUTH = Path("samples/ground_truth")

WIDTH, HEIGHT = render.WIDTH, render.HEIGHT
FPS = render.FPS
HFOV_DEG = render.HFOV_DEG
CAM_DISTANCE = 3.5           # m, horizontal, camera -> subject's mean position
CAM_HEIGHT = 1.3             # m above the floor
CAM_AZIMUTH_DEG = 25.0       # round from the subject's front (-y) towards +x
WALL_BEHIND = 2.5            # m behind the subject's mean position (along +y)
BG_SS = 4                    # supersampling of the static background
BODY_SS = 2                  # supersampling of the frame (body, shadow)
CRF = render.CRF

# moving-camera clips
CLIP_CRF = 23                # the five clips stay under 2 MB together (PSNR ~37 dB)
MIN_TRAVEL_M = 10.0          # tracking shots: the camera overtakes the subject to reach this
SEED = 12                    # texture and hand-held shake

CLIPS = {
    "track_walk": dict(bvh="bandai_walk_angry_143.bvh", kind="tracking", texture="checker+noise"),
    "track_run": dict(bvh="bandai_dash_happy_117.bvh", kind="tracking", texture="checker+noise"),
    "handheld": dict(bvh="bandai_guide_active_140.bvh", kind="handheld", texture="checker+noise"),
    "pan": dict(bvh="bandai_walk_normal_125.bvh", kind="pan", texture="checker+noise"),
    "static_flat": dict(bvh="bandai_walk_excerpt.bvh", kind="static", texture="none"),
}


def _repo_path(p) -> Path:
    p = Path(p)
    return p if p.is_absolute() else REPO / p


def _shown(p: Path) -> str:
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


# -------------------------------------------------------------------------- cmu_stand
def make_cmu_stand(bvh: Path, out: Path, body: BodyModel) -> dict:
    motion = import_motion(str(bvh))
    verts, _ = render.posed_vertices(motion, body)
    target = verts.reshape(-1, 3).mean(axis=0)          # the subject's mean position
    az = np.radians(CAM_AZIMUTH_DEG)
    eye = np.array([target[0] + CAM_DISTANCE * np.sin(az),
                    target[1] - CAM_DISTANCE * np.cos(az), CAM_HEIGHT])
    c2w = render.look_at(eye, target)
    K = render.intrinsics(WIDTH, HEIGHT, HFOV_DEG)
    room = render.Room(wall_y=float(target[1] + WALL_BEHIND), texture="checker")
    # kept outside the videos folder: it is the truth to check calibration against, not an input
    return render.write_clip(out.stem, motion, c2w, K, WIDTH, HEIGHT, out.parent,
                             out.parent.parent / "ground_truth", room=room, ss=BODY_SS, bg_ss=BG_SS,
                             crf=CRF, fps=FPS, generator=GENERATOR, body=body)


# ------------------------------------------------------------------- moving-camera clips
def _travel_yaw(motion) -> float:
    """The yaw (degrees) that turns a walk to go along +x (start -> end of the pelvis)."""
    d = motion.joints[-1, 0, :2] - motion.joints[0, 0, :2]
    return -float(np.degrees(np.arctan2(d[1], d[0])))


def _place(motion, yaw_deg: float, anchor):
    """One rigid layout: turn by ``yaw_deg``, then shift so that ``anchor(pelvis (T, 3))`` of the
    turned motion lands on the origin."""
    a = anchor(render.place_motion(motion, yaw_deg).joints[:, 0])
    return render.place_motion(motion, yaw_deg, (-float(a[0]), -float(a[1])))


def build_clip(name: str) -> dict:
    """Motion, cameras, room and path parameters of one clip (see the module docstring)."""
    spec = CLIPS[name]
    motion = import_motion(str(REPO / MOCAP / spec["bvh"]))
    kind = spec["kind"]
    T = len(motion)
    if kind == "tracking":
        # the walk along +x on the line y = 0, starting at x = 0; the camera 4 m to its right (-y)
        m = _place(motion, _travel_yaw(motion), lambda p: (p[0, 0], p[:, 1].mean()))
        params = dict(side_m=4.0, height_m=1.4, target_height_m=0.9)
        travel0 = render.path_stats(render.tracking_path(m.joints[:, 0], **params))["travel_m"]
        # overtake the subject by just enough (whole mm) for MIN_TRAVEL_M of camera travel
        lead = max(0.0, float(np.ceil((MIN_TRAVEL_M - travel0) / 2.0 * 1000.0)) / 1000.0)
        c2w = render.tracking_path(m.joints[:, 0], lead_m=lead, **params)
        path = dict(kind="tracking", **params, lead_m=lead,
                    subject_travel_m=round(float(np.ptp(m.joints[:, 0, 0])), 4), smoothing="cubic fit")
        wall_y = 3.0
    elif kind == "pan":
        # a walk across the view along +x, centred on x = 0; the camera fixed 4.5 m in front
        m = _place(motion, _travel_yaw(motion), lambda p: (0.5 * (p[0, 0] + p[-1, 0]), p[:, 1].mean()))
        eye = np.array([0.0, -4.5, 1.5])
        c2w = render.pan_path(eye, m.joints[:, 0], target_height_m=0.9)
        path = dict(kind="pan", eye=eye.tolist(), target_height_m=0.9, smoothing="cubic fit")
        wall_y = 3.0
    elif kind == "handheld":
        # a person in place, turned to face -y; the camera 3.5 m away, 20 deg round from the front
        yaw = -90.0 - float(np.degrees(heading_angle(motion.local_rotmats[0, 0])))
        m = _place(motion, yaw, lambda p: p.mean(axis=0))
        az = np.radians(20.0)
        eye = np.array([3.5 * np.sin(az), -3.5 * np.cos(az), 1.5])
        base = render.look_at(eye, np.array([0.0, 0.0, 1.0]))
        params = dict(rotation_deg=2.0, translation_m=0.03, freq_hz=[1.0, 4.0],
                      translation_freq_hz=[0.3, 1.0], n_sines=3, seed=SEED)
        c2w = render.handheld_path(base, T, FPS, **params)
        path = dict(kind="handheld", eye=eye.tolist(), target=[0.0, 0.0, 1.0], **params)
        wall_y = 2.5
    else:  # static
        m = _place(motion, _travel_yaw(motion), lambda p: (0.5 * (p[0, 0] + p[-1, 0]), p[:, 1].mean()))
        eye = np.array([0.6, -4.0, 1.4])
        c2w = render.look_at(eye, np.array([0.0, 0.0, 0.9]))
        path = dict(kind="static")
        wall_y = 2.5
    room = render.Room(wall_y=wall_y, texture=spec["texture"], seed=SEED)
    return dict(motion=m, cam2world=c2w, room=room, camera_path=path)


def make_clip(name: str, out_dir: Path, truth_dir: Path, body: BodyModel, crf: int = CLIP_CRF) -> dict:
    c = build_clip(name)
    K = render.intrinsics(WIDTH, HEIGHT, HFOV_DEG)
    return render.write_clip(name, c["motion"], c["cam2world"], K, WIDTH, HEIGHT, out_dir, truth_dir,
                             room=c["room"], camera_path=c["camera_path"], ss=BODY_SS, crf=crf, fps=FPS,
                             generator=GENERATOR, body=body,
                             motion_source=f"{MOCAP.as_posix()}/{CLIPS[name]['bvh']}")


# ------------------------------------------------------------------------ scene clips
# (name, catalogue id or ("box", (w, d, h)), yaw_deg, (x, y), colour): see the module docstring
SCENE_CLIPS = {
    "scene_room": dict(
        bvh="bandai_walk_normal_125.bvh", frames=(0, 105), kind="walk", walk_yaw_deg=-8.0,
        texture="checker", wall_y=2.3, eye=(0.5, -5.6, 2.0), target=(0.1, 0.2, 0.5),
        items=[("sofa", "132", 180.0, (-1.25, 1.75), (0.22, 0.45, 0.36)),
               ("table", "134", 0.0, (1.3, 1.5), (0.60, 0.40, 0.22)),
               ("chair", "31", 160.0, (1.15, -0.85), (0.26, 0.36, 0.62)),
               ("box", ("box", (0.5, 0.4, 0.4)), 25.0, (-1.7, -1.15), (0.78, 0.60, 0.36))]),
    "scene_side": dict(
        bvh="bandai_guide_active_140.bvh", frames=(0, 120), kind="in_place", face_deg=-135.0,
        texture="checker+noise", wall_y=2.2, eye=(-3.4, -3.6, 2.6), target=(0.2, 0.3, 0.35),
        items=[("armchair", "86", 200.0, (0.35, 1.35), (0.55, 0.20, 0.18)),
               ("storage", "39", 180.0, (-1.55, 1.8), (0.85, 0.80, 0.70)),
               ("desk", "152", 95.0, (1.75, -0.5), (0.45, 0.32, 0.20)),
               ("stool", "42", 0.0, (-1.0, -0.55), (0.20, 0.50, 0.55))]),
}
SCENE_DIR = Path("samples/scene")
SCENE_CRF = 23
SCENE_SEED = 14
BODY_CLEARANCE_M = 0.10      # every body vertex, every frame, at least this far from every item
ITEM_CLEARANCE_M = 0.05      # items from each other and from the back wall


def scene_furniture(name: str, library) -> list:
    """The placed items of a scene clip (:class:`scenemi.data.render.PlacedItem`)."""
    out = []
    for obj_id, ref, yaw, pos, colour in SCENE_CLIPS[name]["items"]:
        if isinstance(ref, tuple):
            w, d, h = ref[1]
            item = render.box_item(ref[1], id=f"box_{round(w * 100)}x{round(d * 100)}x{round(h * 100)}cm")
            label = "box"
        else:
            item, label = library[ref], None
        out.append(render.PlacedItem(item, float(yaw), (float(pos[0]), float(pos[1])), tuple(colour), label, obj_id))
    return out


def build_scene_clip(name: str, library, body: BodyModel) -> dict:
    """Motion, camera, room and furniture of a scene clip, checked: no body vertex within
    ``BODY_CLEARANCE_M`` of an item in any frame, the items ``ITEM_CLEARANCE_M`` apart and off the
    wall, every item and the whole body inside the image in every frame."""
    spec = SCENE_CLIPS[name]
    a, b = spec["frames"]
    motion = import_motion(str(REPO / MOCAP / spec["bvh"])).slice(a, b)
    if spec["kind"] == "walk":
        # across the room (+x, turned by walk_yaw_deg), centred on the origin
        m = _place(motion, _travel_yaw(motion) + spec["walk_yaw_deg"],
                   lambda p: (0.5 * (p[0, 0] + p[-1, 0]), 0.5 * (p[0, 1] + p[-1, 1])))
    else:
        # in place at the origin, facing face_deg (from +x) at the first frame
        yaw = spec["face_deg"] - float(np.degrees(heading_angle(motion.local_rotmats[0, 0])))
        m = _place(motion, yaw, lambda p: p.mean(axis=0))
    furniture = scene_furniture(name, library)
    c2w = render.look_at(np.array(spec["eye"], float), np.array(spec["target"], float))
    room = render.Room(wall_y=spec["wall_y"], texture=spec["texture"], seed=SCENE_SEED)
    checks = check_scene(m, furniture, c2w, room, body)
    return dict(motion=m, cam2world=c2w, room=room, furniture=furniture, checks=checks,
                camera_path=dict(kind="static", eye=list(spec["eye"]), target=list(spec["target"])))


def check_scene(motion, furniture, c2w, room, body: BodyModel) -> dict:
    """The clip's layout checks (see :func:`build_scene_clip`); raises ValueError when one fails."""
    verts, _ = render.posed_vertices(motion, body)
    T, V = verts.shape[:2]
    d = render.furniture_sdf(furniture, verts.reshape(-1, 3)).reshape(T, V)
    body_gap = float(d.min())
    if body_gap < BODY_CLEARANCE_M:
        t = int(d.min(axis=1).argmin())
        raise ValueError(f"the body comes {body_gap:.3f} m from an item at frame {t} "
                         f"(at least {BODY_CLEARANCE_M} m)")
    item_gap = np.inf
    for i, p in enumerate(furniture):
        others = [q for j, q in enumerate(furniture) if j != i]
        Vw = p.world_vertices()
        if others:
            item_gap = min(item_gap, float(render.furniture_sdf(others, Vw).min()))
        wall_gap = room.wall_y - float(Vw[:, 1].max())
        if wall_gap < ITEM_CLEARANCE_M:
            raise ValueError(f"item {p.name} is {wall_gap:.3f} m from the wall")
    if item_gap < ITEM_CLEARANCE_M:
        raise ValueError(f"two items are {item_gap:.3f} m apart (at least {ITEM_CLEARANCE_M} m)")
    K = render.intrinsics(WIDTH, HEIGHT, HFOV_DEG)
    w2c = np.linalg.inv(c2w)
    margin = 6.0              # pixels
    for what, P in [(p.name, p.world_vertices()) for p in furniture] + [("body", verts.reshape(-1, 3))]:
        uvz = render.project(P, K, w2c)
        if (uvz[:, 2] <= 0).any() or (uvz[:, 0] < margin).any() or (uvz[:, 0] > WIDTH - 1 - margin).any() \
                or (uvz[:, 1] < margin).any() or (uvz[:, 1] > HEIGHT - 1 - margin).any():
            raise ValueError(f"{what} leaves the image")
    return {"body_item_min_gap_m": round(body_gap, 4), "item_item_min_gap_m": round(float(item_gap), 4),
            "frames": int(T)}


def make_scene_clip(name: str, out_dir: Path, truth_dir: Path, body: BodyModel, library,
                    crf: int = SCENE_CRF, catalogue: str | None = None) -> dict:
    c = build_scene_clip(name, library, body)
    K = render.intrinsics(WIDTH, HEIGHT, HFOV_DEG)
    spec = SCENE_CLIPS[name]
    a, b = spec["frames"]
    r = render.write_clip(name, c["motion"], c["cam2world"], K, WIDTH, HEIGHT, out_dir, truth_dir,
                          room=c["room"], camera_path=c["camera_path"], ss=BODY_SS, bg_ss=BG_SS, crf=crf,
                          fps=FPS, generator=GENERATOR, body=body,
                          motion_source=f"{MOCAP.as_posix()}/{spec['bvh']} frames {a}-{b - 1}",
                          furniture=c["furniture"], catalogue=catalogue)
    return {**r, "checks": c["checks"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bvh", default=str(BVH), help="cmu_stand's mocap file (default: %(default)s)")
    ap.add_argument("--out", default=str(OUT), help="cmu_stand's video path (default: %(default)s)")
    ap.add_argument("--clip", action="append", choices=[*CLIPS, "all", *SCENE_CLIPS, "scene"],
                    help="render this clip instead of cmu_stand (repeatable; 'all': the five moving-camera "
                         "clips, 'scene': the scene clips)")
    ap.add_argument("--world-dir", default=str(WORLD), help="videos of the moving-camera clips (default: %(default)s)")
    ap.add_argument("--scene-dir", default=str(SCENE_DIR), help="videos of the scene clips (default: %(default)s)")
    ap.add_argument("--truth-dir", default=str(TRUTH), help="ground truth of --clip (default: %(default)s)")
    ap.add_argument("--crf", type=int, default=None,
                    help=f"H.264 CRF of --clip (default: {CLIP_CRF}; scene clips {SCENE_CRF})")
    ap.add_argument("--furniture", default=os.environ.get("SCENEMI_FURNITURE"),
                    help="the scene clips' furniture: the CC0 catalogue folder (furniture-cc0, Sweet Home 3D "
                         "layout) or its cache .npz (default: $SCENEMI_FURNITURE, else the shipped catalogue)")
    args = ap.parse_args(argv)
    body = BodyModel.load()
    jobs = []
    if not args.clip:
        jobs.append(("cmu_stand", lambda: make_cmu_stand(_repo_path(args.bvh), _repo_path(args.out), body)))
    else:
        names = []
        for c in args.clip:
            names += list(CLIPS) if c == "all" else list(SCENE_CLIPS) if c == "scene" else [c]
        names = list(dict.fromkeys(names))
        library = None
        if any(n in SCENE_CLIPS for n in names):
            from scenemi.data.rooms import FurnitureLibrary, catalogue as _catalogue

            shipped = getattr(_catalogue, "SHIPPED_CATALOGUE", None)
            if not args.furniture and shipped is not None and Path(shipped).is_file():
                args.furniture = str(shipped)
            if not args.furniture:
                ap.error("the scene clips need --furniture (the furniture-cc0 catalogue or its cache)")

            library = FurnitureLibrary.open(args.furniture)
        catalogue = None if library is None else {
            "name": "Sweet Home 3D BlendSwap-CC-0 furniture catalogue (furniture-cc0), CC0-1.0",
            "fingerprint": library.fingerprint}
        for n in names:
            if n in SCENE_CLIPS:
                jobs.append((n, lambda n=n: make_scene_clip(n, _repo_path(args.scene_dir), _repo_path(args.truth_dir),
                                                            body, library, args.crf or SCENE_CRF, catalogue)))
            else:
                jobs.append((n, lambda n=n: make_clip(n, _repo_path(args.world_dir), _repo_path(args.truth_dir),
                                                      body, args.crf or CLIP_CRF)))
    for name, job in jobs:
        t0 = time.perf_counter()
        r = job()
        dt = time.perf_counter() - t0
        extra = ""
        if "scene" in r:
            ck = r["checks"]
            extra = (f"; {r['scene'].name}, {r['scene_mesh'].name}; body-item gap >= "
                     f"{ck['body_item_min_gap_m']:.3f} m, item-item >= {ck['item_item_min_gap_m']:.3f} m")
        print(f"{_shown(r['video'])}: {r['frames']} frames, {WIDTH}x{HEIGHT} @ {FPS} fps, {r['codec']}, "
              f"{r['bytes']} bytes; {r['camera'].name}, {r['motion'].name}; camera {r['kind']}, "
              f"travel {r['travel_m']:.2f} m, rotation range {r['rotation_range_deg']:.2f} deg{extra}; "
              f"{dt:.1f} s ({dt / r['frames']:.2f} s/frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
