"""Scene: signed distance against a box, as a mesh, an SDF grid and a point cloud; load_scene."""
import json

import numpy as np
import pytest
import trimesh

from scenemi.errors import InputError
from scenemi.core.scene import Scene, load_scene

CENTRE = np.array([1.0, 2.0, 0.5])


def box_sdf(p, centre=CENTRE, half=0.5):
    q = np.abs(np.asarray(p) - centre) - half
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)


def box_grid(n=41, pad=0.5):
    lo, hi = CENTRE - 0.5 - pad, CENTRE + 0.5 + pad
    axes = [np.linspace(lo[i], hi[i], n) for i in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return box_sdf(g), lo, hi


def box_mesh():
    return trimesh.creation.box(extents=(1, 1, 1), transform=trimesh.transformations.translation_matrix(CENTRE))


QUERIES = CENTRE + np.array([[0, 0, 0], [0.2, 0.1, -0.3], [1.5, 0, 0], [0, -0.8, 0], [0.7, 0.7, 0.0]])


def test_mesh_sdf_and_nearest():
    s = Scene.from_mesh(box_mesh())
    assert s.kind == "mesh" and not s.is_empty
    np.testing.assert_allclose(s.sdf(QUERIES), box_sdf(QUERIES), atol=1e-5)
    c, d = s.nearest(QUERIES)
    np.testing.assert_allclose(d, np.abs(box_sdf(QUERIES)), atol=1e-5)
    np.testing.assert_allclose(c[2], CENTRE + [0.5, 0, 0], atol=1e-5)
    np.testing.assert_allclose(s.bounds, [CENTRE - 0.5, CENTRE + 0.5])
    m = box_mesh()
    s2 = Scene.from_mesh((m.vertices, m.faces))
    np.testing.assert_allclose(s2.sdf(QUERIES), s.sdf(QUERIES))
    assert s.sdf(np.zeros((0, 3))).shape == (0,)


def test_grid_sdf_inside_and_outside():
    g, lo, hi = box_grid()
    s = Scene.from_sdf_grid(g, lo, hi)
    assert s.kind == "sdf_grid"
    # grid nodes are exact
    np.testing.assert_allclose(s.sdf(CENTRE[None]), [-0.5], atol=1e-12)
    # inside the grid, within a cell size of the analytic value
    np.testing.assert_allclose(s.sdf(QUERIES[:2]), box_sdf(QUERIES[:2]), atol=0.05)
    # outside the grid: distance to the grid box + value at the clamped point
    far = CENTRE + np.array([[3.0, 0, 0], [0, 0, -2.0]])
    np.testing.assert_allclose(s.sdf(far), [3.0 - 1.0 + 0.5, 2.0 - 1.0 + 0.5], atol=1e-9)
    c, d = s.nearest(CENTRE + np.array([[0.8, 0.0, 0.0]]))
    np.testing.assert_allclose(c, [CENTRE + [0.5, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(d, [0.3], atol=1e-6)


def test_points_unsigned_and_empty():
    pts, _ = trimesh.sample.sample_surface(box_mesh(), 2000, seed=0)
    s = Scene.from_points(pts)
    d = s.sdf(QUERIES)
    assert (d >= 0).all()
    c, dn = s.nearest(QUERIES)
    np.testing.assert_allclose(dn, np.linalg.norm(c - QUERIES, axis=1))
    np.testing.assert_allclose(d, dn)
    e = Scene.empty()
    assert e.is_empty and np.isinf(e.sdf(QUERIES)).all()
    assert Scene.from_points(np.zeros((0, 3))).is_empty


def test_bad_construction():
    m = box_mesh()
    with pytest.raises(InputError, match="no faces"):
        Scene.from_mesh((m.vertices, np.zeros((0, 3), int)))
    with pytest.raises(InputError, match="out of range"):
        Scene.from_mesh((m.vertices, m.faces + 100))
    g, lo, hi = box_grid(5)
    g[1, 2, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        Scene.from_sdf_grid(g, lo, hi)
    with pytest.raises(InputError, match="shape"):
        Scene.from_sdf_grid(np.zeros((4, 4)), lo, hi)
    with pytest.raises(InputError, match="min < max"):
        Scene.from_sdf_grid(np.zeros((4, 4, 4)), hi, lo)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        Scene.from_mesh(m).sdf(np.zeros((3, 2)))


def test_load_ply_npz_and_prox_json(tmp_path):
    ply = tmp_path / "room.ply"
    box_mesh().export(ply)
    s = load_scene(ply)
    assert s.kind == "mesh"
    np.testing.assert_allclose(s.sdf(QUERIES), box_sdf(QUERIES), atol=1e-5)

    g, lo, hi = box_grid(21)
    npz = tmp_path / "room.npz"
    np.savez(npz, sdf=g, min=lo, max=hi)
    np.testing.assert_allclose(load_scene(npz).sdf(CENTRE[None]), [-0.5], atol=1e-12)

    # PROX layout: sdf/<Scene>.json {min, max, dim} + sdf/<Scene>_sdf.npy (flat or cubic)
    d = tmp_path / "sdf"
    d.mkdir()
    (d / "Room.json").write_text(json.dumps({"min": lo.tolist(), "max": hi.tolist(), "dim": 21}))
    np.save(d / "Room_sdf.npy", g.astype(np.float32).reshape(-1))
    s = load_scene(d / "Room.json")
    assert s.kind == "sdf_grid"
    np.testing.assert_allclose(s.sdf(CENTRE[None]), [-0.5], atol=1e-6)


def test_load_glb_is_y_up(tmp_path):
    """A glTF is y up (the spec): load_scene turns it to our z up, (x, y, z) -> (x, -z, y),
    through every node transform; a .ply is taken as z up, as stored."""
    from stages.assemble import scene_glb

    # a user's own glb, vertices written y up (the box's z-up centre (1, 2, 0.5) is (1, 0.5, -2))
    m = box_mesh()
    m.vertices = m.vertices @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])   # (x, y, z) -> (x, z, -y)
    user = tmp_path / "user.glb"
    user.write_bytes(trimesh.Scene(m).export(file_type="glb"))
    s = load_scene(user)
    np.testing.assert_allclose(s.bounds, [CENTRE - 0.5, CENTRE + 0.5], atol=1e-6)
    np.testing.assert_allclose(s.sdf(QUERIES), box_sdf(QUERIES), atol=1e-5)
    # assemble's scene.glb: z-up world meshes under a root node that turns them y up
    ours = tmp_path / "scene.glb"
    ours.write_bytes(scene_glb([("box", box_mesh())]))
    assert trimesh.load(ours, force="mesh").bounds[1][1] == pytest.approx(CENTRE[2] + 0.5)   # raw: y up
    np.testing.assert_allclose(load_scene(ours).bounds, [CENTRE - 0.5, CENTRE + 0.5], atol=1e-6)
    np.testing.assert_allclose(load_scene(ours).sdf(QUERIES), box_sdf(QUERIES), atol=1e-5)


def test_load_errors(tmp_path):
    with pytest.raises(InputError, match="not found") as e:
        load_scene(tmp_path / "nope.ply")
    assert "nope.ply" in str(e.value)
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"this is not a ply file\x00\x01")
    with pytest.raises(InputError) as e:
        load_scene(bad)
    assert "bad.ply" in str(e.value)
    pc = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(pc)
    with pytest.raises(InputError, match="no faces") as e:
        load_scene(pc)
    assert "cloud.ply" in str(e.value)
    unk = tmp_path / "scene.xyz"
    unk.write_text("1 2 3\n")
    with pytest.raises(InputError, match="unknown scene extension"):
        load_scene(unk)

    g, lo, hi = box_grid(5)
    g[0, 0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", sdf=g, min=lo, max=hi)
    with pytest.raises(InputError, match="NaN") as e:
        load_scene(tmp_path / "nan.npz")
    assert "nan.npz" in str(e.value)
    np.savez(tmp_path / "flat.npz", sdf=np.zeros((5, 5)), min=lo, max=hi)
    with pytest.raises(InputError, match="shape"):
        load_scene(tmp_path / "flat.npz")
    np.savez(tmp_path / "nokeys.npz", grid=np.zeros((5, 5, 5)))
    with pytest.raises(InputError, match="missing key"):
        load_scene(tmp_path / "nokeys.npz")

    (tmp_path / "Lone.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1], "dim": 4}))
    with pytest.raises(InputError, match="Lone_sdf.npy"):
        load_scene(tmp_path / "Lone.json")
    np.save(tmp_path / "Lone_sdf.npy", np.zeros(60))
    with pytest.raises(InputError, match="64") as e:
        load_scene(tmp_path / "Lone.json")
    assert "Lone_sdf.npy" in str(e.value)
    (tmp_path / "Broken.json").write_text("{not json")
    with pytest.raises(InputError, match="Broken.json"):
        load_scene(tmp_path / "Broken.json")
