"""Synthetic rooms: a tiny furniture library built here (OBJ in cm, Y up, + INDEX.tsv), rooms
around a short walk, a synthetic sit and a squat; no body-furniture intersection, reach,
support, determinism, the stored form and the library cache; shortcut rooms around a real walk
turned by 90 degrees (an object the key interpolation walks through, the true motion never)."""
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scenemi.core.body import BodyModel
from scenemi.errors import InputError
from scenemi.core.metrics import collision
from scenemi.core.motion import Motion
from scenemi.core.retarget import import_motion
from scenemi.data.rooms import (OBJ_TO_OBJECT, FurnitureLibrary, NoShortcut, RoomSpec, render_room, room_scene_fn,
                           synthesize_room, synthetic_sit_motion)
from scenemi.data.rooms.solids import _odd_edges
from scenemi.core.scene import Scene
from scenemi.core.baselines import interpolate

from helpers import legs, union_of_boxes

FIX = Path(__file__).parent / "fixtures" / "mocap"


def _write_obj(mesh, path):
    """Object frame (m, z up, front +y) -> the catalogue's OBJ frame (cm, y up, front +z)."""
    m = mesh.copy()
    m.vertices = (np.asarray(m.vertices) @ OBJ_TO_OBJECT) * 100.0        # OBJ_TO_OBJECT is its own inverse
    m.export(path, file_type="obj")


@pytest.fixture(scope="module")
def library_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("furniture")
    (root / "models").mkdir()
    table = union_of_boxes([((-0.4, -0.3, 0.71), (0.4, 0.3, 0.75))] + legs(0.8, 0.6, 0.71))
    chair = union_of_boxes([((-0.225, -0.2, 0.38), (0.225, 0.25, 0.42)), ((-0.225, -0.25, 0.38), (0.225, -0.2, 0.90))]
                   + legs(0.45, 0.5, 0.38))
    seat = trimesh.creation.cylinder(radius=0.175, height=0.04,
                                     transform=trimesh.transformations.translation_matrix((0, 0, 0.58)))
    stool = trimesh.util.concatenate([seat, union_of_boxes(legs(0.3, 0.3, 0.56))])
    _write_obj(table, root / "models" / "table.obj")
    _write_obj(chair, root / "models" / "chair.obj")
    _write_obj(stool, root / "models" / "stool.obj")
    (root / "models" / "broken.obj").write_text("this is not an OBJ file\n")
    rows = ["id\tname\tcategory\tobj\twidth_cm\tdepth_cm\theight_cm\tcreator",
            "1\tTable\tLiving room\tmodels/table.obj\t80\t60\t75\ttest",
            "2\tChair\tLiving room\tmodels/chair.obj\t45\t50\t90\ttest",
            "3\tStool\tKitchen\tmodels/stool.obj\t35\t35\t60\ttest",
            "4\tLost chair\tLiving room\tmodels/missing.obj\t45\t50\t90\ttest",
            "5\tBroken table\tLiving room\tmodels/broken.obj\t80\t60\t75\ttest"]
    (root / "INDEX.tsv").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture(scope="module")
def library(library_dir):
    return FurnitureLibrary.load(library_dir, max_faces=600, pitch=0.02)


@pytest.fixture(scope="module")
def body():
    return BodyModel.load()


@pytest.fixture(scope="module")
def walk():
    return import_motion(FIX / "bandai_walk_excerpt.bvh")


@pytest.fixture(scope="module")
def sit():
    return synthetic_sit_motion(n_stand=6, n_down=12, n_hold=12)


@pytest.fixture(scope="module")
def turn():
    return _turned(import_motion(FIX / "bandai_walk_normal_125.bvh"), 90.0, 30, 90)


def _turned(m, degrees, a, b):
    """The walk with its heading turned by ``degrees`` about the vertical, evenly over frames a..b:
    the root's rotation and each frame's step are turned alike (a left turn for degrees > 0)."""
    th = np.radians(degrees) * np.clip((np.arange(len(m)) - a) / (b - a), 0.0, 1.0)
    Rz = np.zeros((len(m), 3, 3))
    Rz[:, 0, 0] = Rz[:, 1, 1] = np.cos(th)
    Rz[:, 1, 0], Rz[:, 0, 1], Rz[:, 2, 2] = np.sin(th), -np.sin(th), 1.0
    steps = np.einsum("tij,tj->ti", Rz[1:], np.diff(m.transl, axis=0))
    transl = np.concatenate([m.transl[:1], m.transl[:1] + np.cumsum(steps, 0)])
    rot = m.local_rotmats.copy()
    rot[:, 0] = Rz @ rot[:, 0]
    return Motion(rot, transl, m.skeleton, m.fps)


