"""Metrics on analytic motions (T = 60 at 30 fps) and analytic box scenes."""
import json

import numpy as np
import pytest
import trimesh

from scenemi.core import metrics as M
from scenemi.errors import InputError
from scenemi.core.scene import Scene, load_scene
from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS

T, FPS = 60, 30.0
t = np.arange(T) / FPS


def body(vx=0.0, foot_z=0.02, T=T):
    """22 joints: toes at foot_z, ankles 0.06 above them, the rest at 0.5..1.6 m; the whole body
    translates along x at vx m/s."""
    rest = np.zeros((22, 3))
    rest[:, 0] = np.linspace(-0.3, 0.3, 22)
    rest[:, 2] = np.linspace(0.5, 1.6, 22)
    rest[list(FOOT_JOINTS), 2] = foot_z
    rest[list(ANKLE_JOINTS), 2] = foot_z + 0.06
    j = np.repeat(rest[None], T, 0)
    j[:, :, 0] += vx * (np.arange(T) / FPS)[:, None]
    return j


# ------------------------------------------------------------------ foot skating
def test_foot_skating_analytic():
    assert M.foot_skating(body(1.0), FPS) == 1.0
    assert M.foot_skating(body(1.0), FPS, smooth=5) == 1.0
    assert M.foot_skating(body(0.0), FPS) == 0.0
    assert M.foot_skating(body(1.0, foot_z=0.2), FPS) == 0.0
    assert M.foot_skating(body(0.4), FPS) == 0.0
    # one foot lifted: still every step skates (either foot)
    j = body(1.0)
    j[:, FOOT_JOINTS[0], 2] = 0.3
    assert M.foot_skating(j, FPS) == 1.0
    # feet lifted for the second half: contact needs both frames below 0.05 -> 29 of 59 steps
    j = body(1.0)
    j[30:, list(FOOT_JOINTS), 2] = 0.3
    assert M.foot_skating(j, FPS) == pytest.approx(29 / 59)
    # fps matters: same per-frame displacement at 10 fps is 1/3 the speed
    assert M.foot_skating(body(1.0), 10.0) == 0.0


def test_foot_skating_prox():
    # ankle 0.08 < 0.15, toe 0.02 < 0.10, 1 m/s > 0.1 m/s
    assert M.foot_skating_prox(body(1.0), FPS) == 1.0
    assert M.foot_skating_prox(body(0.05), FPS) == 0.0
    assert M.foot_skating_prox(body(1.0, foot_z=0.12), FPS) == 0.0     # toe too high
    j = body(1.0)
    j[:, ANKLE_JOINTS[1], 2] = 0.2                                      # right ankle too high
    assert M.foot_skating_prox(j, FPS) == 0.0                           # needs both feet
    assert M.foot_skating(j, FPS) == 1.0


# ------------------------------------------------------------------ smoothness
def test_accel_jerk_analytic():
    j = body(1.3)
    j[:, :, 1] += -0.7 * t[:, None]
    assert M.accel(j, FPS) == pytest.approx(0.0, abs=1e-9)
    assert M.jerk(j, FPS) == pytest.approx(0.0, abs=1e-9)
    a = 2.5
    j = body()
    j[:, :, 0] += 0.5 * a * t[:, None] ** 2
    assert M.accel(j, FPS) == pytest.approx(a, rel=1e-9)
    assert M.jerk(j, FPS) == pytest.approx(0.0, abs=1e-6)
    c = 0.8                                  # x = c t^3 -> jerk = 6 c
    j = body()
    j[:, :, 2] += c * t[:, None] ** 3
    assert M.jerk(j, FPS) == pytest.approx(6 * c, rel=1e-6)
    # mean |a| of 6 c t over the interior frames t = 1..T-2
    assert M.accel(j, FPS) == pytest.approx(6 * c * t[1:-1].mean(), rel=1e-6)


