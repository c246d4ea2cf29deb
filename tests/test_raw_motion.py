import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenemi.core import rotations as r
from scenemi.errors import InputError
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import import_motion
from scenemi.core.skeleton import FOOT_JOINTS, JOINT_INDEX, NUM_JOINTS, Skeleton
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


# ----------------------------------------------------------------------------------- lean
MOCAP = Path(__file__).parent / "fixtures" / "mocap"


@pytest.fixture(scope="module")
def walk():
    return import_motion(MOCAP / "bandai_walk_normal_125.bvh").slice(0, 121)


def camera_along(x_axis, n):
    """(n, 4, 4) a level camera whose x axis is the horizontal ``x_axis`` (it looks across it)."""
    x = np.array([x_axis[0], x_axis[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.cross([0.0, 0.0, 1.0], x)            # forward, horizontal
    y = np.cross(z, x)                          # down
    M = np.eye(4)
    M[:3, :3] = np.stack([x, y, z], 1)
    return np.broadcast_to(M, (n, 4, 4)).copy()


def leaned(m, axes, deg):
    Rd = Rotation.from_rotvec(axes * np.radians(deg)).as_matrix()
    L = m.local_rotmats.copy()
    L[:, 0] = Rd @ L[:, 0]
    return Motion(L, m.transl.copy(), m.skeleton, m.fps, m.valid, {})


def stance_gap(m):
    z = m.joints[:, list(FOOT_JOINTS), 2]
    return np.percentile(z[:, 0], 10) - np.percentile(z[:, 1], 10)


def spine_error_deg(a, b):
    spine = lambda m: m.joints[:, JOINT_INDEX["neck"]] - m.joints[:, 0]  # noqa: E731
    u, w = spine(a), spine(b)
    cos = (u * w).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(w, axis=-1)
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


@pytest.mark.parametrize("view", ["side", "front"])
def test_lean_towards_the_camera_is_turned_back(walk, view):
    travel = walk.transl[-1, :2] - walk.transl[0, :2]
    x = travel if view == "side" else np.array([-travel[1], travel[0]])
    c2w = camera_along(x, len(walk))                 # seen from the side or from the front
    bad = leaned(walk, c2w[:, :3, 0], 12.0)          # BlazePose's lean towards the camera
    assert spine_error_deg(bad, walk) > 10
    fixed, rec = raw_motion.correct_lean(bad, c2w)
    assert rec["applied"] and abs(rec["angle_deg"] + 12.0) < 2.0
    assert abs(rec["balance_offset_before_m"]) > 0.1 and abs(rec["balance_offset_after_m"]) <= raw_motion.LEAN_TOLERANCE
    assert abs(rec["sensitivity_m_per_rad"]) > 0.5 and rec["standing_frames"] == len(walk)
    assert spine_error_deg(fixed, walk) < 2.0                      # upright again
    if view == "side":                                             # the sideways roll is gone too
        assert abs(rec["torso_roll_before_deg"]) > 10 and abs(rec["torso_roll_after_deg"]) < 3
    toes = lambda m: raw_motion.stance_heights(m, m.valid).mean()  # noqa: E731
    assert abs(toes(fixed) - toes(bad)) < 1e-6                     # and still on the same floor
    assert np.allclose(fixed.joints[:, 0], bad.joints[:, 0] + [0, 0, rec["shift_z_m"]], atol=1e-4)  # the pelvis stays
    # the mocap itself is barely turned
    _, own = raw_motion.correct_lean(walk, c2w)
    assert abs(own["angle_deg"]) < 3.0


def test_lean_is_left_alone_where_it_cannot_be_told(walk):
    travel = walk.transl[-1, :2] - walk.transl[0, :2]
    side = camera_along(travel, len(walk))
    # a lean beyond the searched range is not guessed at
    out, rec = raw_motion.correct_lean(leaned(walk, side[:, :3, 0], 40.0), side)
    assert not rec["applied"] and "over its feet" in rec["reason"]
    # nobody standing (lying down): no balance over the feet to read
    lying = leaned(walk, side[:, :3, 0], 90.0)
    out, rec = raw_motion.correct_lean(lying, side)
    assert not rec["applied"] and "stands" in rec["reason"] and out is lying
    # too few frames
    assert not raw_motion.correct_lean(walk.slice(0, 5), side[:5])[1]["applied"]


def stage_inputs(folder, world, c2w):
    """The raw_motion stage's three inputs for ``world`` seen by a static camera ``c2w`` (4, 4):
    the camera-frame motion, camera.json and video.json."""
    w2c = np.linalg.inv(c2w)
    L = world.local_rotmats.copy()
    L[:, 0] = w2c[:3, :3] @ L[:, 0]
    cam = Motion(L, world.transl @ w2c[:3, :3].T + w2c[:3, 3], world.skeleton, 30.0, meta={"frame": "camera"})
    save_motion(folder / "cam.npz", cam, frame="camera")
    (folder / "camera.json").write_text(json.dumps({"cam2world": c2w.tolist()}))
    (folder / "video.json").write_text(json.dumps({"fps": 30.0, "n_frames": len(cam), "width": 64, "height": 48,
                                                   "frame_times": (np.arange(len(cam)) / 30).tolist()}))
    return folder / "cam.npz", folder / "camera.json", folder / "video.json"


def test_run_corrects_the_lean_unless_asked_not_to(walk, tmp_path):
    travel = walk.transl[-1, :2] - walk.transl[0, :2]
    c2w = camera_along(travel, len(walk))
    bad = leaned(walk, c2w[:, :3, 0], 10.0)
    args = stage_inputs(tmp_path, bad, c2w[0])
    raw_motion.run(*args, tmp_path / "on.npz", tmp_path / "on.bvh", out_plot=tmp_path / "raw_world.png")
    raw_motion.run(*args, tmp_path / "off.npz", tmp_path / "off.bvh", {"lean_correction": False})
    assert (tmp_path / "raw_world.png").read_bytes()[:4] == b"\x89PNG"
    on, off = load_motion(tmp_path / "on.npz"), load_motion(tmp_path / "off.npz")
    assert on.meta["lean"]["applied"] and abs(on.meta["lean"]["angle_deg"] + 10.0) < 2.0
    assert "lean" not in off.meta and np.allclose(off.joints, bad.joints, atol=1e-5)
    assert spine_error_deg(on, walk) < 2.0 < spine_error_deg(off, walk)


# -------------------------------------------------------------------------- feet on the floor
def side_camera(walk, distance=4.0, height=1.4):
    """(T, 4, 4) a static camera ``distance`` m to the side of the walk's middle, ``height`` m up."""
    travel = walk.transl[-1, :2] - walk.transl[0, :2]
    c2w = camera_along(travel, len(walk))
    mid = walk.transl[len(walk) // 2]
    forward = c2w[0, :3, 2]
    c2w[:, :3, 3] = [mid[0] - distance * forward[0], mid[1] - distance * forward[1], height]
    return c2w


def slid(m, c2w, lam):
    """``m`` moved by ``lam`` (T,) m along each frame's camera ray through its lower toe."""
    toes = m.joints[:, list(FOOT_JOINTS)]
    toe = toes[np.arange(len(m)), np.argmin(toes[..., 2], axis=1)]
    ray = toe - c2w[:, :3, 3]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    return Motion(m.local_rotmats, m.transl + lam[:, None] * ray, m.skeleton, m.fps, m.valid, {})


def project(points, c2w):
    w2c = np.linalg.inv(c2w)
    x = np.einsum("tij,tj->ti", w2c[:, :3, :3], points) + w2c[:, :3, 3]
    return x[:, :2] / x[:, 2:]


def test_feet_on_floor_undoes_a_depth_error_along_the_rays(walk):
    c2w = side_camera(walk)
    t = np.arange(len(walk))
    lam = 0.4 * np.sin(2 * np.pi * t / 120.0)        # BlazePose's depth wandering 40 cm
    bad = slid(walk, c2w, lam)
    toe_z = lambda m: m.joints[:, list(FOOT_JOINTS), 2].min(1)  # noqa: E731
    assert np.abs(toe_z(bad) - toe_z(walk)).max() > 0.1        # 10+ cm in and out of the floor
    fixed, rec = raw_motion.put_feet_on_floor(bad, c2w)
    assert rec["applied"] and rec["support_fraction"] > 0.5
    err = np.linalg.norm(fixed.transl - walk.transl, axis=1)
    assert np.median(err) < 0.03 and np.linalg.norm(bad.transl - walk.transl, axis=1).mean() > 0.2
    assert np.median(np.abs(toe_z(fixed) - toe_z(walk))) < 0.01
    # each frame's supporting toe is where the image saw it, and the rotations are untouched
    toes = bad.joints[:, list(FOOT_JOINTS)]
    lower = np.argmin(toes[..., 2], axis=1)
    seen = project(toes[t, lower], c2w)
    kept = project(fixed.joints[:, list(FOOT_JOINTS)][t, lower], c2w)
    assert np.abs(kept - seen).max() < 1e-9 and np.array_equal(fixed.local_rotmats, bad.local_rotmats)
    # the mocap on its own floor barely moves
    own, _ = raw_motion.put_feet_on_floor(walk, c2w)
    assert np.median(np.linalg.norm(own.transl - walk.transl, axis=1)) < 0.02


def test_feet_on_floor_needs_a_ray_that_looks_down(walk):
    level = side_camera(walk, height=0.03)                       # the camera at the feet's height
    out, rec = raw_motion.put_feet_on_floor(slid(walk, level, np.full(len(walk), 0.3)), level)
    assert not rec["applied"] and "downward ray" in rec["reason"]


def test_run_puts_feet_on_floor_unless_asked_not_to(walk, tmp_path):
    c2w = side_camera(walk)
    bad = slid(walk, c2w, np.full(len(walk), 0.3))             # 30 cm too far along every ray
    args = stage_inputs(tmp_path, bad, c2w[0])
    raw_motion.run(*args, tmp_path / "on.npz", tmp_path / "on.bvh", {"lean_correction": False})
    raw_motion.run(*args, tmp_path / "off.npz", tmp_path / "off.bvh", {"lean_correction": False, "feet_on_floor": False})
    on, off = load_motion(tmp_path / "on.npz"), load_motion(tmp_path / "off.npz")
    assert on.meta["feet_on_floor"]["applied"] and "feet_on_floor" not in off.meta
    assert np.median(np.linalg.norm(on.transl - walk.transl, axis=1)) < 0.03
    assert np.allclose(off.transl, bad.transl, atol=1e-5)
