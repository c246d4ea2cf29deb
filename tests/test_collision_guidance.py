"""Collision guidance (the sampler's step 2b): the generated frames leave the furniture, the keys stay."""
import numpy as np
import pytest
import torch
import trimesh

from scenemi.core import metrics as M
from scenemi.core.body import BodyModel
from scenemi.core.scene import Scene
from scenemi.data.synthetic import synthetic_motion
from scenemi.errors import InputError
from scenemi.model.checkpoint import Stats
from scenemi.model.sampler import inbetween, push_out_of_scene
from scenemi.model.scene_features import CLEARANCE_SHAPE, VOXEL, clearance_field, sample_grid


def test_clearance_field_leaves_the_floor_out():
    floor = trimesh.creation.box(bounds=[[-5, -5, -0.1], [5, 5, 0.0]])
    box = trimesh.creation.box(bounds=[[1.0, -0.5, 0.0], [2.0, 0.5, 1.0]])
    scene = Scene.from_mesh(trimesh.util.concatenate([floor, box]))
    f, lo = clearance_field(scene, np.eye(3), np.zeros(3), (0.0, 0.0))
    assert f.shape == CLEARANCE_SHAPE and np.allclose(lo, [-3.2, -3.2, 0.0])
    at = lambda p: float(sample_grid(torch.from_numpy(f)[None], torch.tensor([[p]], dtype=torch.float32),  # noqa: E731
                                     torch.from_numpy(lo)[None].float(), VOXEL)[0, 0])
    assert at([1.5, 0.0, 0.5]) == pytest.approx(0.60, abs=0.01)      # cell centres 0.45 m deep, + 0.15 margin
    assert at([0.95, 0.0, 0.5]) == pytest.approx(0.10, abs=0.02)     # 5 cm in front of it
    assert at([-1.0, 0.0, 0.05]) == 0.0                               # a foot on the floor
    assert at([-1.0, 0.0, 0.5]) == 0.0
    assert not clearance_field(None, np.eye(3), np.zeros(3), (0.0, 0.0))[0].any()


def test_one_step_moves_only_free_frames_out_of_the_box():
    from scenemi.core.features import encode
    from scenemi.core.skeleton import fk_numpy
    from scenemi.model.train import body_points, fk_joints

    m = synthetic_motion(8, seed=0)
    L, tr = m.local_rotmats.copy(), m.transl.copy()
    tr[:, :2] = 0.05                                                  # the pelvis over the box's middle
    x = torch.from_numpy(encode(L, tr, fk_numpy(L, tr, m.skeleton))).float()[None]
    box = Scene.from_mesh(trimesh.creation.box(bounds=[[-0.4, -0.4, 0.0], [0.4, 0.4, 1.2]]))
    f, lo = clearance_field(box, np.eye(3), np.zeros(3), (0.0, 0.0))
    field, lo = torch.from_numpy(f)[None], torch.from_numpy(lo)[None].float()
    free = torch.ones(1, 8, dtype=torch.bool)
    free[0, 0] = False                                                # a key
    off = torch.from_numpy(m.skeleton.offsets).float()[None]
    stats = Stats.identity()
    out = x
    for _ in range(20):
        out = push_out_of_scene(out, stats, off, field, lo, free, 1.0)
    assert torch.equal(out[0, 0], x[0, 0])                            # the key frame is not touched

    def reach(v):
        P = body_points(fk_joints(v, off)).reshape(1, -1, 3)
        return sample_grid(field, P, lo, VOXEL).reshape(8, -1).mean(-1)

    before, after = reach(x), reach(out)
    assert float(before[1:].min()) > 0.1 and float(after[1:].max()) < 0.25 * float(before[1:].min())
    assert float(after[0]) == pytest.approx(float(before[0]))


def test_inbetween_with_collision_guidance_leaves_the_box():
    m = synthetic_motion(121, seed=1)
    J = m.joints
    c = 0.5 * (J[0, 0] + J[120, 0])                                  # on the straight chord of the keys
    box = trimesh.creation.box(extents=[0.5, 0.5, 0.8])
    box.apply_translation([c[0], c[1], 0.4])
    scene = Scene.from_mesh(box)
    body = BodyModel.load()
    torch.set_num_threads(1)
    kw = dict(key_indices=[0, 120], scene=scene, steps=20, body=body)   # the straight in-between crosses the box
    plain = inbetween(m, **kw)
    pushed = inbetween(m, collision_guidance=3.0, **kw)
    col = lambda r: M.collision(body.pose(r.local_rotmats, r.transl, r.skeleton), scene)["collision_frame_ratio"]  # noqa: E731
    assert col(plain) > 0.03 and col(pushed) < 0.5 * col(plain)
    assert pushed.meta["collision_guidance"] == 3.0 and plain.meta["collision_guidance"] == 0.0
    keys = [0, 120]
    assert np.abs(pushed.joints[keys] - plain.joints[keys]).max() < 0.03        # the keys stay where they were
    jerk = lambda r: M.jerk(r.joints, r.fps)  # noqa: E731
    assert jerk(pushed) < 100.0             # smoothed in time: a detour, no jolt (real mocap: 70-150 m/s^3)
    with pytest.raises(InputError, match="collision_guidance"):
        inbetween(m, collision_guidance=-1.0, **kw)