def _verts(m, body):
    return body.pose(m.local_rotmats, m.transl, m.skeleton)


def test_library_load(library):
    assert [it.id for it in library] == ["1", "2", "3"]
    assert [it.kind for it in library] == ["table", "chair", "stool"]
    assert {s[0] for s in library.skipped} == {"4", "5"}
    for it, size in zip(library, [(0.8, 0.6, 0.75), (0.45, 0.5, 0.9), (0.35, 0.35, 0.6)]):
        v = it.vertices
        assert v.dtype == np.float32 and it.faces.shape[1] == 3 and 0 < len(it.faces) <= 600
        np.testing.assert_allclose(v.max(0) - v.min(0), size, atol=1e-5)      # the catalogue box
        np.testing.assert_allclose(v.min(0)[2], 0.0, atol=1e-6)                 # on the floor
        np.testing.assert_allclose((v.max(0) + v.min(0))[:2], 0.0, atol=1e-5)  # centred
        assert _odd_edges(it.faces) == 0                                        # a closed surface
        assert it.sdf([[0, 0, size[2] + 0.2]])[0] > 0.1
    chair = library["2"]
    back = chair.vertices[chair.vertices[:, 2] > 0.7]
    assert back[:, 1].mean() < -0.15                                            # front +y, back at -y
    assert abs(chair.seat_height - 0.42) < 0.03 and abs(library["3"].seat_height - 0.60) < 0.03
    assert library["1"].seat_height is None and abs(library["1"].top_height - 0.75) < 0.03
    assert chair.sdf([[0.0, 0.0, 0.40]])[0] < 0                                 # inside the seat slab


def test_library_errors(tmp_path):
    with pytest.raises(InputError, match="INDEX.tsv"):
        FurnitureLibrary.load(tmp_path)
    (tmp_path / "INDEX.tsv").write_text("id\tname\tcategory\tobj\twidth_cm\tdepth_cm\theight_cm\n1\tX\tY\tnone.obj\t1\t1\t1\n")
    with pytest.raises(InputError, match="no usable furniture"):
        FurnitureLibrary.load(tmp_path)


def test_cache_roundtrip(library, tmp_path):
    library.save(tmp_path / "lib.npz")
    back = FurnitureLibrary.from_cache(tmp_path / "lib.npz")
    assert back.fingerprint == library.fingerprint and back.skipped == library.skipped
    for a, b in zip(library, back):
        assert a.meta() == b.meta()
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    with pytest.raises(InputError):
        FurnitureLibrary.from_cache(tmp_path / "missing.npz")


def test_walk_room(library, body, walk):
    V = _verts(walk, body)
    spec = synthesize_room(walk, library, 3, body, vertices=V)
    assert 1 <= len(spec.objects) <= 6 and spec.motion["activity"] == "walk"
    # no body-furniture (or wall) intersection; at least one object within reach
    assert collision(V, spec.scene(library, floor=False))["collision_frame_ratio"] == 0.0
    furniture = spec.scene(library, floor=False, walls=False)
    _, d = furniture.nearest(V.reshape(-1, 3))
    assert 0.02 <= d.min() <= 0.6
    for o, (_, kind, v, f) in zip(spec.objects, spec.parts(library, floor=False, walls=False)):
        _, d = Scene.from_mesh((v, f)).nearest(V.reshape(-1, 3))
        assert 0.02 <= d.min() <= 0.65, o                   # clear of the body, within reach
        assert abs(v[:, 2].min() - 0.001) < 1e-5            # stands on the floor (1 mm above the slab)
    # the mesh: all parts, a floor slab with its top at z = 0 and four walls around the body
    parts = spec.parts(library)
    assert [p[1] for p in parts[len(spec.objects):]] == ["floor"] + ["wall"] * 4
    floor = parts[len(spec.objects)][2]
    np.testing.assert_allclose(floor[:, 2].max(), 0.0, atol=1e-9)
    m = spec.mesh(library)
    assert len(m.faces) == sum(len(p[3]) for p in parts)
    room = spec.scene(library)
    assert (room.sdf(walk.joints[:, 0]) > 0.3).all()        # pelvis inside the room, away from walls


