"""Stage ``objects``: catalogue retrieval by silhouette (yaw, scale, position), extrusion of masks
with depth, the external mesh command (one that works, ones that fail), the supports a sitting
motion implies, and run() end to end on a small synthetic scene.

Everything is built here: a tiny furniture library of boxes, a camera 1.5 m above the floor
looking 15 degrees down, masks and depth maps ray-cast with open3d (an independent renderer, not
the stage's own rasteriser)."""
from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from scenemi.core.motion import Motion, save_motion
from scenemi.data.rooms import FurnitureItem, FurnitureLibrary, synthetic_sit_motion
from scenemi.data.synthetic import synthetic_motion
from scenemi.errors import InputError
from stages.geometry import world_from_floor
from stages.objects import completion, extrude, retrieval, run
from stages.objects.external import ExternalMeshError
from stages.objects.shapes import FreeSpace, from_item
from stages.objects.silhouette import Camera, render_silhouette, visible_iou

from helpers import legs, union_of_boxes

W, H, F = 480, 360, 450.0
TILT = math.radians(15)


def _camera() -> Camera:
    K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])
    up_cam = np.array([0.0, -math.cos(TILT), -math.sin(TILT)])        # world up in the camera frame
    return Camera(K, world_from_floor(up_cam, 1.5), W, H)


def _item(rid, name, kind, mesh) -> FurnitureItem:
    v = np.asarray(mesh.vertices, float)
    v = v - [(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2, v[:, 2].min()]
    return FurnitureItem(id=rid, name=name, category="test", kind=kind, vertices=v.astype(np.float32),
                         faces=np.asarray(mesh.faces, np.int32), size=v.max(0) - v.min(0))


@pytest.fixture(scope="module")
def library() -> FurnitureLibrary:
    # a chair (back at -y: not symmetric), a table, a stool; boxes that touch but do not overlap
    chair = union_of_boxes([((-0.225, -0.225, 0.42), (0.225, 0.225, 0.46)), ((-0.225, -0.225, 0.46), (0.225, -0.185, 0.9))]
                   + legs(0.45, 0.45, 0.42))
    table = union_of_boxes([((-0.5, -0.3, 0.7), (0.5, 0.3, 0.74))] + legs(1.0, 0.6, 0.7))
    stool = union_of_boxes([((-0.175, -0.175, 0.6), (0.175, 0.175, 0.64))] + legs(0.35, 0.35, 0.6))
    items = [_item("c1", "Chair", "chair", chair), _item("t1", "Table", "table", table),
             _item("s1", "Stool", "stool", stool)]
    items[1].top_height = 0.74
    return FurnitureLibrary(items)


def _cast(cam: Camera, meshes, floor: bool = False):
    """One ray per pixel of ``cam`` at world-frame meshes [(V, F)] (and the floor z = 0), by open3d
    ray casting: (geometry index per pixel (H, W): the mesh's place in ``meshes``, -1 the floor,
    -2 nothing; hit distance (H, W), one unit = one metre of camera depth; face normals (H, W, 3);
    the rays' directions (H, W, 3))."""
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    gid = [rc.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(Fc, np.uint32)))
           for V, Fc in meshes]
    fid = None
    if floor:
        fv = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], np.float32)
        fid = rc.add_triangles(o3d.core.Tensor(fv), o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], np.uint32)))
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = cam.rays(np.stack([u.ravel(), v.ravel()], 1))
    rays = np.concatenate([np.broadcast_to(cam.centre, d.shape), d], 1).astype(np.float32)
    ans = rc.cast_rays(o3d.core.Tensor(rays))
    t = ans["t_hit"].numpy().reshape(H, W)
    g = ans["geometry_ids"].numpy().reshape(H, W).astype(np.int64)
    ids = np.full((H, W), -2)
    for i, k in enumerate(gid):
        ids[(g == k) & np.isfinite(t)] = i
    if fid is not None:
        ids[(g == fid) & np.isfinite(t)] = -1
    normals = ans["primitive_normals"].numpy().reshape(H, W, 3).astype(np.float64)
    return ids, t, normals, d.reshape(H, W, 3)


def _raycast(cam: Camera, meshes, floor: bool = True):
    """(ids (H, W) int: index of the mesh hit, -1 floor, -2 nothing; depth (H, W) along the camera
    axis) of world-frame meshes [(V, F)]."""
    ids, t, _, _ = _cast(cam, meshes, floor)
    return ids, np.where(np.isfinite(t), t, np.nan).astype(np.float32)


