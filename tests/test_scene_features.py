"""Scene features: the occupancy grid of a known box, BPS offsets to known planes, empty scenes."""
import logging

import numpy as np
import pytest
import trimesh

from scenemi.core.body import BodyModel
from scenemi.core.features import canonical_transform
from scenemi.core.scene import Scene
from scenemi.model.scene_features import (GRID_SHAPE, NO_SCENE_MESSAGE, bps_features, cell_centres, occupancy_grid,
                                    window_scene_features)
from scenemi.data.synthetic import synthetic_motion

# a box in the canonical frame whose faces lie on planes through cell centres, so every centre is
# either on a face (distance 0) or at least 0.1 m from it: no centre is near the 0.05 m threshold
BOX_LO = np.array([0.15, -0.45, 0.05])
BOX_HI = np.array([0.85, 0.35, 0.75])


def canonical_frame():
    """A window frame: a pelvis at (1.3, -0.7), facing 40 degrees off +y."""
    m = synthetic_motion(5, seed=3, heading=np.radians(40), start=(1.3, -0.7))
    R, t = canonical_transform(m.local_rotmats, m.transl, frame=0)
    return m, R, t


def world_box(R, t, with_floor=True):
    box = trimesh.creation.box(bounds=np.stack([BOX_LO, BOX_HI]))
    v = (box.vertices - t) @ R                     # canonical -> world: R^T (p - t)
    parts = [trimesh.Trimesh(v, box.faces, process=False)]
    if with_floor:
        parts.append(trimesh.Trimesh(np.array([[-9, -9, 0], [9, -9, 0], [9, 9, 0], [-9, 9, 0.0]]),
                                     np.array([[0, 1, 2], [0, 2, 3]]), process=False))
    return trimesh.util.concatenate(parts)


def expected_cells(shell=False):
    c = cell_centres()
    tol = 1e-6
    inside = ((c >= BOX_LO - tol) & (c <= BOX_HI + tol)).all(-1)
    if not shell:
        return inside
    interior = ((c >= BOX_LO + 0.1 - tol) & (c <= BOX_HI - 0.1 + tol)).all(-1)
    return inside & ~interior


def test_grid_layout():
    c = cell_centres()
    assert c.shape == GRID_SHAPE + (3,) == (24, 48, 48, 3)
    # [k, i, j] = [height z, forward y, lateral x]
    np.testing.assert_allclose(c[0, 0, 0], [-2.35, -2.35, 0.05])
    np.testing.assert_allclose(c[23, 47, 47], [2.35, 2.35, 2.35])
    np.testing.assert_allclose(c[3, 10, 20], [-2.4 + 2.05, -2.4 + 1.05, 0.35])


def test_occupancy_of_a_box_in_a_turned_window():
    _, R, t = canonical_frame()
    scene = Scene.from_mesh(world_box(R, t))
    occ = occupancy_grid(scene, R, t)                          # signed: the box is solid
    assert occ.shape == GRID_SHAPE and occ.dtype == np.uint8
    exp = expected_cells()
    assert exp.sum() == 8 * 9 * 8
    np.testing.assert_array_equal(occ.astype(bool), exp)      # and the floor at z = 0 is not marked
    # the cells are where the docstring says: x in [0.15, 0.85] -> j 25..32, y -> i 19..27, z -> k 0..7
    k, i, j = np.nonzero(occ)
    assert (k.min(), k.max(), i.min(), i.max(), j.min(), j.max()) == (0, 7, 19, 27, 25, 32)
    # surfaces only
    shell = occupancy_grid(scene, R, t, signed=False)
    np.testing.assert_array_equal(shell.astype(bool), expected_cells(shell=True))