def test_determinism_and_json(library, body, walk):
    V = _verts(walk, body)
    a = synthesize_room(walk, library, 7, body, vertices=V)
    b = synthesize_room(walk, library, 7, body, vertices=V)
    c = synthesize_room(walk, library, 8, body, vertices=V)
    assert a.to_json() == b.to_json()
    assert a.to_json() != c.to_json()
    back = RoomSpec.from_json(a.to_json())
    assert back == a and len(a.to_json()) < 4000
    m0, m1 = a.mesh(library), back.mesh(library)
    assert np.array_equal(m0.vertices, m1.vertices) and np.array_equal(m0.faces, m1.faces)


def test_sit_gets_a_seat(library, body, sit):
    V = _verts(sit, body)
    spec = synthesize_room(sit, library, 0, body, vertices=V, n_objects=(2, 3))
    sup = spec.motion["support"]
    assert spec.motion["activity"] == "sit" and sup["type"] == "seat", sup.get("reason")
    seat = spec.objects[0]
    assert seat["role"] == "support" and seat["kind"] in ("chair", "stool")
    assert collision(V, spec.scene(library, floor=False))["collision_frame_ratio"] == 0.0
    # a surface under the buttocks, a few cm down: probe a vertical line there
    furniture = spec.scene(library, floor=False, walls=False)
    x, y = sup["buttock_xy"]
    z = np.arange(sup["buttock_z"], 0.0, -0.005)
    inside = furniture.sdf(np.stack([np.full_like(z, x), np.full_like(z, y), z], 1)) < 0
    assert inside.any()
    top = z[np.argmax(inside)]
    assert 0.005 < sup["buttock_z"] - top < 0.07
    # and under the pelvis joint of the seated frames
    pel = sit.joints[sup["frames"][1], 0]
    zz = np.arange(pel[2], 0.0, -0.01)
    assert (furniture.sdf(np.stack([np.full_like(zz, pel[0]), np.full_like(zz, pel[1]), zz], 1)) < 0).any()


def test_squat_fixture_is_a_crouch(library, body):
    m = import_motion(FIX / "hdm05_bd_squat1Reps_001_120_excerpt.amc", asf=FIX / "hdm05_bd.asf")
    V = _verts(m, body)
    spec = synthesize_room(m, library, 1, body, vertices=V)
    assert spec.motion["activity"] == "crouch" and spec.motion["support"]["type"] == "none"
    assert "support" not in [o["role"] for o in spec.objects]
    assert collision(V, spec.scene(library, floor=False))["collision_frame_ratio"] == 0.0


def test_room_scene_fn_and_render(library, body, walk, tmp_path):
    fn = room_scene_fn(library, body, n_objects=(2, 3), walls=False)
    s1, s2 = fn(walk, 5), fn(walk, 5)
    assert isinstance(s1, Scene) and s1.kind == "mesh"
    q = walk.joints[::10, 0]
    np.testing.assert_array_equal(s1.sdf(q), s2.sdf(q))
    spec = fn.spec(walk, 5)
    assert spec.walls is None and len(spec.parts(library)) == len(spec.objects) + 1
    png = tmp_path / "room.png"
    render_room(spec, library, walk.slice(0, 10), png, body, n_bodies=1, dpi=30)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_shortcut_room(library, body, turn, tmp_path):
    V = _verts(turn, body)
    spec = synthesize_room(turn, library, 0, body, vertices=V, kind="shortcut")
    assert spec.kind == "shortcut" and spec.key_every == 60
    keys = spec.motion["shortcut"]["keys"]
    assert keys == [0, 60, 120, len(turn) - 1]
    Vi = _verts(interpolate(turn, keys), body)
    room = spec.scene(library, floor=False)
    # the true motion never touches the furniture; the straight in-between of its keys goes through it
    assert collision(V, room)["collision_frame_ratio"] == 0.0
    assert collision(Vi, room)["collision_frame_ratio"] * len(Vi) >= 5      # in several frames
    assert spec.motion["shortcut"]["frames_hit"] >= 5
    short = [i for i, o in enumerate(spec.objects) if o["role"] == "shortcut"]
    assert len(short) == 1
    _, _, v, f = spec.parts(library, floor=False, walls=False)[short[0]]
    obj = Scene.from_mesh((v, f))
    assert (obj.sdf(Vi[keys].reshape(-1, 3)) > 0).all()      # not at the keys: they are the truth
    p = V.reshape(-1, 3)
    near = p[((p >= v.min(0) - 0.1) & (p <= v.max(0) + 0.1)).all(1)]
    assert len(near) == 0 or obj.nearest(near)[1].min() >= 0.02      # the clearance of "around" rooms
    assert abs(v[:, 2].min() - 0.001) < 1e-5                 # on the floor
    np.testing.assert_allclose(np.ptp(v, 0)[2], library[spec.objects[short[0]]["id"]].size[2]
                               * spec.objects[short[0]]["scale"], atol=1e-6)  # upright: its height is the item's
    # a grid centred on the keys holds the whole shortcut object (benchmarks/inbetween.py's measure)
    from helpers import load_script

    cov = load_script("benchmarks/inbetween.py", "bench_inbetween").shortcut_grid_coverage([spec], [turn], library, body)
    assert cov["keys"] == 1.0 and 0.0 <= cov["first"] <= 1.0
    # the stored form
    back = RoomSpec.from_json(spec.to_json())
    assert back == spec and back.kind == "shortcut" and back.key_every == 60
    assert synthesize_room(turn, library, 0, body, vertices=V, kind="shortcut") == spec     # deterministic
    png = tmp_path / "shortcut.png"                          # drawn with the key interpolation
    render_room(spec, library, turn, png, body, n_bodies=1, dpi=30)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_around_is_the_default_and_old_specs_read(library, body, walk):
    V = _verts(walk, body)
    spec = synthesize_room(walk, library, 3, body, vertices=V)
    assert spec.kind == "around" and spec.key_every is None
    assert synthesize_room(walk, library, 3, body, vertices=V, kind="around", key_every=10) == spec
    d = spec.to_dict()
    assert d["version"] == 2 and d["kind"] == "around"
    old = {k: v for k, v in d.items() if k not in ("kind", "key_every")}
    old["version"] = 1                                       # a spec written before the shortcut rooms
    back = RoomSpec.from_json(old)
    assert back == spec and back.kind == "around"
    with pytest.raises(InputError, match="version"):
        RoomSpec.from_json({**d, "version": 99})