def _placed(item, yaw_deg, scale, x, y, z=0.0):
    p = (math.radians(yaw_deg), x, y, math.log(scale))
    return retrieval.place(np.asarray(item.vertices, float), p, z), np.asarray(item.faces)


def _yaw_err(a_deg, b_deg, period=360.0):
    d = (a_deg - b_deg) % period
    return min(d, period - d)


# ----------------------------------------------------------------------------------------------
# (a) retrieval and alignment
# ----------------------------------------------------------------------------------------------

def test_render_matches_raycast(library):
    """The fast rasteriser agrees with ray casting (IoU > 0.9 at 480x360, both culled and not)."""
    cam = _camera()
    V, Fc = _placed(library["c1"], 30, 1.0, 0.2, 3.0)
    ids, _ = _raycast(cam, [(V, Fc)], floor=False)
    for cull in (True, False):
        sil = render_silhouette(cam, V, Fc, cull=cull)
        assert visible_iou(sil, ids == 0) > 0.9


@pytest.mark.parametrize("cid,yaw,scale,x,y,period", [("c1", 37.0, 1.15, 0.3, 3.0, 360.0),
                                                      ("t1", -110.0, 0.9, -0.4, 3.6, 180.0)])
def test_retrieval_recovers_yaw_scale_position(library, cid, yaw, scale, x, y, period):
    cam = _camera()
    V, Fc = _placed(library[cid], yaw, scale, x, y)
    ids, _ = _raycast(cam, [(V, Fc)], floor=False)
    mask = ids == 0
    shapes = [from_item(it) for it in library]
    target = retrieval.make_target(cam, mask)
    best, ranking = retrieval.retrieve(target, shapes, library[cid].kind)
    assert best.shape.id == cid, ranking
    assert _yaw_err(math.degrees(best.yaw), yaw, period) < 10.0      # modulo the shape's symmetry
    assert abs(best.scale / scale - 1) < 0.10
    assert np.hypot(best.params[1] - x, best.params[2] - y) < 0.15
    assert best.iou > 0.85
    assert best.evals > 0 and best.seconds / best.evals < 0.05      # ms per silhouette, not seconds


def test_retrieval_ignores_hidden_pixels(library):
    """A person in front of the chair hides its right part: with those pixels left out of the IoU
    the pose is still found."""
    cam = _camera()
    V, Fc = _placed(library["c1"], -50.0, 1.0, 0.0, 3.2)
    ids, _ = _raycast(cam, [(V, Fc)], floor=False)
    full = ids == 0
    cols = np.flatnonzero(full.any(0))
    person = np.zeros_like(full)
    person[:, cols[0] + int(0.6 * (cols[-1] - cols[0])):] = True             # 40% of it hidden
    mask = full & ~person
    target = retrieval.make_target(cam, mask, person)
    assert not target.trusted[1]                                              # the right side is a cut
    best, _ = retrieval.retrieve(target, [from_item(library["c1"])], "chair")
    assert _yaw_err(math.degrees(best.yaw), -50.0) < 10.0
    assert abs(best.scale - 1) < 0.1
    assert visible_iou(render_silhouette(cam, retrieval.place(best.shape.vertices, best.params), best.shape.faces),
                       full) > 0.8                                            # the hidden part is there too


def test_free_space_penalises_a_chair_in_the_body(library):
    motion = synthetic_motion(30, speed=0.0)                   # standing at the origin
    free = FreeSpace.from_motion(motion, frames=10)
    pel = motion.joints[0, 0]
    assert free.inside(pel[None])[0] and not free.inside(pel[None] + [2.0, 0, 0])[0]
    cam = _camera()
    shape = from_item(library["c1"])
    V, Fc = _placed(library["c1"], 0.0, 1.0, 0.0, 3.0)
    ids, _ = _raycast(cam, [(V, Fc)], floor=False)
    target = retrieval.make_target(cam, ids == 0, free=free)
    clear = retrieval.evaluate(target, shape, (0.0, 0.0, 3.0, 0.0))
    hit = retrieval.evaluate(target, shape, (0.0, pel[0], pel[1], 0.0))
    assert clear[2] == 0.0 and hit[2] > 0.05


# ----------------------------------------------------------------------------------------------
# (b) extrusion
# ----------------------------------------------------------------------------------------------

def _box_world(size, yaw_deg, x, y, z=0.0):
    m = trimesh.creation.box(extents=size)
    v = np.asarray(m.vertices) + [0, 0, size[2] / 2]
    return retrieval.place(v, (math.radians(yaw_deg), x, y, 0.0), z), np.asarray(m.faces)