def test_valid_mask_uses_only_full_windows():
    j = body(1.0)
    j[:, :, 0] += 0.5 * 2.0 * t[:, None] ** 2
    valid = np.ones(T, bool)
    valid[20:25] = False
    j[20:25] = np.nan                        # never read
    assert M.accel(j, FPS, valid=valid) == pytest.approx(2.0, rel=1e-9)
    assert M.foot_skating(j, FPS, valid=valid) == 1.0
    assert M.foot_skating(j, FPS, smooth=5, valid=valid) == 1.0
    with pytest.raises(InputError, match="NaN"):
        M.accel(j, FPS)
    ref = j + [0.03, 0.04, 0.0]
    assert M.mpje_all(j, ref, valid=valid) == pytest.approx(0.05)
    out = M.compute_metrics(j, FPS, reference=ref, key_frames=[0, 22, 59], valid=valid)
    assert out["mpje_key"] == pytest.approx(0.05)
    with pytest.raises(InputError, match="consecutive valid"):
        M.jerk(body(), FPS, valid=np.arange(T) % 3 == 0)


# ------------------------------------------------------------------ position error
def test_mpje():
    j = body(0.7)
    ref = j + np.array([0.03, 0.04, 0.0])
    assert M.mpje(j, ref) == pytest.approx(0.05)
    ref2 = ref.copy()
    ref2[10] = j[10]
    assert M.mpje_key(j, ref2, [10]) == pytest.approx(0.0)
    assert M.mpje_key(j, ref2, [0, 10]) == pytest.approx(0.025)
    assert M.mpje_all(j, ref2) == pytest.approx(0.05 * 59 / 60)
    with pytest.raises(InputError, match="out of range"):
        M.mpje_key(j, ref, [60])
    with pytest.raises(InputError, match="differs"):
        M.mpje(j, ref[:10])


