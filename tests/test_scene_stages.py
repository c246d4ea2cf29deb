"""The scene stages detect (class-agnostic regions), depth and assemble on a ray-cast room with
exact truth (tests/scene_fixture.py)."""
import json
import logging

import cv2
import numpy as np
import pytest
import trimesh

import scene_fixture as F
from scenemi.errors import InputError
from stages import assemble, depth, objects
from stages.detect import regions as R
from stages.detect import stage as detect


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("room")
    r = F.room(tmp)
    rec = detect.run(r["segment"], r["camera_json"], r["motion_npz"], tmp / "detect", {"detectors": []})
    return {**r, "tmp": tmp, "detect": rec}


def test_floor_depth_is_the_floor_planes():
    K, M = F.camera()
    fd = R.floor_depth(K, M, F.WIDTH, F.HEIGHT)
    _, truth, label = F.raycast(K, M, boxes=())
    fl = label == 0
    assert np.isfinite(fd[fl]).all() and np.allclose(fd[fl], truth[fl], rtol=1e-6)
    # above the horizon (the top rows of a camera pitched down 15 deg at f = 260 px: the horizon
    # is 260 tan 15 = 70 px above the centre) no ray meets the floor
    assert np.isnan(fd[: int(F.HEIGHT / 2 - 260 * np.tan(np.radians(15))) - 2]).all()


def test_detect_finds_the_floor_and_every_box(room):
    rec = room["detect"]
    floor = cv2.imread(str(room["tmp"] / "detect" / "floor.png"), 0) > 127
    assert _iou(floor, room["label"] == 0) > 0.95
    assert rec["n_objects"] == len(F.BOXES) == 2
    for k in range(len(F.BOXES)):
        truth = room["label"] == 2 + k
        best = max(_iou(truth, cv2.imread(str(room["tmp"] / "detect" / o["mask"]), 0) > 127) for o in rec["objects"])
        assert best > 0.9, (k, best)
    for o in rec["objects"]:
        assert o["label"] == "unknown" and o["label_source"] == "regions" and o["score"] > 0.8
    assert (room["tmp"] / "detect" / "overlay.jpg").stat().st_size > 1000


def test_detect_leaves_out_an_object_on_pixels_the_plate_never_saw(tmp_path, room):
    """A person who never moved away leaves an inpainted smear in the plate; an object found
    mostly there (here: one of the boxes, marked never seen) is not an object of the room."""
    from pipeline.paths import BACKGROUND_UNSEEN

    r = F.room(tmp_path)
    box = room["label"] == 2
    cv2.imwrite(str(r["segment"] / BACKGROUND_UNSEEN), box.astype(np.uint8) * 255)
    rec = detect.run(r["segment"], r["camera_json"], r["motion_npz"], tmp_path / "detect", {"detectors": []})
    assert rec["n_objects"] == len(F.BOXES) - 1
    assert len(rec["unseen_dropped"]) == 1 and rec["unseen_dropped"][0]["unseen"] > 0.9
    kept = cv2.imread(str(tmp_path / "detect" / rec["objects"][0]["mask"]), 0) > 127
    assert _iou(kept, room["label"] == 3) > 0.9


def test_detect_on_an_empty_room_says_floor_only(tmp_path, caplog):
    r = F.room(tmp_path, boxes=())
    with caplog.at_level(logging.WARNING):
        rec = detect.run(r["segment"], r["camera_json"], r["motion_npz"], tmp_path / "detect", {"detectors": []},
                         log=logging.getLogger("test.detect"))
    assert rec["n_objects"] == 0 and rec["objects"] == []
    assert "floor only" in caplog.text