def test_extrusion_recovers_box_footprint_and_height():
    cam = _camera()
    size = (0.6, 0.4, 0.5)
    V, Fc = _box_world(size, 20.0, 0.3, 3.0)
    ids, depth = _raycast(cam, [(V, Fc)])
    shape, params, info = extrude.extrude(cam, ids == 0, depth, shape_id="obj00")
    got = np.sort(shape.size[:2])
    assert np.allclose(got, np.sort(size[:2]), rtol=0.1), info
    assert abs(shape.size[2] - size[2]) < 0.1 * size[2]
    assert np.hypot(params[1] - 0.3, params[2] - 3.0) < 0.08
    assert _yaw_err(math.degrees(params[0]), 20.0, 90.0) < 10.0             # a box: modulo 90 degrees
    # without depth: the front plane through the floor contact; the width still holds
    shape2, _, info2 = extrude.extrude(cam, ids == 0, None)
    assert info2["lift"] == "front_plane"
    assert shape2.size[2] > 0.4 and max(shape2.size[:2]) < 1.2
    assert min(shape2.size[:2]) > 0.3 and not info2["top_seen"]           # unseen depth: about the width


def test_extrusion_needs_depth_or_contact():
    cam = _camera()
    mask = np.zeros((H, W), bool)
    mask[:5, 200:220] = True                                  # above the horizon, no depth
    with pytest.raises(ValueError):
        extrude.extrude(cam, mask, None)


# ----------------------------------------------------------------------------------------------
# (d) completion
# ----------------------------------------------------------------------------------------------

def test_completion_supports_a_sit_not_a_stand():
    from scenemi.core.body import BodyModel

    body = BodyModel.load()
    sit = synthetic_sit_motion(n_hold=40)
    assert 0.45 < sit.joints[-1, 0, 2] < 0.65                 # pelvis about 0.57 m
    sups = completion.find_supports(sit, body)
    assert len(sups) == 1 and sups[0]["type"] == "sit"
    s = sups[0]
    assert 0.3 < s["top"] < sit.joints[-1, 0, 2] - 0.05       # under the pelvis, by a margin
    assert np.hypot(*(np.array(s["centre"]) - sit.joints[-1, 0, :2])) < 0.15
    assert completion.find_supports(synthetic_motion(60, speed=0.0), body) == []
    assert completion.find_supports(synthetic_motion(60), body) == []        # walking
    # a chair already there carries it
    chair = {"id": "obj00", "pose": retrieval.pose_matrix(0.0, *s["centre"]), "size": [0.45, 0.45, 0.9]}
    far = {"id": "obj01", "pose": retrieval.pose_matrix(0.0, 3.0, 3.0), "size": [0.45, 0.45, 0.9]}
    assert completion.is_supported(s, [far, chair]) == "obj00"
    assert completion.is_supported(s, [far]) is None


def _lying(pelvis_z: float) -> Motion:
    """A still body lying on its back along +y (head toward +y), pelvis at ``pelvis_z``."""
    from scenemi.core import rotations as rot

    m = synthetic_motion(30, speed=0.0, amplitude=0.0)
    rx = rot.axis_angle_to_matrix(np.array([-math.pi / 2, 0.0, 0.0]))      # upright -> on the back
    local = m.local_rotmats.copy()
    local[:, 0] = rx @ local[:, 0]
    return Motion(local, np.tile([0.0, 0.0, pelvis_z], (len(m), 1)), m.skeleton, m.fps)


def test_completion_supports_lying_above_the_floor():
    from scenemi.core.body import BodyModel

    body = BodyModel.load()
    bed = _lying(0.62)
    assert abs(bed.joints[0, 15, 2] - 0.62) < 0.2 and bed.joints[0, 15, 1] > 0.4     # head level, toward +y
    sups = completion.find_supports(bed, body)
    assert len(sups) == 1 and sups[0]["type"] == "lie"
    s = sups[0]
    assert 0.35 < s["top"] < 0.62 and s["size"][1] > 1.5                            # as long as the body
    assert completion.find_supports(_lying(0.12), body) == []                        # on the floor


# ----------------------------------------------------------------------------------------------
# (e) run() end to end, (c) the external backend
# ----------------------------------------------------------------------------------------------

CHAIR_POSE = (25.0, 1.0, 0.55, 3.0)          # yaw deg, scale, x, y
BOX = ((0.5, 0.4, 0.45), -10.0, -0.6, 3.3)   # size, yaw deg, x, y
LAPTOP = (0.3, 0.22, 0.03)
SPEAKER = ((0.3, 0.3, 1.0), 0.0, -0.6, 4.3)   # behind the box: its bottom hidden by it
STOOL_POSE = (10.0, 1.0, 0.9, 3.6)


