"""Stage ``assemble``: the scene in the world frame, from the objects stage's meshes and the floor.

Output folder ``out_dir`` (``<results>/<video>/scene/``), published atomically::

    scene.glb      one named node per object (its id) and "floor", coloured, under one root node
                   "scenemi_world"; y up as glTF requires: the root rotates our world (z up) by
                   -90 deg about x, (x, y, z) -> (x, z, -y), and the vertices inside it are world
                   metres; opens upright in Blender. Read it back in z up with
                   ``stages.gltf_export.read_scene_parts`` or ``scenemi.core.scene.load_scene``
    scene.ply      every part merged into one mesh, world frame (z up, as it is: no axis change)
    sdf.npz        sdf (nx, ny, nz) float32, min (3,), max (3,): the signed distance (negative
                   inside) on a regular grid, indexed [x, y, z] (PROX's convention), what
                   ``scenemi.core.scene.load_scene`` reads; floor included (a slab under z = 0)
    objects.json   {"frame": "world", "floor": {...}, "objects": [...as objects/objects.json, with
                   "world_bounds"], "sdf": {...}, "raw_motion": {...}, "meta"}
    preview.png    left: the scene's outlines drawn from the video's camera over the background
                   plate; right: a top view with the raw motion's path

The floor is a slab (``FLOOR_THICKNESS`` thick, top at z = 0) over the objects, the camera's
footprint and the motion's path, with ``FLOOR_MARGIN`` around them. The raw motion is checked
against the furniture alone (``raw_motion.inside_frame_ratio``: frames in which some body vertex
is more than ``INSIDE_TOLERANCE`` inside an object), since a real sole sits a few mm under z = 0.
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
from scenemi.core.io.atomic import publish_dir, temp_dir_for, write_json, write_npz
from scenemi.errors import InputError
from stages.gltf_export import Z_UP_TO_Y_UP

PRODUCER = "stages.assemble"
FLOOR_THICKNESS = 0.2
FLOOR_MARGIN = 1.0
SDF_STEP = 0.05           # metres between grid points
SDF_MARGIN = 0.3          # grid reaches this far beyond the parts
SDF_TOP = 2.5             # the grid's top above the floor at least (a standing body's head)
INSIDE_TOLERANCE = 0.02   # body vertices deeper than this inside an object count
CHECK_FRAMES = 120        # frames of the raw motion checked against the furniture
GLB_ROOT = "scenemi_world"  # scene.glb's root node: our z-up world -> glTF's y up


def read_objects(objects_dir: Path) -> dict:
    p = objects_dir / "objects.json"
    rec = read_json_record(p, "objects")
    if not isinstance(rec.get("objects"), list):
        raise InputError(p, "missing the 'objects' list")
    return rec


def object_meshes(objects_dir: Path, rec: dict) -> list[tuple[dict, "object"]]:
    """(record, world-frame trimesh) per object: its object-frame mesh moved by its pose."""
    import trimesh

    out = []
    for o in rec["objects"]:
        path = objects_dir / o["mesh"]
        try:
            m = trimesh.load(path, force="mesh", process=False)
        except Exception as e:  # trimesh raises many kinds
            raise InputError(path, f"not a readable mesh ({type(e).__name__}: {e}) of object {o.get('id')}") from None
        if not len(m.faces):
            raise InputError(path, f"object {o.get('id')}'s mesh has no faces")
        pose = np.asarray(o["pose"], dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise InputError(objects_dir / "objects.json", f"object {o.get('id')}: 'pose' must be a 4x4")
        m = m.copy()
        m.apply_transform(pose)
        out.append((o, m))
    return out


def floor_slab(points_xy: np.ndarray):
    """A box under z = 0 over the given floor points plus a margin (axis-aligned)."""
    import trimesh

    lo = points_xy.min(0) - FLOOR_MARGIN
    hi = points_xy.max(0) + FLOOR_MARGIN
    ext = [hi[0] - lo[0], hi[1] - lo[1], FLOOR_THICKNESS]
    tf = np.eye(4)
    tf[:3, 3] = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -FLOOR_THICKNESS / 2]
    return trimesh.creation.box(extents=ext, transform=tf)


def sdf_grid(meshes: list, step: float = SDF_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance of the union of closed meshes on a grid over their bounds: (sdf [x, y, z],
    min, max). Each point's value is the minimum over the parts (the union's SDF outside; inside,
    the deepest part's)."""
    from scenemi.core.scene import Scene

    lo = np.min([m.bounds[0] for m in meshes], 0) - SDF_MARGIN
    hi = np.max([m.bounds[1] for m in meshes], 0) + SDF_MARGIN
    hi[2] = max(hi[2], SDF_TOP)
    n = np.maximum(2, np.ceil((hi - lo) / step).astype(int) + 1)
    hi = lo + (n - 1) * step
    axes = [np.linspace(lo[k], hi[k], n[k]) for k in range(3)]
    P = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    sdf = np.full(len(P), np.inf)
    for m in meshes:
        sdf = np.minimum(sdf, Scene.from_mesh(m).sdf(P))
    return sdf.reshape(tuple(n)).astype(np.float32), lo, hi


