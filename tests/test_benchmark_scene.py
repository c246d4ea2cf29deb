"""benchmarks/scene.py: matching and metrics on synthetic reconstructions (the truth itself with
known perturbations), and one clip end to end from files. Built boxes only: no catalogue."""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from helpers import load_script

from scenemi.core.motion import Motion, save_motion
from scenemi.core.scene import Scene
from scenemi.core.skeleton import Skeleton
from scenemi.data import render
from scenemi.data.rooms.catalogue import FurnitureItem

bs = load_script("benchmarks/scene.py", "scene_benchmark")


def _item(kind, boxes, id_):
    """A closed item from boxes ((w, d, h), (x, y, z) of the box centre), base on z = 0, centred."""
    import trimesh

    parts = [trimesh.creation.box(extents=e, transform=trimesh.transformations.translation_matrix(c))
             for e, c in boxes]
    m = trimesh.util.concatenate(parts)
    v = np.asarray(m.vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    v[:, :2] -= (lo[:2] + hi[:2]) / 2
    v[:, 2] -= lo[2]
    return FurnitureItem(id=id_, name=kind.title(), category="", kind=kind, vertices=v.astype(np.float32),
                         faces=np.asarray(m.faces, np.int32), size=hi - lo)


def _furniture():
    # a chair-like L: seat and a back at -y (no turn symmetry); a table (180); a cube box (90)
    chair = _item("chair", [((0.5, 0.5, 0.45), (0, 0, 0.225)), ((0.5, 0.08, 0.5), (0, -0.21, 0.7))], "c1")
    table = _item("table", [((1.2, 0.8, 0.75), (0, 0, 0.375))], "t1")
    return [render.PlacedItem(chair, 30.0, (1.0, 0.5), name="chair"),
            render.PlacedItem(table, 0.0, (-1.0, 1.0), name="table"),
            render.PlacedItem(render.box_item((0.5, 0.5, 0.5)), 10.0, (0.2, -1.2), label="box", name="box")]


@pytest.fixture(scope="module")
def truth():
    return render.scene_record(_furniture(), "t.mp4", "t.scene.ply")


def _rz4(deg, shift=(0.0, 0.0, 0.0)):
    m = np.eye(4)
    m[:3, :3] = render.rz(deg)
    m[:3, 3] = shift
    return m


def _moved(obj, M):
    """A record moved by the world map M (4x4): pose, centre, yaw."""
    o = copy.deepcopy(obj)
    P = M @ np.asarray(o["pose"])
    o["pose"] = P.tolist()
    o["centre"] = (M[:3, :3] @ np.asarray(o["centre"]) + M[:3, 3]).tolist()
    o["yaw_deg"] = bs.yaw_of(P[:3, :3])
    return o


def _about_centre(obj, deg=0.0, shift=(0.0, 0.0, 0.0)):
    """The object turned about its own vertical axis and shifted (world)."""
    c = np.asarray(obj["centre"])
    M = _rz4(0.0, c + np.asarray(shift)) @ _rz4(deg) @ _rz4(0.0, -c)
    return _moved(obj, M)


def _eval(truth, pred, A=None, **kw):
    return bs.evaluate_scene(truth, pred, A, true_camera_height=2.0, person_xy=(0.0, 0.0),
                             pred_camera_height=kw.pop("pred_camera_height", 2.0), **kw)


def test_symmetry_of_the_test_items(truth):
    assert [o["symmetry_deg"] for o in truth["objects"]] == [360, 180, 90]
    assert [o["label"] for o in truth["objects"]] == ["chair", "table", "box"]
    assert truth["objects"][2]["catalogue_id"] is None


def test_the_truth_itself_is_perfect(truth):
    r = _eval(truth, truth["objects"])
    assert r["recall"] == 1.0 and r["precision"] == 1.0 and r["n_matched"] == 3
    assert r["centre_err_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["yaw_err_raw_mean_deg"] == pytest.approx(0.0, abs=1e-6)
    assert r["top_err_mean_abs_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["floor_height_err_m"] == pytest.approx(0.0) and r["camera_height_err_m"] == 0.0
    assert r["label_acc"] == 1.0 and r["pass"] and all(r["checks"].values())


def test_the_pipeline_world_is_aligned_through_the_camera(truth):
    """A reconstruction in a world turned by 37 deg and shifted: the camera alignment undoes it."""
    true_c2w = render.look_at(np.array([0.5, -4.0, 1.8]), np.array([0.0, 0.5, 0.5]))
    W = _rz4(37.0, (2.0, -3.0, 0.0))                  # true world -> pipeline world
    pred = [_moved(o, W) for o in truth["objects"]]
    A = bs.alignment(true_c2w, W @ true_c2w)
    assert np.allclose(A, np.linalg.inv(W))
    assert bs.yaw_of(A[:3, :3]) == pytest.approx(-37.0)
    raw = _eval(truth, pred)                          # not aligned: nothing is where it should be
    assert raw["n_matched"] < 3 or raw["centre_err_max_m"] > 0.5
    r = _eval(truth, pred, A)
    assert r["recall"] == 1.0 and r["centre_err_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["yaw_err_raw_mean_deg"] == pytest.approx(0.0, abs=1e-6) and r["pass"]
    # moving cameras: frame 0 of each list
    A2 = bs.alignment([true_c2w, np.eye(4)], [(W @ true_c2w).tolist(), np.eye(4)])
    assert np.allclose(A2, A)
    # without a pose the yaw is yaw_deg plus the alignment's turn
    no_pose = [{k: v for k, v in o.items() if k != "pose"} for o in pred]
    r = _eval(truth, no_pose, A)
    assert r["yaw_err_raw_mean_deg"] == pytest.approx(0.0, abs=1e-6)


def test_shift_by_10_cm_is_a_centre_error_of_10_cm(truth):
    objs = copy.deepcopy(truth["objects"])
    objs[0] = _about_centre(objs[0], shift=(0.06, -0.08, 0.0))
    objs[1] = _about_centre(objs[1], shift=(0.0, 0.0, 0.10))
    r = _eval(truth, objs)
    per = {o["true_id"]: o for o in r["objects"]}
    assert per["chair"]["centre_err_h_m"] == pytest.approx(0.10) and per["chair"]["centre_err_m"] == pytest.approx(0.10)
    assert per["table"]["centre_err_h_m"] == pytest.approx(0.0, abs=1e-9)
    assert per["table"]["centre_err_m"] == pytest.approx(0.10) and per["table"]["top_err_m"] == pytest.approx(0.10)
    assert per["box"]["centre_err_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["checks"]["centre"]
    objs[2] = _about_centre(objs[2], shift=(0.3, 0.0, 0.0))
    r = _eval(truth, objs)
    assert not r["checks"]["centre"] and not r["pass"] and r["centre_err_max_m"] == pytest.approx(0.3)


def test_yaw_errors_raw_and_symmetric(truth):
    o = truth["objects"]
    cases = [(0, 30.0, 30.0, 30.0),      # chair turned 30: 30 either way
             (0, 180.0, 180.0, 180.0),   # a chair has a back: 180 is wrong
             (1, 180.0, 180.0, 0.0),     # a rectangular table turned 180: the same table
             (1, 90.0, 90.0, 90.0),      # ... but not turned 90
             (2, 90.0, 90.0, 0.0),       # a cube box turned 90: the same box
             (2, -135.0, 135.0, 45.0)]
    for i, deg, raw, sym in cases:
        objs = copy.deepcopy(o)
        objs[i] = _about_centre(objs[i], deg)
        e = {x["true_id"]: x for x in _eval(truth, objs)["objects"]}[o[i]["id"]]
        assert e["yaw_err_raw_deg"] == pytest.approx(raw, abs=1e-6), (i, deg)
        assert e["yaw_err_deg"] == pytest.approx(sym, abs=1e-6), (i, deg)
        assert e["centre_err_m"] == pytest.approx(0.0, abs=1e-9)
    # the yaw check covers catalogue categories, not the box
    objs = copy.deepcopy(o)
    objs[2] = _about_centre(objs[2], 40.0)
    assert _eval(truth, objs)["checks"]["yaw"]
    objs[0] = _about_centre(objs[0], 25.0)
    assert not _eval(truth, objs)["checks"]["yaw"]


def test_yaw_error_wraps():
    assert bs.yaw_error(350.0, 10.0) == pytest.approx((20.0, 20.0))
    assert bs.yaw_error(-170.0, 170.0) == pytest.approx((20.0, 20.0))
    assert bs.yaw_error(100.0, -80.0, 180) == pytest.approx((180.0, 0.0))
    assert bs.yaw_error(95.0, 0.0, 90) == pytest.approx((95.0, 5.0))
    assert bs.yaw_error(-91.0, 0.0, 180)[1] == pytest.approx(89.0)


def test_matching_recall_precision_and_gate(truth):
    o = truth["objects"]
    r = _eval(truth, [o[0], o[2]])
    assert r["recall"] == pytest.approx(2 / 3) and r["precision"] == 1.0
    assert r["unmatched_true"] == ["table"] and not r["checks"]["all_found"] and not r["pass"]
    extra = {"id": "ghost", "label": "chair", "centre": [3.0, 3.0, 0.4], "size": [0.5, 0.5, 0.8], "yaw_deg": 0.0}
    floor = {"id": "floor", "label": "floor", "centre": [0.0, 0.0, -0.025], "size": [8, 8, 0.05], "yaw_deg": 0.0}
    r = _eval(truth, [*o, extra, floor])
    assert r["recall"] == 1.0 and r["precision"] == pytest.approx(3 / 4) and r["unmatched_pred"] == ["ghost"]
    far = _about_centre(o[1], shift=(1.5, 0.0, 0.0))   # beyond the 1 m gate
    r = _eval(truth, [o[0], far, o[2]])
    assert r["unmatched_true"] == ["table"] and r["n_matched"] == 2
    # Hungarian, not greedy: greedy would pair true 0 with pred 0 (0.4 m) and leave true 1 out
    pairs = bs.match_objects([[0, 0, 0], [0.9, 0, 0]], [[0.4, 0, 0], [-0.5, 0, 0]])
    assert [(i, j) for i, j, _ in pairs] == [(0, 1), (1, 0)]
    assert bs.match_objects([[0, 0, 0]], []) == [] and bs.match_objects([], [[0, 0, 0]]) == []


def test_floor_errors():
    # the pipeline puts the camera 5 cm too low: its floor lies 5 cm above the true one
    true_c2w = render.look_at(np.array([0.0, -4.0, 2.0]), np.array([0.0, 0.0, 0.5]))
    pred_c2w = _rz4(20.0, (0.0, 0.0, -0.05)) @ true_c2w
    A = bs.alignment(true_c2w, pred_c2w)
    f = bs.floor_errors(A, 1.95, 2.0, (0.3, 0.2))
    assert f["floor_height_err_m"] == pytest.approx(0.05) and f["camera_height_err_m"] == pytest.approx(-0.05)
    assert f["floor_tilt_deg"] == pytest.approx(0.0, abs=1e-6)
    # a tilt of 2 deg about x through the origin: 3 m away the floor is off by 3 tan(2 deg)
    tilt = np.eye(4)
    c, s = np.cos(np.radians(2.0)), np.sin(np.radians(2.0))
    tilt[1:3, 1:3] = [[c, -s], [s, c]]
    f = bs.floor_errors(tilt, None, 2.0, (0.0, 3.0))
    assert f["floor_height_err_m"] == pytest.approx(3.0 * np.tan(np.radians(2.0)))
    assert f["floor_tilt_deg"] == pytest.approx(2.0) and f["camera_height_err_m"] is None


def test_floor_check_in_the_row(truth):
    A = _rz4(0.0, (0.0, 0.0, 0.05))
    objs = [_moved(o, np.linalg.inv(A)) for o in truth["objects"]]   # objects right, floor 5 cm high
    r = _eval(truth, objs, A, pred_camera_height=1.95)
    assert r["centre_err_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert not r["checks"]["floor"] and not r["pass"]


def test_chamfer_and_surface_samples():
    g = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0), [0.5], indexing="ij"), -1).reshape(-1, 3)
    assert bs.chamfer(g, g)["chamfer_m"] == 0.0
    c = bs.chamfer(g + [0.05, 0.0, 0.0], g)
    assert c["chamfer_m"] == pytest.approx(0.05) and c["chamfer_acc_m"] == pytest.approx(0.05)
    half = bs.chamfer(g[:10], g)         # a partial reconstruction: accurate but incomplete
    assert half["chamfer_acc_m"] == 0.0 and half["chamfer_comp_m"] > 0.5
    assert bs.chamfer(np.zeros((0, 3)), g)["chamfer_m"] is None
    # the floor slab and the items' bottoms are left out; the rest is sampled by area
    import trimesh

    at = trimesh.transformations.translation_matrix
    slab = trimesh.creation.box(extents=(4, 4, 0.05), transform=at((0, 0, -0.025)))
    cube = trimesh.creation.box(extents=(1, 1, 1), transform=at((0, 0, 0.5)))
    m = trimesh.util.concatenate([slab, cube])
    p = bs.sample_surface(m.vertices, m.faces, 5000, seed=1)
    assert len(p) == 5000 and p[:, 2].min() > 0.0
    assert np.allclose(np.abs(p[:, :2]).max(0), 0.5)
    top = (p[:, 2] > 0.999).mean()       # 1 of the 5 remaining faces of the cube
    assert top == pytest.approx(0.2, abs=0.03)
    assert np.array_equal(p, bs.sample_surface(m.vertices, m.faces, 5000, seed=1))


def test_body_inside_fraction():
    # an SDF grid of a 1 m cube standing on the floor at the origin
    ax = np.linspace(-1.0, 1.0, 41)
    zs = np.linspace(-0.5, 1.5, 41)
    X, Y, Z = np.meshgrid(ax, ax, zs, indexing="ij")
    q = np.abs(np.stack([X, Y, Z - 0.5], -1)) - 0.5
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    scene = Scene.from_sdf_grid(sdf, [-1, -1, -0.5], [1, 1, 1.5])
    far = np.array([[2.0, 0.0, 0.5]])
    verts = np.stack([np.r_[far, [[0.45, 0.0, 0.5]]],     # 5 cm inside: counted
                      np.r_[far, [[0.49, 0.0, 0.5]]],     # 1 cm inside: within the tolerance
                      np.r_[far, [[0.70, 0.0, 0.5]]]])    # outside
    assert bs.body_inside_fraction(verts, scene) == pytest.approx(1 / 3)
    # the body is in the true world; the scene in the pipeline's, turned by 90 deg
    A = _rz4(-90.0)                 # pipeline -> true
    turned = verts @ render.rz(-90.0).T
    assert bs.body_inside_fraction(turned, scene, A) == pytest.approx(1 / 3)


# ------------------------------------------------------------------------------ files
def _standing(n=2, x=0.0):
    """An upright T-pose facing -y, soles about on z = 0 (as tests/test_render.py's)."""
    c, s = np.cos(np.radians(90.0)), np.sin(np.radians(90.0))
    L = np.tile(np.eye(3), (n, 22, 1, 1))
    L[:, 0] = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    sk = Skeleton.default()
    m = Motion(L, np.zeros((n, 3)), sk)
    z0 = m.joints[..., 2].min()
    return Motion(L, np.tile([x, 0.0, -z0 + 0.03], (n, 1)), sk)


def _write_clip(tmp_path, furniture, W, pred_objects=None, sdf_furniture=None):
    """Truth files of a clip ``c`` and a pipeline result for it whose world is ``W`` @ true world."""
    from pipeline.paths import Layout

    truth_dir, results = tmp_path / "gt", tmp_path / "results"
    truth_dir.mkdir(exist_ok=True)
    js, ply = render.write_scene_truth("c", furniture, truth_dir, "c.mp4")
    true_c2w = render.look_at(np.array([0.3, -4.5, 1.8]), np.array([0.0, 0.5, 0.5]))
    (truth_dir / "c.camera.json").write_text(json.dumps({"cam2world": true_c2w.tolist(), "camera_height": 1.8}))
    save_motion(truth_dir / "c.motion.npz", _standing())
    truth = json.loads(js.read_text())
    lay = Layout(results)
    for p in (lay.scene_json("c"), lay.camera_json("c")):
        p.parent.mkdir(parents=True, exist_ok=True)
    objs = [_moved(o, W) for o in truth["objects"]] if pred_objects is None else pred_objects
    floor = {"id": "floor", "label": "floor", "centre": [0, 0, -0.025], "size": [6, 6, 0.05], "yaw_deg": 0.0}
    lay.scene_json("c").write_text(json.dumps({"frame": "world", "objects": objs + [floor]}))
    lay.camera_json("c").write_text(json.dumps({"cam2world": (W @ true_c2w).tolist(), "camera_height": 1.8}))
    mesh = render.furniture_mesh(furniture)
    mesh.apply_transform(W)
    mesh.export(lay.scene_ply("c"))
    # the SDF grid of the (pipeline-world) furniture, 5 cm cells
    sdf_items = furniture if sdf_furniture is None else sdf_furniture
    sm = render.furniture_mesh(sdf_items)
    sm.apply_transform(W)
    lo, hi = sm.bounds[0] - 0.3, sm.bounds[1] + 0.3
    axes = [np.linspace(lo[k], hi[k], int(np.ceil((hi[k] - lo[k]) / 0.05)) + 1) for k in range(3)]
    G = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    d = Scene.from_mesh(sm).sdf(G.reshape(-1, 3)).reshape(G.shape[:3])
    np.savez(lay.scene_sdf("c"), sdf=d, min=lo, max=hi)
    return truth_dir, results


def test_evaluate_clip_from_files(tmp_path, capsys):
    furniture = _furniture()
    W = _rz4(-63.0, (1.0, 2.0, 0.0))
    truth_dir, results = _write_clip(tmp_path, furniture, W)
    r = bs.evaluate_clip("c", results, truth_dir)
    assert r["status"] == "ok", r
    assert r["recall"] == 1.0 and r["precision"] == 1.0          # the floor entry is no object
    assert r["centre_err_max_m"] == pytest.approx(0.0, abs=1e-6)
    assert r["yaw_err_raw_mean_deg"] == pytest.approx(0.0, abs=1e-4)
    assert r["alignment_yaw_deg"] == pytest.approx(63.0)
    assert r["chamfer_m"] < 0.02 and r["floor_height_err_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["body_inside_frac"] == 0.0 and r["pass"]
    # main: the table, the JSON
    out = tmp_path / "scene.json"
    assert bs.main(["--results", str(results), "--truth", str(truth_dir), "--out", str(out), "--strict"]) == 0
    text = capsys.readouterr().out
    assert "| c |" in text and "Chamfer m" in text and "yes" in text
    rows = json.loads(out.read_text())["rows"]
    assert rows[0]["clip"] == "c" and rows[0]["pass"] is True
    # a missing result
    assert bs.evaluate_clip("c", tmp_path / "nothing", truth_dir)["status"] == "missing"
    assert bs.main(["--results", str(tmp_path / "nothing"), "--truth", str(truth_dir), "--strict"]) == 1


def test_evaluate_clip_sees_a_body_inside_the_reconstruction(tmp_path):
    furniture = _furniture()
    W = _rz4(15.0, (0.5, 0.0, 0.0))
    # the reconstruction puts a box where the person stands (at the origin) and shifts the chair
    truth = render.scene_record(furniture, "c.mp4", "c.scene.ply")
    objs = [_moved(o, W) for o in truth["objects"]]
    objs[0] = _moved(_about_centre(truth["objects"][0], shift=(0.2, 0.0, 0.0)), W)
    intruder = render.PlacedItem(render.box_item((0.6, 0.6, 1.0)), 0.0, (0.0, 0.0), label="box", name="x")
    truth_dir, results = _write_clip(tmp_path, furniture, W, objs, furniture + [intruder])
    r = bs.evaluate_clip("c", results, truth_dir)
    assert r["body_inside_frac"] == 1.0
    chair = {o["true_id"]: o for o in r["objects"]}["chair"]
    assert chair["centre_err_h_m"] == pytest.approx(0.2)


def test_holdout_catalogue_leaves_out_exactly_the_rooms_items(tmp_path, capsys):
    """The held-out catalogue (the rendered rooms judged on furniture the search has never seen)
    holds every shipped item but the ones the truths place, and the objects stage reads it."""
    from scenemi.data.rooms import FurnitureLibrary

    full = FurnitureLibrary.open()
    placed = {str(o["catalogue_id"]) for c in ("scene_room", "scene_side")
              for o in json.loads((bs.TRUTH / f"{c}.scene.json").read_text())["objects"] if o.get("catalogue_id")}
    assert len(placed) == 7                                     # the box is built, not a catalogue item
    out = tmp_path / "holdout.npz"
    assert bs.main(["--write-holdout-catalogue", str(out), "--clips", "scene_room", "scene_side"]) == 0
    assert "without items" in capsys.readouterr().out
    held = FurnitureLibrary.open(out)
    assert {it.id for it in held} == {it.id for it in full} - placed
    assert held.info["held_out"] == sorted(placed)
    kept = next(it for it in held)
    assert np.array_equal(kept.vertices, full[kept.id].vertices)