def _scene(root: Path, library, *, objects=("chair", "box", "laptop"), motion=None) -> Path:
    """A video folder: detect/ (objects.json + masks), depth/depth.npz, camera/camera.json,
    segment/background.jpg and, when given, hmr/motion_raw.npz. Returns detect/."""
    cam = _camera()
    meshes, labels = [], []
    if "chair" in objects:
        yaw, s, x, y = CHAIR_POSE
        meshes.append(_placed(library["c1"], yaw, s, x, y))
        labels.append("chair")
    if "box" in objects:
        size, yaw, x, y = BOX
        meshes.append(_box_world(size, yaw, x, y))
        labels.append("unknown")
    if "laptop" in objects:
        size, yaw, x, y = BOX
        meshes.append(_box_world(LAPTOP, yaw, x, y, size[2]))
        labels.append("laptop")
    if "speaker" in objects:
        size, yaw, x, y = SPEAKER
        meshes.append(_box_world(size, yaw, x, y))
        labels.append("speaker")
    if "stool" in objects:                   # a stool no detector names
        yaw, s, x, y = STOOL_POSE
        meshes.append(_placed(library["s1"], yaw, s, x, y))
        labels.append("unknown")
    ids, depth = _raycast(cam, meshes)
    det = root / "detect"
    (det / "masks").mkdir(parents=True)
    recs = []
    for i, lab in enumerate(labels):
        m = ids == i
        ys, xs = np.nonzero(m)
        name = f"masks/obj{i:02d}.png"
        cv2.imwrite(str(det / name), (m * 255).astype(np.uint8))
        recs.append({"id": f"obj{i:02d}", "label": lab, "label_source": "test", "score": 0.9,
                     "box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1], "mask": name,
                     "mask_area": int(m.sum()), "sources": ["test"]})
    (det / "objects.json").write_text(json.dumps({"image": "background", "width": W, "height": H, "objects": recs,
                                                  "floor_mask": "floor.png", "n_objects": len(recs), "meta": {}}))
    (root / "depth").mkdir()
    np.savez(root / "depth" / "depth.npz", depth=depth, source=np.where(ids >= 0, 2, 1).astype(np.uint8),
             meta=np.array(json.dumps({"frame": "camera", "units": "m"})))
    (root / "camera").mkdir()
    (root / "camera" / "camera.json").write_text(json.dumps({
        "K": cam.K.tolist(), "width": W, "height": H, "static": True, "cam2world": cam.cam2world.tolist(),
        "camera_height": 1.5}))
    (root / "segment").mkdir()
    plate = np.full((H, W, 3), 80, np.uint8)
    plate[ids == -1] = (120, 140, 120)
    for i in range(len(labels)):
        plate[ids == i] = (40 + 60 * i, 90, 200 - 50 * i)
    cv2.imwrite(str(root / "segment" / "background.jpg"), plate)
    if motion is not None:
        (root / "hmr").mkdir()
        save_motion(root / "hmr" / "motion_raw.npz", motion)
    return det


def _sit_at(x, y) -> Motion:
    m = synthetic_sit_motion(n_hold=40)
    return Motion(m.local_rotmats, m.transl + [x, y, 0.0], m.skeleton, m.fps)


def _paths(root: Path):
    motion = root / "hmr" / "motion_raw.npz"
    return (root / "detect", root / "depth" / "depth.npz", root / "camera" / "camera.json",
            motion if motion.exists() else None, root / "objects")