def test_occupancy_from_sdf_grid_and_points():
    _, R, t = canonical_frame()
    # an analytic SDF of the box, sampled in the world on a 2.5 cm grid around it
    v = world_box(R, t, with_floor=False).vertices
    lo, hi = v.min(0) - 0.5, v.max(0) + 0.5
    axes = [np.linspace(lo[i], hi[i], int(round((hi[i] - lo[i]) / 0.025)) + 1) for i in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    pc = g @ R.T + t                                          # world -> canonical
    centre, half = (BOX_LO + BOX_HI) / 2, (BOX_HI - BOX_LO) / 2
    q = np.abs(pc - centre) - half
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    s = Scene.from_sdf_grid(sdf, [a[0] for a in axes], [a[-1] for a in axes])
    np.testing.assert_array_equal(occupancy_grid(s, R, t).astype(bool), expected_cells())
    # a point cloud on the box surface is unsigned: the shell
    pts = trimesh.sample.sample_surface_even(world_box(R, t, with_floor=False), 60000, seed=0)[0]
    occ = occupancy_grid(Scene.from_points(pts), R, t)
    np.testing.assert_array_equal(occ.astype(bool), expected_cells(shell=True))


def test_bps_to_a_floor_and_a_wall():
    body = BodyModel.load()
    m = synthetic_motion(12, seed=5, heading=np.radians(-30), start=(0.4, 0.2))
    R, t = canonical_transform(m.local_rotmats, m.transl, frame=0)
    key = np.zeros(12, bool)
    key[[0, 5, 11]] = True
    anchors = body.anchor_points(m.local_rotmats, m.transl, m.skeleton)          # (12, 64, 3) world
    floor = Scene.from_mesh((np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0.0]]),
                             np.array([[0, 1, 2], [0, 2, 3]])))
    bps = bps_features(m.local_rotmats, m.transl, m.skeleton, key, floor, R, body)
    assert bps.shape == (12, 64, 3) and bps.dtype == np.float32
    assert not bps[~key].any()                                                   # zero at non-key frames
    h = anchors[key, :, 2]
    exp = np.zeros((3, 64, 3))
    exp[..., 2] = -h / np.maximum(np.abs(h), 1.0)      # to the floor; beyond 1 m rescaled to unit length
    np.testing.assert_allclose(bps[key], exp, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(bps[key], axis=-1), np.minimum(np.abs(h), 1.0), atol=2e-5)
    assert (h > 1.0).any() and (h < 1.0).any()
    # a wall x = 0.9 (world): the offset is (0.9 - a_x, 0, 0) in the world, turned by R into the window
    wall = Scene.from_mesh((np.array([[0.9, -50, -50], [0.9, 50, -50], [0.9, 50, 50], [0.9, -50, 50.0]]),
                            np.array([[0, 1, 2], [0, 2, 3]])))
    bps = bps_features(m.local_rotmats, m.transl, m.skeleton, key, wall, R, body)
    off_w = np.zeros((3, 64, 3))
    off_w[..., 0] = 0.9 - anchors[key, :, 0]
    off_w /= np.maximum(np.linalg.norm(off_w, axis=-1, keepdims=True), 1.0)
    np.testing.assert_allclose(bps[key], off_w @ R.T, atol=2e-5)


def test_no_geometry_gives_zeros_and_says_so(caplog):
    m, R, t = canonical_frame()
    key = np.ones(len(m), bool)
    for scene in (None, Scene.empty(), Scene.from_points(np.zeros((0, 3)))):
        with caplog.at_level(logging.WARNING, logger="scenemi"):
            caplog.clear()
            f = window_scene_features(m.local_rotmats, m.transl, m.skeleton, key, scene, R, t)
        assert not f.has_scene
        assert not f.occupancy.any() and f.occupancy.shape == GRID_SHAPE
        assert not f.bps.any() and f.bps.shape == (len(m), 64, 3)
        if scene is not None:
            assert NO_SCENE_MESSAGE in caplog.text


def test_bad_transform():
    from scenemi.errors import InputError

    with pytest.raises(InputError):
        occupancy_grid(Scene.empty(), np.eye(2), np.zeros(3))
    with pytest.raises(InputError):
        occupancy_grid(Scene.empty(), np.eye(3), np.array([np.nan, 0, 0]))