def body_inside(furniture: list, motion, body, frames: np.ndarray) -> dict:
    """Frames (of ``frames``) where the raw body is inside the furniture, and how deep."""
    from scenemi.core.scene import Scene

    if not furniture:
        return {"frames_checked": int(len(frames)), "inside_frame_ratio": 0.0, "max_depth_m": 0.0}
    import trimesh

    scene = Scene.from_mesh(trimesh.util.concatenate(furniture))
    V = np.asarray(body.pose(motion.local_rotmats[frames], motion.transl[frames], motion.skeleton))
    d = scene.sdf(V.reshape(-1, 3)).reshape(V.shape[:2])
    inside = (d < -INSIDE_TOLERANCE).any(1)
    return {"frames_checked": int(len(frames)), "inside_frame_ratio": float(inside.mean()),
            "max_depth_m": float(max(0.0, -d.min()))}


def scene_glb(named_meshes: list[tuple[str, "object"]]) -> bytes:
    """Binary glTF of (name, world-frame trimesh) pairs, y up as glTF requires: one root node
    ``GLB_ROOT`` whose matrix is ``Z_UP_TO_Y_UP`` ((x, y, z) -> (x, z, -y)), and under it one node
    per mesh, named as given, its vertices our world coordinates (z up, metres) and its own
    visual (colours) kept."""
    import trimesh

    scene = trimesh.Scene(metadata={"frame": "world", "units": "m", "producer": PRODUCER,
                                    "up": f"glTF y up; z up inside the root node {GLB_ROOT!r}"})
    root = np.eye(4)
    root[:3, :3] = Z_UP_TO_Y_UP
    scene.graph.update(frame_from=scene.graph.base_frame, frame_to=GLB_ROOT, matrix=root)
    for name, m in named_meshes:
        scene.add_geometry(m, node_name=name, geom_name=name, parent_node_name=GLB_ROOT)
    return scene.export(file_type="glb")


def _colour(k: int) -> np.ndarray:
    rng = np.random.default_rng(1000 + k)
    return np.r_[rng.integers(70, 230, 3), 255].astype(np.uint8)


