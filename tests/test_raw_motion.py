import json

import numpy as np
import pytest

from scenemi.core import rotations as r
from scenemi.errors import InputError
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.skeleton import NUM_JOINTS, Skeleton
from stages import raw_motion


def cam_motion(rng, T):
    L = r.axis_angle_to_matrix(rng.normal(scale=0.3, size=(T, NUM_JOINTS, 3)))
    return Motion(L, rng.normal(size=(T, 3)) + [0, 0, 3], Skeleton.default(), 30.0, meta={"frame": "camera"})


def test_to_world_moves_joints_rigidly(rng):
    m = cam_motion(rng, 8)
    M = np.eye(4)
    M[:3, :3] = r.axis_angle_to_matrix(np.array([-np.pi / 2 - 0.2, 0.0, 0.1]))
    M[:3, 3] = [0.0, 0.0, 1.4]
    w = raw_motion.to_world(m, np.broadcast_to(M, (8, 4, 4)))
    expect = m.joints @ M[:3, :3].T + M[:3, 3]
    assert np.allclose(w.joints, expect, atol=1e-9) and w.meta["frame"] == "world"


def test_slow_source_goes_on_the_grid_without_duplicates(rng):
    m = cam_motion(rng, 5)
    times = np.arange(5) / 10.0  # a 10 fps source
    g = raw_motion.to_grid(m, times)
    assert len(g) == 13 and g.fps == 30.0
    assert np.flatnonzero(g.valid).tolist() == [0, 3, 6, 9, 12]  # only observed ticks are valid
    assert np.allclose(g.transl[g.valid], m.transl)
    assert np.isfinite(g.local_rotmats).all()


def test_thirty_fps_source_is_unchanged(rng):
    m = cam_motion(rng, 6)
    g = raw_motion.to_grid(m, np.arange(6) / 29.97)
    assert len(g) == 6 and g.valid.all()


def test_run_writes_world_npz_and_bvh(rng, tmp_path):
    m = cam_motion(rng, 4)
    m.valid[2] = False
    save_motion(tmp_path / "cam.npz", m, frame="camera")
    M = np.eye(4)
    M[2, 3] = 1.0
    (tmp_path / "camera.json").write_text(json.dumps({"cam2world": M.tolist()}))
    (tmp_path / "video.json").write_text(json.dumps({"fps": 30.0, "n_frames": 4, "width": 64, "height": 48,
                                                     "frame_times": (np.arange(4) / 30).tolist()}))
    s = raw_motion.run(tmp_path / "cam.npz", tmp_path / "camera.json", tmp_path / "video.json",
                       tmp_path / "raw.npz", tmp_path / "raw.bvh")
    w = load_motion(tmp_path / "raw.npz")
    assert w.meta["frame"] == "world" and w.valid.tolist() == [True, True, False, True]
    assert np.allclose(w.joints, m.joints + [0, 0, 1], atol=1e-5)
    assert (tmp_path / "raw.bvh").read_text().startswith("HIERARCHY") and s["valid_frames"] == 3


def test_bad_camera_file(rng, tmp_path):
    (tmp_path / "camera.json").write_text(json.dumps({"cam2world": [[1, 0], [0, 1]]}))
    with pytest.raises(InputError, match="camera.json: cam2world must be"):
        raw_motion.load_cam2world(tmp_path / "camera.json", 3)


def test_grid_ticks_count_from_the_first_frame():
    from stages.raw_motion import grid_ticks

    # a clip whose first extracted frame is not at 0 s (a trimmed source, PROX time stamps)
    assert grid_ticks([12.0, 12.0 + 1 / 30, 12.0 + 2 / 30, 12.1 + 1 / 30]).tolist() == [0, 1, 2, 4]