def test_no_shortcut_on_a_straight_walk(library, body, walk, turn):
    with pytest.raises(NoShortcut, match=r"stays within 0\.\d\d m of the true motion"):
        synthesize_room(walk, library, 0, body, kind="shortcut")
    assert issubclass(NoShortcut, InputError)
    with pytest.raises(InputError, match="room kind"):
        synthesize_room(walk, library, 0, body, kind="through")
    with pytest.raises(InputError, match="key_every"):
        room_scene_fn(library, body, kind="shortcut", key_every=0)
    fn = room_scene_fn(library, body, kind="shortcut", n_objects=(1, 2), walls=False)
    spec = fn.spec(turn, 4)
    assert spec.kind == "shortcut" and spec.walls is None and spec.objects[0]["role"] == "shortcut"
    with pytest.raises(NoShortcut):
        fn(walk, 4)


def test_precomputed_rooms_match_the_rooms_placed_on_the_fly(library, walk, turn, tmp_path):
    from scenemi.data.rooms import PrecomputedRooms, build_room_specs
    from scenemi.data.rooms.precomputed import wants_room, wants_shortcut

    # seeds: two with a room (one tried as a shortcut), one without
    seeds = [s for s in range(1, 400, 7) if wants_shortcut(s, 0.5)][:1] + \
            [s for s in range(1, 400, 7) if not wants_shortcut(s, 0.5)][:1] + [2**32 - 5]
    windows = list(zip(seeds, [turn, walk, walk]))
    out = tmp_path / "rooms.jsonl"
    got = build_room_specs(windows, library, out, fraction=0.5, shortcut_fraction=0.5, workers=2, progress=False)
    assert got == {"rooms": 2, "shortcut": 1, "around": 1, "placed_now": 2}
    assert not wants_room(seeds[2], 0.5)
    rooms = PrecomputedRooms(out, library)
    assert len(rooms) == 2 and rooms(walk, seeds[2]) is None
    assert [rooms.kind(s) for s in seeds] == ["shortcut", "around", None]
    assert rooms.spec(seeds[0]) == synthesize_room(turn, library, seeds[0], kind="shortcut")
    assert rooms.spec(seeds[1]) == synthesize_room(walk, library, seeds[1])
    assert not rooms(turn, seeds[0]).is_empty
    # a second build keeps what is there and places nothing
    again = build_room_specs(windows, library, out, fraction=0.5, shortcut_fraction=0.5, workers=1, progress=False)
    assert again["placed_now"] == 0 and again["rooms"] == 2
    (tmp_path / "bad.jsonl").write_text("{}\n")
    with pytest.raises(InputError, match="not a room-spec file"):
        PrecomputedRooms(tmp_path / "bad.jsonl", library)