def preview(path: Path, background: np.ndarray | None, K: np.ndarray, cam2world: np.ndarray, width: int, height: int,
            parts: list[tuple[str, "object"]], path_xy: np.ndarray | None) -> None:
    """The scene seen from the camera over the plate (filled, see-through, outlined), and from above."""
    from stages.geometry import project_points as project

    img = background.copy() if background is not None else np.full((height, width, 3), 255, np.uint8)
    over = img.copy()
    # each object's projected triangles once, far objects first (the floor is only drawn from above)
    drawn = []
    for k, (name, m) in enumerate(parts):
        if name == "floor":
            continue
        uv, z = project(np.asarray(m.vertices), K, cam2world)
        F = np.asarray(m.faces)
        tri = np.round(uv[F[(z[F] > 0.05).all(1)]]).astype(np.int32)
        drawn.append((float(np.median(z)), k, name, tri, tuple(int(x) for x in _colour(k)[:3])[::-1]))
    drawn.sort(key=lambda d: d[:2], reverse=True)
    for _, _, _, tri, c in drawn:
        for t in tri:   # one by one: a single fillPoly of many triangles fills by parity
            cv2.fillConvexPoly(over, t, c)
    img = cv2.addWeighted(over, 0.45, img, 0.55, 0)
    fs = 0.55 * max(1.0, width / 640)
    for _, _, name, tri, c in drawn:
        mask = np.zeros((height, width), np.uint8)
        for t in tri:
            cv2.fillConvexPoly(mask, t, 1)
        cnt, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cnt, -1, c, 2)
        if cnt:
            x, y, _, _ = cv2.boundingRect(max(cnt, key=cv2.contourArea))
            cv2.putText(img, name, (x + 3, y + 16), cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(img, name, (x + 3, y + 16), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), 1, cv2.LINE_AA)
    # top view
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5 * height / width * 1.4), dpi=100)
    for k, (name, m) in enumerate(parts):
        V = np.asarray(m.vertices)
        if name == "floor":
            ax.add_patch(plt.Rectangle(V[:, :2].min(0), *np.ptp(V[:, :2], 0), color="0.92", zorder=0))
            continue
        from scipy.spatial import ConvexHull

        hull = V[ConvexHull(V[:, :2]).vertices, :2]
        ax.fill(hull[:, 0], hull[:, 1], color=_colour(k)[:3] / 255.0, alpha=0.8, zorder=2)
        ax.text(*hull.mean(0), name, fontsize=7, ha="center", va="center", zorder=4)
    if path_xy is not None and len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="tab:red", lw=1.5, zorder=3, label="raw motion (pelvis)")
        ax.plot(*path_xy[0], "o", color="tab:red", ms=4, zorder=3)
    C = cam2world[:3, 3]
    fwd = cam2world[:3, 2]
    ax.plot(C[0], C[1], "k^", ms=7, zorder=5, label="camera")
    ax.arrow(C[0], C[1], 0.6 * fwd[0], 0.6 * fwd[1], head_width=0.12, color="k", zorder=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("top view (world, z up)", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.canvas.draw()
    top = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    plt.close(fig)
    top = cv2.resize(top, (int(top.shape[1] * height / top.shape[0]), height))
    cv2.imwrite(str(path), np.concatenate([img, cv2.cvtColor(top, cv2.COLOR_RGB2BGR)], 1))


def run(objects_dir: str | os.PathLike, camera_json: str | os.PathLike, motion_npz: str | os.PathLike | None,
        out_dir: str | os.PathLike, cfg: dict | None = None, log: logging.Logger | None = None,
        background: str | os.PathLike | None = None) -> dict:
    """Assemble the scene (see the module docstring). ``cfg``: ``scene_sdf_step`` (m). Returns
    the scene's objects.json record."""
    import trimesh

    cfg = dict(cfg or {})
    log = log or get_logger(PRODUCER)
    objects_dir, out_dir = Path(objects_dir), Path(out_dir)
    t0 = time.perf_counter()
    rec = read_objects(objects_dir)
    cam = read_camera_json(camera_json)
    M = cam["cam2world_array"]
    M0 = M if M.ndim == 2 else M[0]
    parts = object_meshes(objects_dir, rec)
    motion = None
    if motion_npz is not None:
        from scenemi.core.motion import load_motion

        motion = load_motion(motion_npz)
    pts = [M.reshape(-1, 4, 4)[:, :2, 3]]
    for _, m in parts:
        pts.append(np.asarray(m.vertices)[:, :2])
    if motion is not None:
        pts.append(motion.transl[:, :2])
    floor = floor_slab(np.concatenate(pts))
    if not parts:
        log.warning("no objects: the scene is the floor only")
    meshes = [m for _, m in parts] + [floor]
    step = float(cfg.get("scene_sdf_step", SDF_STEP))
    sdf, lo, hi = sdf_grid(meshes, step)
    log.info("sdf: %s grid at %.2f m over %s..%s m", "x".join(map(str, sdf.shape)), step,
             np.round(lo, 2).tolist(), np.round(hi, 2).tolist())
    check = None
    if motion is not None:
        from scenemi.core.body import BodyModel

        frames = np.unique(np.linspace(0, len(motion) - 1, min(CHECK_FRAMES, len(motion))).round().astype(int))
        check = body_inside([m for _, m in parts], motion, BodyModel.load(), frames)
        log.info("raw motion inside an object in %.1f%% of %d frames checked (deepest %.2f m)",
                 100 * check["inside_frame_ratio"], check["frames_checked"], check["max_depth_m"])

    named = []
    for k, (o, m) in enumerate(parts):
        mm = m.copy()
        mm.visual.face_colors = _colour(k)
        named.append((o["id"], mm))
    fm = floor.copy()
    fm.visual.face_colors = np.array([200, 200, 200, 255], np.uint8)
    named.append(("floor", fm))
    objs = []
    for o, m in parts:
        objs.append({**o, "world_bounds": np.asarray(m.bounds).tolist()})
    out_rec = {"frame": "world", "units": "m",
               "floor": {"z": 0.0, "thickness": FLOOR_THICKNESS, "bounds": np.asarray(floor.bounds).tolist()},
               "objects": objs, "n_objects": len(objs),
               "sdf": {"file": "sdf.npz", "shape": list(sdf.shape), "step_m": step, "min": lo.tolist(),
                       "max": hi.tolist(), "floor_included": True},
               "raw_motion": check, "seconds": None,
               "meta": {"producer": PRODUCER, "objects": str(objects_dir), "camera": str(camera_json)}}
    bg = None
    if not cam.get("static", True) and M.ndim == 3:   # moving: the scene is drawn from frame 0's camera
        frame0 = objects_dir.resolve().parent / "frames" / "000000.jpg"
        background = frame0 if frame0.is_file() else None
    if background is not None:
        bgi = cv2.imread(str(background))
        if bgi is not None and bgi.shape[:2] == (cam["height"], cam["width"]):
            bg = bgi
    tmp = temp_dir_for(out_dir)
    try:
        (tmp / "scene.glb").write_bytes(scene_glb(named))
        trimesh.util.concatenate(meshes).export(tmp / "scene.ply")
        write_npz(tmp / "sdf.npz", {"frame": "world", "units": "m", "producer": PRODUCER, "indexing": "xyz"},
                  sdf=sdf, min=lo, max=hi)
        preview(tmp / "preview.png", bg, cam["K_array"], M0, cam["width"], cam["height"],
                [(o["id"], m) for o, m in parts] + [("floor", floor)],
                None if motion is None else motion.transl[:, :2])
        out_rec["seconds"] = round(time.perf_counter() - t0, 2)
        write_json(tmp / "objects.json", out_rec)
        publish_dir(tmp, out_dir)
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("scene: floor and %d objects, %.1f s", len(objs), out_rec["seconds"])
    return out_rec