def test_run_end_to_end(tmp_path, library):
    root = tmp_path / "video"
    _scene(root, library, motion=_sit_at(-1.6, 3.8))
    res = run(*_paths(root), library=library)
    out = root / "objects"
    rec = json.loads((out / "objects.json").read_text())
    assert rec == json.loads(json.dumps(res)) and rec["frame"] == "world"
    objs = {o["id"]: o for o in rec["objects"]}
    assert list(objs) == ["obj00", "obj01", "obj02", "obj03"]
    chair, box, laptop, sup = objs["obj00"], objs["obj01"], objs["obj02"], objs["obj03"]
    # the chair: retrieved, turned, placed
    assert chair["source"] == "catalogue" and chair["catalogue_id"] == "c1"
    assert chair["mask_iou"] > 0.85
    assert _yaw_err(chair["yaw_deg"], CHAIR_POSE[0]) < 10.0
    assert np.hypot(chair["pose"][0][3] - CHAIR_POSE[2], chair["pose"][1][3] - CHAIR_POSE[3]) < 0.15
    # the unknown box: extruded on the floor; the laptop: on the box
    size, _, bx, by = BOX
    assert box["source"] == "extruded" and box["base_z"] == 0.0 and box["mask_iou"] > 0.7
    assert abs(box["size"][2] - size[2]) < 0.1 * size[2]
    assert laptop["source"] == "extruded" and laptop["on"] == "obj01"
    assert abs(laptop["base_z"] - box["top_z"]) < 1e-6 and abs(laptop["base_z"] - size[2]) < 0.06
    # the person sits where nothing is: a support
    assert sup["source"] == "support" and sup["label"] == "support" and sup["mask_iou"] is None
    assert 0.3 < sup["size"][2] < 0.5 and np.hypot(sup["centre"][0] + 1.6, sup["centre"][1] - 3.5) < 0.3
    for o in rec["objects"]:
        M = np.asarray(o["pose"])
        assert np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-5)        # rigid: scale is in the mesh
        m = trimesh.load(out / o["mesh"], force="mesh")
        lo, hi = m.bounds
        assert abs(lo[2]) < 1e-5 and np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-4)
        assert np.allclose(hi - lo, o["size"], atol=1e-3)
    assert cv2.imread(str(out / "overlay.jpg")) is not None
    assert not [p for p in root.iterdir() if p.name.startswith(".objects")]           # no temp folders left


def test_run_sitting_on_the_chair_adds_no_support(tmp_path, library):
    from scenemi.data.synthetic import _rz

    yaw, s, x, y = CHAIR_POSE
    # the synthetic sit (facing +y, pelvis 0.57 m, buttocks 0.40 m) turned with the chair, its
    # pelvis over the seat's centre and raised 7 cm onto the seat (0.46 m)
    sit = synthetic_sit_motion(n_hold=40)
    Rz = _rz(math.radians(yaw))
    local = sit.local_rotmats.copy()
    local[:, 0] = Rz @ local[:, 0]
    pel = Rz @ sit.joints[-1, 0]
    t = sit.transl @ Rz.T + [x - pel[0], y - pel[1], 0.07]
    root = tmp_path / "video"
    _scene(root, library, objects=("chair",), motion=Motion(local, t, sit.skeleton, sit.fps))
    res = run(*_paths(root), library=library)
    assert [o["id"] for o in res["objects"]] == ["obj00"]
    chair = res["objects"][0]
    assert chair["source"] == "catalogue" and _yaw_err(chair["yaw_deg"], yaw) < 10.0
    assert chair["fit"]["collision"] < 0.02                  # contact, not collision
    assert res["meta"]["supports"] and res["meta"]["supports"][0]["carried_by"] == "obj00"


def test_run_without_catalogue_extrudes_and_no_objects(tmp_path, library):
    root = tmp_path / "a"
    _scene(root, library, objects=("chair",))
    res = run(*_paths(root), {"objects_backend": "extrude"})  # no catalogue retrieval
    assert res["objects"][0]["source"] == "extruded"
    # zero objects: an empty list
    det = root / "detect" / "objects.json"
    rec = json.loads(det.read_text())
    rec["objects"], rec["n_objects"] = [], 0
    det.write_text(json.dumps(rec))
    res = run(*_paths(root), library=library)
    assert res["objects"] == [] and json.loads((root / "objects" / "objects.json").read_text())["objects"] == []


def test_run_behind_is_not_on(tmp_path, library):
    """A speaker behind the box, its bottom edge hidden by the box: in the image it meets the box
    as the laptop does, but it stands on the floor (with depth: placed there; without: its
    bottom lands beyond the box, so not on it, and with no contact and no depth it is skipped)."""
    root = tmp_path / "v"
    _scene(root, library, objects=("box", "speaker"))
    res = run(*_paths(root), library=library)
    sp = {o["id"]: o for o in res["objects"]}["obj01"]
    assert sp["on"] is None and sp["base_z"] == 0.0
    assert abs(sp["size"][2] - 1.0) < 0.1 and abs(sp["centre"][1] - SPEAKER[3]) < 0.2
    d, _, camj, motion, out = _paths(root)
    res = run(d, None, camj, motion, out, library=library)
    got = {o["id"]: o for o in res["objects"]}
    assert "obj01" not in got or got["obj01"]["on"] is None
    assert [s["id"] for s in res["meta"]["skipped"]] in ([], ["obj01"])