def test_detect_bad_inputs_name_the_file(tmp_path):
    r = F.room(tmp_path)
    (r["segment"] / "background.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(InputError, match="background.jpg: not a readable image"):
        detect.run(r["segment"], r["camera_json"], r["motion_npz"], tmp_path / "detect", {"detectors": []})
    assert not (tmp_path / "detect").exists()      # nothing half-written
    r["camera_json"].write_text(json.dumps({"K": [[1, 0], [0, 1]], "width": 320, "height": 240, "cam2world": []}))
    with pytest.raises(InputError, match="camera.json: 'K' must be a 3x3"):
        detect.run(r["segment"], r["camera_json"], r["motion_npz"], tmp_path / "detect", {"detectors": []})


def test_merge_names_a_region_by_the_overlapping_detection():
    from types import SimpleNamespace as D

    a = np.zeros((50, 50), bool)
    a[10:30, 10:30] = True
    b = np.zeros((50, 50), bool)
    b[35:45, 35:45] = True
    inside = np.zeros((50, 50), bool)
    inside[12:28, 12:26] = True
    objs = detect.merge([(a, 0.9, False)], [D(label="chair", source="centernet", score=0.6), D(label="box", source="objectron", score=0.3)],
                        [inside, b])
    assert [o["label"] for o in objs] == ["chair", "box"]
    assert objs[0]["sources"] == ["regions", "centernet"] and objs[0]["label_source"] == "centernet"
    assert objs[1]["sources"] == ["objectron"] and objs[1]["mask"] is b


def test_geometric_depth_is_metric(room):
    out = room["tmp"] / "depth"
    meta = depth.run(room["tmp"] / "detect", room["camera_json"], room["motion_npz"], out, {},
                     segment_dir=room["segment"])
    with np.load(out / "depth.npz") as z:
        d, src = z["depth"], z["source"]
        assert json.loads(str(z["meta"]))["frame"] == "camera"
    truth, label = room["depth"], room["label"]
    fl = (src == depth.SOURCE_CODES["floor"]) & (label == 0)
    assert fl.sum() > 0.9 * (label == 0).sum()
    assert np.allclose(d[fl], truth[fl], rtol=1e-5)
    for k in range(len(F.BOXES)):
        m = (src == depth.SOURCE_CODES["object"]) & (label == 2 + k)
        err = np.abs(d[m] - truth[m]) / truth[m]
        # the boxes' sides are vertical above their contacts (exact); their tops are not
        assert m.sum() > 0.8 * (label == 2 + k).sum() and np.median(err) < 0.03 and np.percentile(err, 90) < 0.1
    assert meta["method"] == "geometric" and len(meta["planes"]) == 2
    assert cv2.imread(str(out / "depth.png")) is not None


def test_onnx_depth_backend_runs_and_is_aligned(room, tmp_path):
    """A tiny ONNX model (exported here) whose output is an affine function of the true inverse
    depth: after alignment to the floor, the boxes' depth is the truth's."""
    torch = pytest.importorskip("torch")
    truth = room["depth"]
    inv = np.where(np.isfinite(truth), 1.0 / truth, 0.0).astype(np.float32)
    S = 32
    target = cv2.resize(3.0 * inv + 0.2, (S, S), interpolation=cv2.INTER_AREA)

    class Tiny(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("t", torch.from_numpy(target)[None])

        def forward(self, x):   # the image is ignored: a known relative inverse depth
            return self.t + 0.0 * x.mean()

    path = tmp_path / "tiny_depth.onnx"
    torch.onnx.export(Tiny(), torch.zeros(1, 3, S, S), str(path), input_names=["image"], output_names=["depth"],
                      dynamo=False)
    model = depth.OnnxDepth(path)
    rel = model(room["image"])
    assert rel.shape == truth.shape
    d, info = depth.align_inverse_depth(rel, truth, room["label"] == 0)
    assert info["scale"] == pytest.approx(1 / 3.0, rel=0.05) and info["median_rel_error"] < 0.03
    meta = depth.run(room["tmp"] / "detect", room["camera_json"], None, tmp_path / "depth",
                     {"depth_backend": "onnx", "depth_model": str(path)}, segment_dir=room["segment"])
    assert meta["method"] == "onnx" and meta["align"]["reference_pixels"] > 1000
    with pytest.raises(InputError, match="depth model not found"):
        depth.OnnxDepth(tmp_path / "missing.onnx")
    (tmp_path / "bad.onnx").write_bytes(b"nonsense")
    with pytest.raises(InputError, match="bad.onnx: not a loadable ONNX model"):
        depth.OnnxDepth(tmp_path / "bad.onnx")


def test_sdf_of_a_unit_box_is_right():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    sdf, lo, hi = assemble.sdf_grid([box], step=0.05)
    from scenemi.core.scene import Scene

    s = Scene.from_sdf_grid(sdf, lo, hi)
    P = np.array([[0, 0, 0], [0.25, 0, 0], [0.7, 0, 0], [0, 0, -0.8], [0.6, 0.6, 0]])
    truth = np.array([-0.5, -0.25, 0.2, 0.3, np.hypot(0.1, 0.1)])
    assert np.allclose(s.sdf(P), truth, atol=0.01)
    # indexed [x, y, z]: the grid's first axis is x
    assert sdf.shape[0] == round((hi[0] - lo[0]) / 0.05) + 1


def _objects_dir(tmp, boxes):
    """An objects/ folder in the objects stage's format with one box mesh per box."""
    d = tmp / "objects"
    d.mkdir()
    objs = []
    for k, (x, y, sx, sy, sz, _) in enumerate(boxes):
        m = trimesh.creation.box(extents=(sx, sy, sz))
        m.apply_translation([0, 0, sz / 2])
        m.export(d / f"obj{k:02d}.ply")
        pose = np.eye(4)
        pose[:3, 3] = [x, y, 0]
        objs.append({"id": f"obj{k:02d}", "label": "box", "source": "extruded", "pose": pose.tolist(),
                     "size": [sx, sy, sz], "centre": [x, y, sz / 2], "mesh": f"obj{k:02d}.ply"})
    (d / "objects.json").write_text(json.dumps({"frame": "world", "objects": objs}))
    return d


def test_assemble_writes_the_scene(room, tmp_path):
    objects = _objects_dir(tmp_path, F.BOXES)
    rec = assemble.run(objects, room["camera_json"], room["motion_npz"], tmp_path / "scene", {"scene_sdf_step": 0.1},
                       background=room["segment"] / "background.jpg")
    out = tmp_path / "scene"
    g = trimesh.load(out / "scene.glb")
    assert set(g.graph.nodes_geometry) == {"obj00", "obj01", "floor"}
    from scenemi.core.scene import load_scene
    from stages.gltf_export import read_scene_parts

    s = load_scene(out / "sdf.npz")
    x, y, sx, sy, sz, _ = F.BOXES[0]
    # scene.glb is y up (glTF): read raw, the first box stands sz tall along +y, on y = 0, at glTF
    # z = -(world y); read_scene_parts and load_scene give it back in z up, as scene.ply holds it
    tf, gname = g.graph["obj00"]
    Vy = trimesh.transform_points(g.geometry[gname].vertices, tf)
    assert Vy[:, 1].min() == pytest.approx(0.0, abs=1e-6) and Vy[:, 1].max() == pytest.approx(sz, abs=1e-6)
    assert Vy[:, 2].mean() == pytest.approx(-y, abs=1e-6) and Vy[:, 0].mean() == pytest.approx(x, abs=1e-6)
    assert g.graph.transforms.parents["obj00"] == "scenemi_world"
    parts = {p.name: p for p in read_scene_parts(out / "scene.glb")}
    assert set(parts) == {"obj00", "obj01", "floor"}
    np.testing.assert_allclose(parts["obj00"].vertices[:, 2].max(), sz, atol=1e-6)
    ply = trimesh.load(out / "scene.ply", force="mesh", process=False)
    V = np.concatenate([parts[n].vertices for n in ("obj00", "obj01", "floor")])
    np.testing.assert_allclose(V, ply.vertices, atol=1e-6)
    q = np.array([[x, y, sz / 2], [x, y, sz + 0.3], [0.0, 2.3, 1.0], [0.0, 2.3, -0.1]])
    np.testing.assert_allclose(load_scene(out / "scene.glb").sdf(q), load_scene(out / "scene.ply").sdf(q), atol=1e-6)
    assert load_scene(out / "scene.glb").sdf(q[:1])[0] < -0.15
    assert s.sdf([[x, y, sz / 2]])[0] < -0.15          # inside the first box
    assert s.sdf([[0.0, 2.3, 1.0]])[0] > 0.3           # where the person stands: free
    assert s.sdf([[0.0, 2.3, -0.1]])[0] < 0            # under the floor
    assert rec["raw_motion"]["inside_frame_ratio"] == 0.0 and rec["n_objects"] == 2
    assert rec["sdf"]["floor_included"] and rec["objects"][0]["world_bounds"][0][2] == pytest.approx(0.0, abs=1e-9)
    prev = cv2.imread(str(out / "preview.png"))
    assert prev.shape[0] == F.HEIGHT and prev.shape[1] > F.WIDTH
    # a person standing inside an object is counted
    r2 = F.room(tmp_path / "inside", motion_at=(x, y))
    rec2 = assemble.run(objects, r2["camera_json"], r2["motion_npz"], tmp_path / "scene2", {"scene_sdf_step": 0.1})
    assert rec2["raw_motion"]["inside_frame_ratio"] == 1.0


def test_assemble_bad_mesh_names_the_object(room, tmp_path):
    objects = _objects_dir(tmp_path, F.BOXES[:1])
    (objects / "obj00.ply").write_text("garbage")
    with pytest.raises(InputError, match="obj00.ply: .*obj00"):
        assemble.run(objects, room["camera_json"], None, tmp_path / "scene")
    assert not (tmp_path / "scene").exists()


def test_merge_shares_a_region_among_the_objects_detected_in_it():
    """A chair in front of a table is one region; two detections apart split it, each pixel to
    the nearer detection, and two detectors' boxes on one object stay one object."""
    from types import SimpleNamespace as D

    region = np.zeros((60, 100), bool)
    region[10:50, 10:90] = True
    table = np.zeros_like(region)
    table[12:40, 12:50] = True
    chair = np.zeros_like(region)
    chair[20:48, 60:88] = True
    chair2 = np.zeros_like(region)
    chair2[22:48, 62:86] = True     # the other detector's box on the same chair
    dets = [D(label="table", source="objectron", score=0.65, box=(12, 12, 50, 40)),
            D(label="chair", source="centernet", score=0.42, box=(60, 20, 88, 48)),
            D(label="chair", source="objectron", score=0.3, box=(62, 22, 86, 48))]
    objs = detect.merge([(region, 0.9, False)], dets, [table, chair, chair2])
    assert sorted(o["label"] for o in objs) == ["chair", "table"]
    by = {o["label"]: o for o in objs}
    assert not (by["chair"]["mask"] & by["table"]["mask"]).any()
    assert (by["chair"]["mask"] | by["table"]["mask"]).sum() == region.sum()   # the outline is kept
    assert by["chair"]["mask"][30, 80] and by["table"]["mask"][30, 20]
    assert by["chair"]["sources"] == ["regions", "centernet", "objectron"]


def test_merge_gives_the_overlap_of_two_masks_to_the_nearer_object():
    """A chair in front of a table: the table's mask (a detector's GrabCut) takes in the chair's
    backrest too. Those pixels are the chair's, whose box reaches lower in the picture (nearer on
    the floor), whichever detection scores higher."""
    from types import SimpleNamespace as D

    region = np.zeros((60, 100), bool)
    region[10:55, 10:90] = True
    table = np.zeros_like(region)
    table[10:35, 10:90] = True      # the table top, across the chair's backrest
    chair = np.zeros_like(region)
    chair[20:55, 40:60] = True
    dets = [D(label="table", source="objectron", score=0.65, box=(10, 10, 90, 35)),
            D(label="chair", source="objectron", score=0.42, box=(40, 20, 60, 55))]
    by = {o["label"]: o for o in detect.merge([(region, 0.9, False)], dets, [table, chair])}
    assert by["chair"]["mask"][20:35, 40:60].all()          # the backrest, in both masks
    assert not by["table"]["mask"][20:35, 40:60].any()
    assert by["table"]["mask"][15, 20] and by["table"]["mask"][15, 80]


def test_sfm_points_inside_an_object_correct_its_depth(room, tmp_path):
    """A moving camera's SfM cloud: the points on a box (the truth) pull its depth, 20% too near,
    back to the truth; the floor is left alone; the depth stage reads the cloud camera.json names."""
    truth, label = room["depth"], room["label"]
    K, M = room["K"], room["cam2world"]
    box = label == 2
    objects = [{"id": "obj00", "mask": box}]
    depth_map = np.where(box, 0.8 * truth, truth).astype(np.float32)
    source = np.where(box, depth.SOURCE_CODES["object"], depth.SOURCE_CODES["floor"]).astype(np.uint8)
    vs, us = np.nonzero(box)
    rays = R.pixel_rays(K, F.WIDTH, F.HEIGHT)[vs[::7], us[::7]] * truth[vs[::7], us[::7], None]
    pts = rays @ M[:3, :3].T + M[:3, 3]
    before = depth_map[label == 0].copy()
    rec = depth.sfm_correction(objects, depth_map, source, pts, K, M)
    assert rec[0]["ratio"] == pytest.approx(1.25, rel=0.01) and rec[0]["points"] > 100
    assert np.allclose(depth_map[box], truth[box], rtol=0.01)
    assert np.array_equal(depth_map[label == 0], before)
    # through the stage: camera.json names the cloud beside it
    cam = json.loads(room["camera_json"].read_text())
    cam_dir = tmp_path / "camera"
    cam_dir.mkdir()
    (cam_dir / "camera.json").write_text(json.dumps({**cam, "sfm_points": "sfm_points.npz"}))
    np.savez(cam_dir / "sfm_points.npz", points=pts.astype(np.float32))
    meta = depth.run(room["tmp"] / "detect", cam_dir / "camera.json", None, tmp_path / "depth", {})
    assert meta["sfm"] is not None and max(r["points"] for r in meta["sfm"]) > 100


def test_walls_stand_on_the_floors_far_edge(room, tmp_path):
    from stages.objects import walls

    edge = room["detect"]["floor"]["far_edge"]
    assert len(edge["lines"]) == 1 and edge["work_scale"] == 1.0
    # off by default; on, the back wall's foot is the far edge: its face on y = WALL_Y, facing the camera
    off = objects.run(room["tmp"] / "detect", None, room["camera_json"], room["motion_npz"], tmp_path / "o0",
                      {"objects_backend": "extrude"})
    assert not any(r["label"] == "wall" for r in off["objects"]) and off["meta"]["walls"] == []
    rec = objects.run(room["tmp"] / "detect", None, room["camera_json"], room["motion_npz"], tmp_path / "o1",
                      {"objects_backend": "extrude", "objects_walls": True})
    wall = [r for r in rec["objects"] if r["label"] == "wall"]
    assert len(wall) == 1 and wall[0]["id"] == "wall0" and wall[0]["source"] == "wall"
    w = wall[0]
    foot = np.asarray(w["fit"]["wall"]["foot"])
    np.testing.assert_allclose(foot[:, 1], F.WALL_Y, atol=0.15)      # 2 px of the edge at 5 m: 13 cm
    np.testing.assert_allclose(w["fit"]["wall"]["normal"], [0.0, -1.0], atol=0.03)
    # the picture shows 6.2 m of the wall, but the floor is grown to 2 x 2.3 + 1 m from the camera
    # only (x = +-2.4 on the wall): the wall's foot stops there
    assert 3.0 < w["size"][0] < 5.0
    assert w["size"][1:] == [walls.WALL_THICKNESS_M, walls.WALL_HEIGHT_M]
    assert w["centre"][1] == pytest.approx(F.WALL_Y + walls.WALL_THICKNESS_M / 2, abs=0.1)
    assert (tmp_path / "o1" / "wall0.ply").is_file() and rec["meta"]["walls"][0]["added"] == "wall0"
    scene = assemble.run(tmp_path / "o1", room["camera_json"], room["motion_npz"], tmp_path / "scene",
                         {"scene_sdf_step": 0.1})
    from scenemi.core.scene import load_scene

    s = load_scene(tmp_path / "scene" / "sdf.npz")
    cx, cy = w["centre"][:2]
    assert s.sdf([[cx, cy, 1.0]])[0] < 0 < s.sdf([[cx, cy - 0.3, 1.0]])[0]      # in the slab, in front of it
    assert scene["raw_motion"]["inside_frame_ratio"] == 0.0


def test_walls_step_back_from_the_body_or_give_way():
    from stages.objects import walls

    K, M = F.camera()
    cam = walls.Camera(K, M, F.WIDTH, F.HEIGHT)
    # the image line of the floor's y = 4 line, as the detect stage writes it (working pixels)
    P = np.array([[-3.0, 4.0, 0.0], [3.0, 4.0, 0.0]])
    uv, _ = cam.project(P)
    a = (uv[1, 1] - uv[0, 1]) / (uv[1, 0] - uv[0, 0])
    edge = {"lines": [{"slope": a, "intercept": uv[0, 1] - a * uv[0, 0], "x_min": 0.0, "x_max": F.WIDTH - 1.0,
                       "columns": F.WIDTH}], "work_scale": 1.0}
    (foot,) = walls.wall_feet(edge, cam, reach_m=20.0)
    np.testing.assert_allclose([foot["p0"][1], foot["p1"][1]], 4.0, atol=1e-6)
    np.testing.assert_allclose(foot["normal"], [0.0, -1.0], atol=1e-9)
    assert walls.clear_of_body(foot, np.array([[0.0, 2.0, 1.0]]))["pushed_m"] == 0.0
    moved = walls.clear_of_body(foot, np.array([[0.0, 3.95, 1.0]]))          # a hand 5 cm from it
    assert moved["pushed_m"] == pytest.approx(walls.BODY_RADIUS_M - 0.05) and moved["p0"][1] == pytest.approx(4.1)
    assert "no wall there" in walls.clear_of_body(foot, np.array([[0.0, 4.6, 1.0]]))["dropped"]
    # a joint beyond the foot's ends does not push it
    far_side = np.array([[foot["p1"][0] + 1.0, 4.5, 1.0]])
    assert walls.clear_of_body(foot, far_side)["pushed_m"] == 0.0
    # the floor grown no farther than the line: it is the floor's reach
    (gone,) = walls.wall_feet(edge, cam, reach_m=4.0)
    assert gone["dropped"] == "it is the floor's reach, not a wall"
    shape, params = walls.wall_shape(foot, "wall0")
    from stages.objects import retrieval as rt

    V = rt.place(shape.vertices, params, 0.0)
    assert V[:, 1].min() == pytest.approx(4.0, abs=1e-9) and V[:, 1].max() == pytest.approx(4.0 + walls.WALL_THICKNESS_M)
    assert V[:, 2].max() == pytest.approx(walls.WALL_HEIGHT_M)


def test_walls_benchmark_on_the_test_room(room, tmp_path):
    from helpers import load_script
    from scenemi.core.motion import save_motion

    bw = load_script("benchmarks/walls.py", "walls_benchmark")
    truth = tmp_path / "truth"
    truth.mkdir()
    cam = json.loads(room["camera_json"].read_text())
    clip = room["tmp"].name              # the fixture's folder is a results folder's clip
    (truth / f"{clip}.camera.json").write_text(json.dumps({**cam, "wall": {"normal": [0.0, -1.0, 0.0], "y": F.WALL_Y}}))
    save_motion(truth / f"{clip}.motion.npz", room["motion"])
    (row,) = bw.clip_walls(clip, room["tmp"].parent, truth)
    assert row["tilt_deg"] < 2.0 and abs(row["dist_err_m"]) < 0.15 and row["pushed_m"] == 0.0
    assert row["true_dist_m"] == pytest.approx(F.WALL_Y - 2.3, abs=0.05)
    assert "| kept |" in bw.markdown([row])


def test_floor_lines_run_on_through_a_dark_patch_of_floor_but_not_through_an_object():
    """A checkerboard floor in perspective-free form: a leaf shadow (the same squares at half the
    brightness) stops the colour growth like an object, but the squares' edges run on through it;
    a striped box hides them, and a plain one has no lines to tell by."""
    H, W = 240, 320
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.where(((yy // 20) + (xx // 20)) % 2 == 0, 200, 60).astype(np.float64)
    img = np.repeat(img[..., None], 3, -1)
    shadow = (yy - 80) ** 2 / 35 ** 2 + (xx - 80) ** 2 / 50 ** 2 < 1
    img[shadow] *= 0.45
    box = (yy >= 60) & (yy < 140) & (xx >= 180) & (xx < 260)
    img[box] = np.where(((xx[box] + yy[box]) // 7) % 2 == 0, 150, 90)[:, None]   # diagonal stripes
    plain = (yy >= 170) & (yy < 220) & (xx >= 200) & (xx < 250)
    img[plain] = 120
    img = img.astype(np.uint8)
    floor = ~(shadow | box | plain)
    t = R.floor_lines_test(img, floor, [shadow, box, plain])
    assert [x["verdict"] for x in t] == ["floor", "standing", "undecided"], t
    assert t[0]["continued_px"] >= R.FLOOR_LINES_FRAC * t[0]["inner_px"] > 0
    assert t[1]["continued_px"] < 0.2 * t[1]["inner_px"]


def test_regions_cut_by_a_thin_part_of_their_colour_are_joined():
    """A bar stool: seat and base are two regions (the pole is thinner than the cleaning keeps);
    pixels of their colour link them, so they are one. A box of the same colour below a gap of
    floor, and a red box right under the seat, stay apart."""
    H, W = 120, 160
    img = np.full((H, W, 3), 200, np.uint8)
    teal, red = (30, 130, 140), (200, 30, 30)
    seat = np.zeros((H, W), bool); seat[20:45, 20:50] = True
    base = np.zeros((H, W), bool); base[60:70, 22:48] = True
    for m in (seat, base):
        img[m] = teal
    img[45:60, 34:36] = teal                        # the pole, 2 px wide
    other = np.zeros((H, W), bool); other[20:45, 100:130] = True
    apart = np.zeros((H, W), bool); apart[55:70, 100:130] = True   # same colour, floor between
    img[other] = teal
    img[apart] = teal
    red_box = np.zeros((H, W), bool); red_box[90:110, 20:50] = True
    img[red_box] = red
    masks, groups = R.join_bridged([seat, base, other, apart, red_box], img)
    assert sorted(map(sorted, groups)) == [[0, 1], [2], [3], [4]]
    stool = masks[[sorted(g) for g in groups].index([0, 1])]
    assert stool[50, 34] and stool[50, 35] and not stool[50, 30]    # the pole, not the floor beside it
    assert (stool & seat).sum() == seat.sum() and (stool & base).sum() == base.sum()


def test_upright_edges_inside_a_detection_the_floor_grew_over():
    """A cabinet of the floor's colours: the floor mask takes it in, but its corners run towards
    the vertical vanishing point, which the floor's own lines do not; so the detector's box is an
    object again. Without upright edges, or off the floor mask, nothing changes."""
    from stages.geometry import vertical_segments

    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    pitch = np.radians(20.0)                       # looking 20 deg down, along world +y
    fwd = np.array([0.0, np.cos(pitch), -np.sin(pitch)])
    down = np.array([0.0, -np.sin(pitch), -np.cos(pitch)])
    M = np.eye(4)
    M[:3, :3] = np.stack([[1.0, 0, 0], down, fwd], 1)
    M[:3, 3] = [0, 0, 1.5]
    vp = K @ (M[:3, :3].T @ [0, 0, 1.0])
    vp = vp[:2] / vp[2]                            # below the picture: up points away from it
    assert vp[1] > 240
    toward = lambda x, y, L: [x, y, x + L * (vp[0] - x) / np.hypot(*(vp - [x, y])), y + L * (vp[1] - y) / np.hypot(*(vp - [x, y]))]
    segs = np.array([toward(60, 100, 40), toward(90, 100, 40), [250, 30, 250, 70], [40, 150, 120, 150]])
    assert vertical_segments(segs, K, M).tolist() == [True, True, False, False]
    floor = np.ones((240, 320), bool)
    box = (50, 90, 100, 170)                        # x0, y0, x1, y1: 80 px tall
    vert = vertical_segments(segs, K, M)
    assert R.floor_hides(box, floor, segs, vert)
    assert not R.floor_hides(box, floor, segs, np.zeros(len(segs), bool))
    off = floor.copy()
    off[80:180, 40:110] = False                     # the floor mask did not grow over it
    assert not R.floor_hides(box, off, segs, vert)


def test_a_column_that_ends_above_its_neighbours_takes_their_contact_line():
    """A cabinet's mask: its front face (bottom edge sloping across the picture) and, at its left,
    a strip of its top seen past the corner, ending 60 px above the face's bottom. Cast onto the
    floor that strip would stand far behind the cabinet; it carries on the face's contact line."""
    H, W = 240, 320
    mask = np.zeros((H, W), bool)
    cols = np.arange(110, 200)
    bottom = (200 - 0.2 * (cols - 110)).astype(int)      # the face's bottom edge, sloping
    for c, b in zip(cols, bottom):
        mask[120:b, c] = True
    mask[110:135, 100:110] = True                         # the strip: its lowest pixel at row 134
    fdepth = np.where(np.arange(H)[:, None] > 100, 500.0 / np.maximum(np.arange(H)[:, None] - 100, 1), np.nan) \
        * np.ones((1, W))
    c, r, d = depth.floor_contacts(mask, fdepth)
    strip = c < 110
    assert strip.sum() == 10 and (~strip).sum() == len(cols)
    assert (r[~strip] == bottom).all()                     # the face's own contacts unchanged
    assert np.all(np.abs(r[strip] - (200 - 0.2 * (c[strip] - 110)).round()) <= 1)   # the line, carried on
    assert d[strip].max() < 1.1 * d[~strip].max()          # not a metre behind


def test_grabcut_masks_do_not_depend_on_what_ran_before():
    """GrabCut's colour models start from k-means on OpenCV's process-wide RNG; the detect
    stage seeds it per call, so another user of that RNG in between changes no pixel."""
    rng = np.random.default_rng(0)
    img = (rng.random((120, 160, 3)) * 60).astype(np.uint8)
    img[40:90, 50:110] += np.array([120, 40, 20], np.uint8)
    img[60:70, 60:100] = rng.integers(0, 255, (10, 40, 3))
    masks = []
    for k in range(4):
        cv2.randu(np.zeros((7 * k + 1, 3)), 0, 1)          # draws from the same RNG
        gc = np.full((120, 160), cv2.GC_BGD, np.uint8)
        gc[35:95, 45:115] = cv2.GC_PR_FGD
        assert R._grabcut(img, gc, (45, 35, 115, 95), 4)
        masks.append(gc.copy())
    fg = np.isin(masks[0], (cv2.GC_FGD, cv2.GC_PR_FGD))
    assert 0.5 * 3000 < fg.sum() < 3600                    # it found the 50 x 60 block
    for m in masks[1:]:
        assert np.array_equal(m, masks[0])