# ------------------------------------------------------------------ collision
def blob(centre):
    """A body of surface points: the centre and a 0.2 m sphere of points around it."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(199, 3))
    d = 0.2 * d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.concatenate([[centre], centre + d])


C = np.array([1.0, -0.5, 0.8])


def box_scenes():
    mesh = trimesh.creation.box(extents=(1, 1, 1), transform=trimesh.transformations.translation_matrix(C))
    n = 31
    lo, hi = C - 0.75, C + 0.75
    g = np.stack(np.meshgrid(*[np.linspace(lo[i], hi[i], n) for i in range(3)], indexing="ij"), -1)
    q = np.abs(g - C) - 0.5
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    return {"mesh": Scene.from_mesh(mesh), "grid": Scene.from_sdf_grid(sdf, lo, hi)}, mesh, (sdf, lo, hi)


@pytest.mark.parametrize("kind", ["mesh", "grid"])
def test_collision_box(kind):
    scene = box_scenes()[0][kind]
    inside = np.repeat(blob(C)[None], T, 0)
    r = M.collision(inside, scene)
    assert r["collision_frame_ratio"] == 1.0
    assert r["penetration_max"] == pytest.approx(0.5, abs=1e-4)
    assert r["contact_ratio"] == 0.0             # nothing within 2 cm of a wall
    outside = inside + [3.0, 0, 0]
    r = M.collision(outside, scene)
    assert r == {"collision_frame_ratio": 0.0, "penetration_max": 0.0, "contact_ratio": 0.0}
    half = inside.copy()
    half[::2] += [3.0, 0, 0]
    r = M.collision(half, scene)
    assert r["collision_frame_ratio"] == 0.5 and r["penetration_max"] == pytest.approx(0.5, abs=1e-4)
    # resting on the top face: a point at 1 cm above -> contact, no collision
    top = np.repeat(blob(C + [0, 0, 0.71])[None], 4, 0)
    r = M.collision(top, scene)
    assert r["collision_frame_ratio"] == 0.0 and r["contact_ratio"] == 1.0
    assert M.collision(top, scene, tol=0.0)["penetration_max"] == 0.0


def test_collision_loaded_scenes(tmp_path):
    _, mesh, (sdf, lo, hi) = box_scenes()
    mesh.export(tmp_path / "box.ply")
    (tmp_path / "Box.json").write_text(json.dumps({"min": lo.tolist(), "max": hi.tolist(), "dim": 31}))
    np.save(tmp_path / "Box_sdf.npy", sdf.astype(np.float32))
    verts = np.repeat(blob(C)[None], 6, 0)
    verts[3:] += [0, 0, 5.0]
    for p in ("box.ply", "Box.json"):
        r = M.collision(verts, load_scene(tmp_path / p))
        assert r["collision_frame_ratio"] == 0.5
        assert r["penetration_max"] == pytest.approx(0.5, abs=1e-4)


def test_collision_points_and_empty_scene():
    _, mesh, _ = box_scenes()
    pts, _ = trimesh.sample.sample_surface(mesh, 500, seed=1)
    verts = np.repeat(blob(C)[None], 3, 0)
    for scene in (Scene.from_points(pts), Scene.empty()):
        r = M.collision(verts, scene)
        assert r["collision_frame_ratio"] == 0.0 and r["penetration_max"] == 0.0


def test_floor_contact_ratio():
    V = np.zeros((10, 4, 3))
    V[:, :, 2] = np.linspace(0.3, 1.2, 4)                  # lowest point 30 cm up: floating
    V[:4, 0, 2] = [0.0, 0.015, -0.01, 0.05]                # frames 0-2 touch (either side), frame 3 does not
    assert M.floor_contact_ratio(V) == pytest.approx(0.3)
    assert M.floor_contact_ratio(V, floor_z=0.3) == pytest.approx(0.6)   # the floor where the others stand
    valid = np.zeros(10, bool)
    valid[:3] = True
    assert M.floor_contact_ratio(V, valid=valid) == 1.0
    with pytest.raises(InputError):
        M.floor_contact_ratio(np.zeros((5, 3)))


def test_aggregate():
    a = {"accel": 1.0, "penetration_max": 0.2}
    b = {"accel": 3.0, "penetration_max": 0.4, "mpje_all": 0.1}
    assert M.aggregate([a, b]) == pytest.approx({"accel": 2.0, "penetration_max": 0.3, "mpje_all": 0.1})
    with pytest.raises(InputError):
        M.aggregate([])


# ------------------------------------------------------------------ compute_metrics
def test_compute_metrics_keys_and_json():
    j = body(1.0)
    out = M.compute_metrics(j, FPS)
    assert list(out) == ["foot_skating", "foot_skating_smoothed", "foot_skating_prox", "accel", "jerk"]
    ref = j + [0.03, 0.04, 0.0]
    scene = box_scenes()[0]["mesh"]
    verts = np.repeat(blob(C)[None], T, 0)
    out = M.compute_metrics(j, FPS, reference=ref, key_frames=[0, 30], vertices=verts, scene=scene)
    assert list(out) == list(M.METRIC_KEYS)
    assert all(type(v) is float for v in out.values())
    json.dumps(out)
    assert out["foot_skating"] == 1.0 and out["mpje_key"] == pytest.approx(0.05)
    assert out["collision_frame_ratio"] == 1.0
    assert "mpje_key" not in M.compute_metrics(j, FPS, reference=ref)
    assert set(M.CONSTANTS) >= {"FOOT_HEIGHT_THRESH", "FOOT_SPEED_THRESH", "CONTACT_DIST"}
    with pytest.raises(InputError, match="match the joints"):
        M.compute_metrics(j, FPS, vertices=verts[:10], scene=scene)


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("fn,need", [(M.foot_skating, 2), (M.foot_skating_prox, 2), (M.accel, 3),
                                     (M.jerk, 4), (M.compute_metrics, 4)])
def test_too_few_frames(fn, need):
    fn(body(T=need), FPS)
    with pytest.raises(InputError, match=f"at least {need} frames, got {need - 1}"):
        fn(body(T=need - 1), FPS)


def test_bad_input():
    with pytest.raises(InputError, match=r"\(T, 22, 3\)"):
        M.accel(np.zeros((10, 24, 3)), FPS)
    j = body()
    j[7, 3, 1] = np.nan
    for fn in (M.foot_skating, M.accel, M.jerk, M.compute_metrics):
        with pytest.raises(InputError, match="NaN.*frame 7"):
            fn(j, FPS)
    with pytest.raises(InputError, match="NaN"):
        M.mpje(j, body())
    with pytest.raises(InputError, match="fps"):
        M.accel(body(), 0)
    with pytest.raises(InputError, match="valid mask"):
        M.accel(body(), FPS, valid=np.ones(5, bool))
    with pytest.raises(InputError, match=r"\(T, V, 3\)"):
        M.collision(np.zeros((4, 3)), Scene.empty())
    with pytest.raises(ValueError):               # InputError is a ValueError
        M.jerk(body(T=2), FPS)