def test_person_occlusion(tmp_path):
    from stages.objects.stage import person_occlusion

    seg = tmp_path / "segment"
    (seg / "person").mkdir(parents=True)
    for i in range(10):
        m = np.zeros((40, 60), np.uint8)
        m[10:30, 20:30] = 255                          # always there: the plate never saw it
        if i < 5:
            m[10:30, 40:50] = 255                      # half the time: seen
        cv2.imwrite(str(seg / "person" / f"{i:06d}.png"), m)
    occ = person_occlusion(seg, (40, 60), 0.9)
    assert occ[20, 25] and not occ[20, 45] and not occ[5, 5]
    assert person_occlusion(tmp_path / "none", (40, 60), 0.9) is None


def test_run_bad_input(tmp_path, library):
    root = tmp_path / "v"
    _scene(root, library, objects=("box",))
    d, depth, camj, motion, out = _paths(root)
    with pytest.raises(InputError, match="camera.json"):
        run(d, depth, root / "camera" / "nope.json", motion, out)
    (d / "masks" / "obj00.png").unlink()
    with pytest.raises(InputError, match="obj00"):
        run(d, depth, camj, motion, out)
    with pytest.raises(InputError, match="objects.json"):
        run(tmp_path / "nowhere", depth, camj, motion, out)
    assert not out.exists()


MESH_SCRIPT = '''
import argparse, sys
ap = argparse.ArgumentParser()
ap.add_argument("--image"); ap.add_argument("--mask"); ap.add_argument("--out")
a = ap.parse_args()
import cv2
assert cv2.imread(a.image) is not None and cv2.imread(a.mask, 0) is not None
# a y-up box (as generators write them), 1.2 wide, 1.0 tall, 0.8 deep, somewhere off-centre
x0, x1, y0, y1, z0, z1 = 2.0, 3.2, 5.0, 6.0, -0.4, 0.4
v = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4),
     (1, 5, 7), (1, 7, 3)]
with open(a.out, "w") as fh:
    fh.write("ply\\nformat ascii 1.0\\nelement vertex 8\\nproperty float x\\nproperty float y\\nproperty float z\\n"
             "element face 12\\nproperty list uchar int vertex_indices\\nend_header\\n")
    fh.writelines(f"{p[0]} {p[1]} {p[2]}\\n" for p in v)
    fh.writelines(f"3 {i} {j} {k}\\n" for i, j, k in f)
'''


def test_external_backend(tmp_path, library):
    root = tmp_path / "v"
    _scene(root, library, objects=("box",))
    good = tmp_path / "mesh_ok.py"
    good.write_text(MESH_SCRIPT)
    cfg = {"objects_backend": "external",
           "objects_external_command": f"{sys.executable} {good} --image {{crop}} --mask {{mask}} --out {{mesh}}"}
    res = run(*_paths(root), cfg=cfg)
    o = res["objects"][0]
    assert o["source"] == "external" and o["mask_iou"] > 0.7
    assert abs(o["size"][2] - BOX[0][2]) < 0.15 * BOX[0][2]
    m = trimesh.load(root / "objects" / o["mesh"], force="mesh")
    assert abs(m.bounds[0][2]) < 1e-6 and np.allclose(m.bounds.mean(0)[:2], 0, atol=1e-6)

    bad = tmp_path / "mesh_fail.py"
    bad.write_text("import sys\nsys.stderr.write('model weights not found\\n')\nsys.exit(3)\n")
    out = root / "objects"
    cfg["objects_external_command"] = f"{sys.executable} {bad} {{crop}} {{mesh}}"
    with pytest.raises(ExternalMeshError, match=r"obj00.*exit 3.*model weights not found"):
        run(*_paths(root), cfg=cfg)
    assert (out / "objects.json").is_file()                         # the earlier result stays
    silent = tmp_path / "mesh_none.py"
    silent.write_text("pass\n")
    cfg["objects_external_command"] = f"{sys.executable} {silent} {{mesh}}"
    with pytest.raises(ExternalMeshError, match="obj00.*wrote no mesh"):
        run(*_paths(root), cfg=cfg)
    junk = tmp_path / "mesh_junk.py"
    junk.write_text("import sys\nopen(sys.argv[1], 'w').write('not a mesh')\n")
    cfg["objects_external_command"] = f"{sys.executable} {junk} {{mesh}}"
    with pytest.raises(ExternalMeshError, match="obj00.*unreadable mesh"):
        run(*_paths(root), cfg=cfg)
    slow = tmp_path / "mesh_slow.py"
    slow.write_text("import time\ntime.sleep(30)\n")
    cfg.update(objects_external_command=f"{sys.executable} {slow}", objects_external_timeout_s=0.5)
    with pytest.raises(ExternalMeshError, match="obj00.*timed out"):
        run(*_paths(root), cfg=cfg)
    cfg["objects_external_command"] = f"{sys.executable} {junk} {{nosuch}}"
    with pytest.raises(InputError, match="placeholder"):
        run(*_paths(root), cfg=cfg)


def test_an_unnamed_object_takes_the_catalogue_shape_that_fits_it(tmp_path, library):
    """Unnamed regions: a catalogue shape of any kind replaces the extruded block only when it fits
    the mask clearly better (the stool); a plain box keeps its block; a region without evidence
    that it stands, or cut by the picture's edge, is not searched."""
    root = tmp_path / "video"
    det = _scene(root, library, objects=("box", "stool"))
    j = json.loads((det / "objects.json").read_text())
    for o in j["objects"]:                  # the detect stage's floor-lines test saw them standing
        o["floor_lines"] = "standing"
    (det / "objects.json").write_text(json.dumps(j))
    rec = run(*_paths(root), library=library)
    box, stool = rec["objects"]
    assert stool["label"] == "stool" and stool["label_source"] == "retrieval"
    assert stool["source"] == "catalogue" and stool["catalogue_id"] == "s1" and stool["mask_iou"] > 0.8
    assert np.hypot(stool["pose"][0][3] - STOOL_POSE[2], stool["pose"][1][3] - STOOL_POSE[3]) < 0.15
    found = stool["fit"]["unknown_search"]
    assert found["taken"] and found["mask_iou"] >= found["block_mask_iou"] + 0.1
    assert box["label"] == "unknown" and box["source"] == "extruded"
    assert box["fit"]["unknown_search"]["taken"] is False
    # the same stool with no evidence that it stands, or cut by the picture's edge: left a block
    for change, why in (({"floor_lines": "undecided"}, "stands"), ({"touches_frame": True}, "edge")):
        j = json.loads((det / "objects.json").read_text())
        j["objects"][1].update({"floor_lines": "standing", "touches_frame": False, **change})
        (det / "objects.json").write_text(json.dumps(j))
        rec = run(*_paths(root), library=library)
        assert rec["objects"][1]["source"] == "extruded" and rec["objects"][1]["label"] == "unknown"
        assert why in rec["objects"][1]["fit"]["unknown_search"]["skipped"]
    # switched off: every unnamed object is a block
    rec = run(*_paths(root), {"objects_unknown_search": False}, library=library)
    assert [o["source"] for o in rec["objects"]] == ["extruded", "extruded"]


def _shaded_plate(cam: Camera, mesh, light=(0.4, -0.7, 0.6), albedo=(180.0, 120.0, 60.0)):
    """(plate BGR float (H, W, 3), mask) of one world-frame mesh on grey, shaded by a distant
    light in the first-order model (0.55 + 0.4 n.l, no clamp)."""
    ids, _, n, d = _cast(cam, [mesh])
    hit = ids == 0
    n *= np.where((n * d).sum(-1, keepdims=True) > 0, -1.0, 1.0)     # toward the camera
    lvec = np.asarray(light, float) / np.linalg.norm(light)
    shade = 0.55 + 0.4 * (n @ lvec)
    plate = np.full((H, W, 3), 90.0)
    plate[hit] = shade[hit, None] * np.asarray(albedo)
    return plate, hit


def test_shading_tells_a_chair_from_the_same_chair_turned(library):
    """The first-order shading fit explains a Lambertian chair's colours in its true pose and much
    less with the chair turned round; the search's tie-break then picks the true pose."""
    from stages.objects import shading

    cam = _camera()
    yaw, s, x, y = CHAIR_POSE
    plate, mask = _shaded_plate(cam, _placed(library["c1"], yaw, s, x, y))
    target = shading.make_shading_target(cam, plate.astype(np.uint8), mask)
    assert target is not None and len(target.rows) > 1000
    shape = from_item(library["c1"])
    V, Fc, _ = shape.search_mesh()
    true = (math.radians(yaw), x, y, math.log(s))
    turned = (math.radians(yaw + 180.0), x, y, math.log(s))
    r_true = shading.shading_r2(target, retrieval.place(V, true), Fc)
    r_turned = shading.shading_r2(target, retrieval.place(V, turned), Fc)
    assert r_true > 0.9 and r_turned < r_true - 0.2
    # a flat grey plate has no contrast: no verdict
    flat = shading.make_shading_target(cam, np.full((H, W, 3), 120, np.uint8), mask)
    assert shading.shading_r2(flat, retrieval.place(V, true), Fc) is None
    # two fits with the same silhouette score: the one that explains the shading wins
    t = retrieval.make_target(cam, mask, plate=plate.astype(np.uint8))
    fits = [retrieval.Fit(shape, np.array(turned), 0.800, 0.80, 0.0), retrieval.Fit(shape, np.array(true), 0.795, 0.795, 0.0)]
    pick = retrieval.shading_choice(t, fits)
    assert pick is fits[1] and pick.shading["changed"] and pick.shading["r2"] > pick.shading["r2_silhouette_best"]
    assert retrieval.shading_choice(t, fits, band=0.001) is fits[0]      # outside the band the silhouette decides


def test_catalogue_fits_say_how_large_the_world_is(caplog):
    """Furniture fitted at 1.10-1.12 times its real size says the world is about 11% too large and
    the person about 11% shorter than the world's scale assumed; an object at the search's scale
    bound, of a kind the search guessed or fitted poorly does not count, and one object is no
    evidence."""
    from stages.objects.stage import scale_evidence

    def rec(scale, src="catalogue", how="objectron", iou=0.85):
        return {"source": src, "scale": scale, "label_source": how, "mask_iou": iou}
    records = [rec(1.10), rec(1.12), rec(0.7), rec(1.0, how="retrieval"), rec(1.0, src="extruded"), rec(0.9, iou=0.4)]
    with caplog.at_level(logging.WARNING, logger="stages.objects"):
        ev = scale_evidence(records, 1.65, (0.7, 1.4), logging.getLogger("stages.objects"))
    assert ev["objects"] == 2 and ev["median_scale"] == pytest.approx(1.11)
    # a detected seat renamed by the near kind that fitted it counts (a detector saw it)
    renamed = {**rec(1.11, how="retrieval"), "detector_label": "chair"}
    assert scale_evidence(records + [renamed], 1.65, (0.7, 1.4))["objects"] == 3
    assert ev["suggested_subject_height_m"] == pytest.approx(1.65 / 1.11, abs=1e-3)
    assert "11% too large" in caplog.text and "1.49 m" in caplog.text
    one = scale_evidence(records[:1], 1.65, (0.7, 1.4))
    assert one["objects"] == 1 and one["median_scale"] is None and one["suggested_subject_height_m"] is None
    # furniture at its real size: no warning
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="stages.objects"):
        ev = scale_evidence([rec(0.99), rec(1.02)], 1.5, (0.7, 1.4), logging.getLogger("stages.objects"))
    assert ev["median_scale"] == pytest.approx(1.005) and not caplog.text
    # fits that scatter (furniture not the catalogue's own: the held-out rooms' 0.87 and 0.78) say
    # nothing, however far their median is from 1; two of three that agree still do
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="stages.objects"):
        ev = scale_evidence([rec(0.8736), rec(0.7756)], 1.498, (0.7, 1.4), logging.getLogger("stages.objects"))
    assert ev["agreeing"] < 2 and not ev["disagrees"] and ev["suggested_subject_height_m"] is None
    assert not caplog.text
    ev = scale_evidence([rec(1.08), rec(1.0917), rec(0.8579)], 1.6246, (0.7, 1.4))
    assert ev["agreeing"] == 2 and ev["disagrees"] and ev["suggested_subject_height_m"] == pytest.approx(1.504, abs=1e-3)


def test_a_near_kind_that_fits_better_names_the_object(tmp_path, library):
    """A stool the detector called a chair: the stool mesh (a near kind of the chair) fits its
    mask better than the chair despite the near-kind penalty, so the object is a stool, and the
    detector's label is kept beside it."""
    root = tmp_path / "video"
    det = _scene(root, library, objects=("stool",))
    j = json.loads((det / "objects.json").read_text())
    j["objects"][0]["label"] = "chair"
    (det / "objects.json").write_text(json.dumps(j))
    (stool,) = run(*_paths(root), library=library)["objects"]
    assert stool["source"] == "catalogue" and stool["catalogue_id"] == "s1"
    assert stool["label"] == "stool" and stool["detector_label"] == "chair" and stool["label_source"] == "retrieval"
    # named right, nothing changes
    j["objects"][0]["label"] = "stool"
    (det / "objects.json").write_text(json.dumps(j))
    (stool,) = run(*_paths(root), library=library)["objects"]
    assert stool["label"] == "stool" and "detector_label" not in stool and stool["label_source"] == "test"
