"""The camera-motion models of ``calibrate`` and their fallbacks, the upright world, step
contacts and the SfM checks: on rendered inputs (a textured panorama seen through a rotating
camera, flat frames) and on constructed geometry."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenemi.core.skeleton import JOINT_INDEX
from stages import calibrate, geometry as geo
from stages.calibrate import motion, sfm, stage, world
from test_calibrate import CAM_C, CAM_R, walking_person, write_frames

W, H, F = 320, 180, 260.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])


def _angle(R):
    return np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec(), axis=-1))


def panorama(seed=0):
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur((rng.random((900, 1600)) * 255).astype(np.uint8), (0, 0), 2.5)
    return cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX)


def rotating_clip(T=45, seed=0, pan_deg=12.0, shake_deg=1.5):
    """Frames of a camera that only rotates (a pan with handheld shake) in front of a textured
    scene at infinity, and the true rotations cam_t -> cam_0."""
    big = panorama(seed)
    Kb = np.array([[F, 0, 800], [0, F, 450], [0, 0, 1.0]])
    t = np.arange(T) / 30.0
    eul = np.stack([pan_deg * t / t[-1] + shake_deg * np.sin(2 * np.pi * 2.0 * t),
                    0.8 * shake_deg * np.sin(2 * np.pi * 3.1 * t + 1.0),
                    0.5 * shake_deg * np.sin(2 * np.pi * 1.7 * t)], 1)
    Q = Rotation.from_euler("yxz", eul, degrees=True).as_matrix()
    Q = np.transpose(Q[0]) @ Q                                  # relative to frame 0
    frames = [cv2.warpPerspective(big, Kb @ q @ np.linalg.inv(K), (W, H),
                                  flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR) for q in Q]
    return frames, Q


# ----------------------------------------------------------------------------------------
# The rotation tracker
# ----------------------------------------------------------------------------------------

def test_rotation_from_bearings_ignores_outliers():
    rng = np.random.default_rng(0)
    a = geo._unit(rng.normal(size=(200, 3)) * [1, 1, 0.2] + [0, 0, 1])
    R = Rotation.from_euler("xyz", [3, -7, 2], degrees=True).as_matrix()
    b = a @ R.T
    b[:60] = geo._unit(rng.normal(size=(60, 3)))               # 30% outliers
    Re, inl = motion.rotation_from_bearings(a, b, inlier_rad=1e-3)
    assert _angle(Re.T @ R) < 1e-6
    assert inl[60:].all() and inl[:60].mean() < 0.1


def test_track_rotations_follows_a_pan_with_shake():
    frames, Q = rotating_clip()
    Re, st = motion.track_rotations(frames, None, K)
    err = _angle(np.transpose(Re, (0, 2, 1)) @ Q)
    assert np.median(err) < 0.05 and err.max() < 0.2
    assert st["n_measured"] == len(frames) and st["median_residual_px"] < 0.5
    assert st["max_angle_deg"] == pytest.approx(_angle(Q).max(), abs=0.2)


def test_track_rotations_keeps_the_masked_person_out():
    frames, Q = rotating_clip(T=30, pan_deg=4.0)
    masks = []
    for i, f in enumerate(frames):  # a "person" walking across with its own texture
        x0 = 60 + 4 * i
        f[40:170, x0:x0 + 50] = np.random.default_rng(i).integers(0, 255, (130, 50), dtype=np.uint8)
        m = np.zeros((H, W), np.uint8)
        m[40:170, x0:x0 + 50] = 255
        masks.append(m)
    Re, _ = motion.track_rotations(frames, masks, K)
    assert np.median(_angle(np.transpose(Re, (0, 2, 1)) @ Q)) < 0.1


# ----------------------------------------------------------------------------------------
# The stage's fallbacks on rendered clips
# ----------------------------------------------------------------------------------------

def _rotating_stage_inputs(tmp_path, frames, Q, fps=30.0):
    """Frames, intrinsics and landmarks of a person walking before a camera that rotates by Q."""
    T = len(frames)
    vj = write_frames(tmp_path / "frames", [cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in frames], fps=fps)
    intr = tmp_path / "camera" / "intrinsics.json"
    calibrate.run_intrinsics(vj, intr, {"intrinsics": {"fx": F, "fy": F, "cx": K[0, 2], "cy": K[1, 2]}})
    J, heels, toes, t = walking_person(T=T, fps=fps)
    R_t = np.transpose(Q, (0, 2, 1)) @ CAM_R                   # world -> camera t
    cam = lambda X: np.einsum("tij,tkj->tki", R_t, X - CAM_C)  # noqa: E731
    lm = tmp_path / "hmr" / "landmarks.npz"
    lm.parent.mkdir(parents=True)
    np.savez(lm, joints_cam=cam(J), valid=np.ones(T, bool), heels_cam=cam(heels), toes_cam=cam(toes),
             frame_times=t)
    return vj, intr, lm, R_t


def test_pure_rotation_clip_completes_with_the_rotation_model(tmp_path):
    pytest.importorskip("pycolmap")
    frames, Q = rotating_clip()
    vj, intr, lm, R_t = _rotating_stage_inputs(tmp_path, frames, Q)
    out = tmp_path / "camera" / "camera.json"
    png = tmp_path / "camera" / "camera_motion.png"
    rec = calibrate.run(vj, None, lm, intr, out, tmp_path / "camera" / "floor_fit.png", {}, motion_png=png)
    assert rec["method"]["motion"] == "rotation" and rec["static"] is False
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] > 1000 and img.std() > 5
    assert "structure from motion not used" in rec["camera_motion"]["reason"]
    assert rec["camera_motion"]["rotation"]["parallax"] is False
    M = np.asarray(json.loads(out.read_text())["cam2world"])
    assert M.shape == (len(frames), 4, 4)
    # every frame's rotation relative to frame 0 within a fraction of a degree of the truth
    rel_est = np.einsum("ij,tjk->tik", M[0, :3, :3].T, M[:, :3, :3])      # cam_t -> cam_0
    assert np.median(_angle(np.transpose(rel_est, (0, 2, 1)) @ Q)) < 0.1
    np.testing.assert_allclose(M[:, :3, 3], np.broadcast_to(M[0, :3, 3], (len(M), 3)), atol=1e-9)  # no translation
    assert rec["camera_height"] == pytest.approx(1.5, abs=0.05)
    assert rec["checks"]["head_above_toes_frac"] == 1.0


def test_textureless_moving_clip_falls_back_to_static_and_says_why(tmp_path):
    T = 12
    frames = [np.full((H, W), 120, np.uint8) for _ in range(T)]
    vj, intr, lm, _ = _rotating_stage_inputs(tmp_path, frames, np.repeat(np.eye(3)[None], T, 0))
    rec = calibrate.run(vj, None, lm, intr, tmp_path / "c.json", tmp_path / "c.png", {"static_camera": False})
    assert rec["method"]["motion"] == "static"
    assert "structure from motion failed" in rec["camera_motion"]["reason"]
    assert rec["camera_motion"]["rotation"]["n_measured"] == 1       # only frame 0
    assert rec["camera_height"] == pytest.approx(1.5, abs=0.05)


# ----------------------------------------------------------------------------------------
# Contacts, upright floor, the body's own speed
# ----------------------------------------------------------------------------------------

def _running_feet(T=90, fps=30.0, speed=3.5, period=0.7, flight=0.3):
    """(T, 2, 3) soles of a runner (z up): each foot in stance 35% of its cycle, then lifted."""
    t = np.arange(T) / fps
    P = np.zeros((T, 2, 3))
    stance = np.zeros((T, 2), bool)
    for s in range(2):
        ph = (t / period + 0.5 * s) % 1.0
        on = ph < (1 - flight) / 2
        stance[:, s] = on
        P[:, s, 0] = speed * t
        P[:, s, 2] = np.where(on, 0.0, 0.25 * np.sin(np.pi * (ph - (1 - flight) / 2) / (1 - (1 - flight) / 2)))
    return P, stance


def test_step_contacts_are_the_stance_phases_of_a_runner():
    P, stance = _running_feet()
    out = world.step_contacts(P, np.ones(len(P), bool), [[0], [1]], np.zeros(2), np.array([0, 0, 1.0]), 30.0)
    got = np.zeros_like(stance)
    got[out["frames"], out["feet"]] = True
    assert (got & stance).sum() / stance.sum() > 0.8            # most stance frames
    assert (got & ~stance).sum() / got.sum() < 0.15              # few swing frames (touch-down)
    assert np.abs(out["points"][:, 2]).max() < world.STEP_BAND_M + 1e-9


def test_choose_contacts_uses_steps_when_no_foot_stands_still():
    P, _ = _running_feet()
    c, how = world.choose_contacts(P, np.ones(len(P), bool), 30.0, [[0], [1]], np.zeros(2), np.array([0, 0, 1.0]))
    assert how == "step_minima" and len(c["points"]) > 20


def test_upright_floor_rejects_a_tilted_fit_and_turns_to_the_head():
    rng = np.random.default_rng(1)
    up = np.array([0.0, -1.0, 0.0])                               # camera frame: up is -y
    tilt = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ up
    a = np.cross(tilt, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(tilt, a)
    X = rng.uniform(-2, 2, (200, 2)) @ np.stack([a, b]) + np.array([0, 1.4, 4.0])  # a 30 deg slope
    floor, dec = world.upright_floor(X, up, None)
    assert dec["rejected"] and "30.0 deg" in dec["reason"]
    assert geo.angle_deg(floor["normal"], up) < 1e-9 and floor["normal_from"] == "body"
    # a level floor is kept, and its normal points to the head's side whatever the fit's sign
    Xl = rng.uniform(-2, 2, (200, 2)) @ np.array([[1.0, 0, 0], [0, 0, 1.0]]) + np.array([0, 1.4, 4.0])
    floor, dec = world.upright_floor(Xl, up, -up)                 # a vanishing direction has no sign
    assert not dec["rejected"] and dec["reference"] == "vertical_vp"
    assert floor["normal"] @ up > 0.999 and floor["d"] == pytest.approx(1.4, abs=1e-6)


def test_upright_floor_rejects_a_fit_that_disagrees_with_the_vanishing_direction():
    rng = np.random.default_rng(2)
    up = np.array([0.0, -1.0, 0.0])
    vp = Rotation.from_euler("z", 10, degrees=True).as_matrix() @ up      # body and VP: 10 deg apart
    tilt = Rotation.from_euler("z", -12, degrees=True).as_matrix() @ up   # the fit: 22 deg from the VP
    a = geo._unit(np.cross(tilt, [0, 0, 1.0]))
    b = np.cross(tilt, a)
    X = rng.uniform(-2, 2, (200, 2)) @ np.stack([a, b]) + np.array([0, 1.4, 4.0])
    floor, dec = world.upright_floor(X, up, vp)
    assert dec["rejected"] and dec["reference"] == "vertical_vp"
    assert geo.angle_deg(floor["normal"], vp) < 1e-9


def test_body_speed_is_the_walking_speed_whatever_the_camera_translation():
    J, *_ = walking_person(T=90)
    up = np.array([0, 0, 1.0])
    v = world.body_speed(J, np.ones(len(J), bool), up, 30.0)
    # the same joints seen from a camera travelling at 3 m/s: the legs' speed does not change
    Jc = J + np.array([3.0, 0, 0]) * (np.arange(len(J)) / 30.0)[:, None, None]
    vc = world.body_speed(Jc, np.ones(len(J), bool), up, 30.0)
    assert v["median_mps"] == pytest.approx(1.0, rel=0.25)
    assert vc["median_mps"] == pytest.approx(v["median_mps"], rel=1e-9)


def test_world_checks_count_head_above_toes():
    J, *_ = walking_person(T=20)
    c = world.world_checks(J, np.ones(20, bool), 1.5)
    assert c["head_above_toes_frac"] == 1.0 and c["head_height_p95_m"] > 1.3
    Jf = J.copy()
    Jf[:, :, 2] *= -1                                              # upside down
    assert world.world_checks(Jf, np.ones(20, bool), 1.5)["head_above_toes_frac"] == 0.0


# ----------------------------------------------------------------------------------------
# SfM checks
# ----------------------------------------------------------------------------------------

def _travelling(T=60, fps=30.0, follow=True):
    """A walker (1 m/s) and a camera that travels with them (a tracking shot) or stands still:
    camera -> world poses and the camera-frame joints."""
    J, *_ = walking_person(T=T, fps=fps)
    M = np.repeat(np.eye(4)[None], T, 0)
    M[:, :3, :3] = CAM_R.T                                        # camera -> world rotation
    pel = J[:, JOINT_INDEX["pelvis"]]
    M[:, :3, 3] = CAM_C + (pel - pel[0] if follow else 0.0)
    Jc = np.einsum("tji,tkj->tki", M[:, :3, :3], J - M[:, None, :3, 3])
    return M, Jc


def test_check_sfm_path_accepts_a_consistent_path_and_rejects_a_jump():
    M, Jc = _travelling(follow=False)
    info = stage.check_sfm_path(M, Jc, np.ones(len(M), bool), 30.0)
    assert info["person_world_speed_mps"] == pytest.approx(info["legs_speed_median_mps"], rel=0.5)
    Mj = M.copy()
    Mj[30:, 0, 3] += 0.8                                          # a 0.8 m jump in one frame
    # the person seen from the jumping camera stays put in the camera: same Jc
    with pytest.raises(sfm.SfmRejected, match="jumps"):
        stage.check_sfm_path(Mj, Jc, np.ones(len(M), bool), 30.0)


def test_check_sfm_path_rejects_a_scale_that_disagrees_with_the_legs():
    M, Jc = _travelling(follow=True)
    # the same camera path at a tenth of its scale: the walker crawls at ~0.1 m/s in the world
    # while the legs say ~1 m/s
    Ms = M.copy()
    Ms[:, :3, 3] = CAM_C + (M[:, :3, 3] - CAM_C) * 0.1
    assert stage.check_sfm_path(M, Jc, np.ones(len(M), bool), 30.0)["speed_ratio"] == pytest.approx(1.0, abs=0.3)
    with pytest.raises(sfm.SfmRejected, match="legs say"):
        stage.check_sfm_path(Ms, Jc, np.ones(len(M), bool), 30.0)


def test_sfm_floor_scale_rejects_estimates_that_spread():
    T = 30
    rng = np.random.default_rng(0)
    R = np.repeat(CAM_R[None], T, 0)
    C = np.tile([0.0, 0.0, 3.0], (T, 1))                          # 3 SfM units above the floor
    rec = {"R": R, "C": C}
    plane = {"normal": np.array([0, 0, 1.0]), "d": 0.0, "n_inliers": 100, "angle_to_body_deg": 0.0}
    sole_w = np.stack([rng.uniform(-1, 1, T), rng.uniform(2, 4, T), np.zeros(T)], 1)
    foot = np.einsum("ij,tj->ti", CAM_R, sole_w - C / 2)[:, None, :]   # metric: camera 1.5 m up
    s, info = sfm.sfm_floor_scale(rec, foot, np.zeros(1), np.ones(T, bool), plane)
    assert s == pytest.approx(0.5, rel=1e-6) and info["spread"] == pytest.approx(1.0)
    bad = foot * rng.uniform(0.2, 5.0, (T, 1, 1))
    with pytest.raises(sfm.SfmRejected, match="spread"):
        sfm.sfm_floor_scale(rec, bad, np.zeros(1), np.ones(T, bool), plane)


def test_camera_json_is_repeatable(tmp_path):
    pytest.importorskip("pycolmap")
    frames, Q = rotating_clip(T=20)
    recs = []
    for k in range(2):
        vj, intr, lm, _ = _rotating_stage_inputs(tmp_path / str(k), frames, Q)
        out = tmp_path / str(k) / "camera" / "camera.json"
        calibrate.run(vj, None, lm, intr, out, tmp_path / str(k) / "f.png", {"static_camera": False})
        recs.append(json.loads(out.read_text()))
    assert recs[0]["cam2world"] == recs[1]["cam2world"]
    assert recs[0]["camera_motion"]["model"] == recs[1]["camera_motion"]["model"]



# ----------------------------------------------------------------------------------------
# A rendered tracking shot: SfM at the person's metric scale, an upright world
# ----------------------------------------------------------------------------------------

def _tracking_shot_inputs(tmp_path):
    """A rendered tracking shot (320x180, 60 frames of a brisk walk, the camera 4 m to the side,
    1.4 m high) with its stage inputs; the landmarks are the true joints plus 1 cm of noise."""
    from pathlib import Path

    from scenemi.data import render
    from scenemi.core.retarget import import_motion

    w, h, T = 320, 180, 60
    m = import_motion(str(Path(__file__).parent / "fixtures" / "mocap" / "bandai_walk_angry_143.bvh")).slice(0, T)
    d = m.joints[-1, 0, :2] - m.joints[0, 0, :2]
    m = render.place_motion(m, -float(np.degrees(np.arctan2(d[1], d[0]))))       # walking along +x
    m = render.place_motion(m, 0.0, (-float(m.joints[0, 0, 0]), -float(m.joints[:, 0, 1].mean())))
    c2w = render.tracking_path(m.joints[:, 0], side_m=4.0, height_m=1.4, target_height_m=0.9)
    K = render.intrinsics(w, h, 60.0)
    frames = render.render_clip(m, c2w, K, w, h, ss=1, room=render.Room(wall_y=3.0, texture="checker+noise"))
    vj = write_frames(tmp_path / "frames", [f[:, :, ::-1].copy() for f in frames])
    intr = tmp_path / "camera" / "intrinsics.json"
    calibrate.run_intrinsics(vj, intr, {"intrinsics": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}})
    w2c = np.linalg.inv(c2w)
    Jc = np.einsum("tij,tkj->tki", w2c[:, :3, :3], m.joints) + w2c[:, None, :3, 3]
    Jc += np.random.default_rng(0).normal(0, 0.01, Jc.shape)                      # pose noise, 1 cm
    masks = tmp_path / "segment" / "person"
    masks.mkdir(parents=True)
    for i in range(T):  # the person's box, from the projected joints
        uv = Jc[i] @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        x0, y0 = np.floor(uv.min(0) - 15).astype(int)
        x1, y1 = np.ceil(uv.max(0) + 15).astype(int)
        mk = np.zeros((h, w), np.uint8)
        mk[max(y0, 0):y1, max(x0, 0):x1] = 255
        cv2.imwrite(str(masks / f"{i:06d}.png"), mk)
    lm = tmp_path / "hmr" / "landmarks.npz"
    lm.parent.mkdir(parents=True)
    np.savez(lm, joints_cam=Jc, valid=np.ones(T, bool), frame_times=np.arange(T) / 30.0)
    return vj, intr, lm, c2w


def test_rendered_tracking_shot_gets_sfm_at_the_metric_scale(tmp_path):
    pytest.importorskip("pycolmap")
    vj, intr, lm, c2w = _tracking_shot_inputs(tmp_path)
    rec = calibrate.run(vj, tmp_path / "segment", lm, intr, tmp_path / "camera" / "camera.json",
                        tmp_path / "camera" / "floor_fit.png", {})
    assert rec["method"]["motion"] == "sfm", rec["camera_motion"]["reason"]
    assert rec["camera_motion"]["rotation"]["parallax"] is True        # the tracker sees the travel
    assert rec["gravity"]["upright"]["reference"] == "sfm_floor"
    assert rec["camera_height"] == pytest.approx(1.4, abs=0.1)
    M = np.asarray(rec["cam2world"])
    travel = np.linalg.norm(np.diff(M[:, :3, 3], axis=0), axis=1).sum()
    true_travel = np.linalg.norm(np.diff(c2w[:, :3, 3], axis=0), axis=1).sum()
    assert travel == pytest.approx(true_travel, rel=0.1)                          # metric scale
    assert rec["checks"]["head_above_toes_frac"] == 1.0
    assert rec["camera_motion"]["checks"]["speed_ratio"] == pytest.approx(1.0, abs=0.3)
    # the SfM cloud beside camera.json, in the world: much of it on the checkerboard floor (z = 0),
    # nothing much under it
    assert rec["sfm_points"] == "sfm_points.npz"
    with np.load(tmp_path / "camera" / "sfm_points.npz") as z:
        P = z["points"]
    assert len(P) > 100 and np.isfinite(P).all()
    assert np.mean(np.abs(P[:, 2]) < 0.05) > 0.2 and np.mean(P[:, 2] < -0.1) < 0.05


def test_body_speed_of_a_runner_leaves_out_the_flight_phases():
    T, speed = 90, 3.5
    P, stance = _running_feet(T=T, speed=speed)
    t = np.arange(T) / 30.0
    J = np.zeros((T, 22, 3))
    J[:, JOINT_INDEX["pelvis"]] = np.stack([speed * t, np.zeros(T), np.full(T, 0.95)], 1)
    for s, name in enumerate(("l_ankle", "r_ankle")):
        # a standing foot stays where it landed; a lifted one swings ahead of the pelvis
        foot = P[:, s].copy()
        for i in range(1, T):
            if stance[i, s] and stance[i - 1, s]:
                foot[i, 0] = foot[i - 1, 0]
        J[:, JOINT_INDEX[name]] = foot + [0, 0.1 * (1 - 2 * s), 0.075]
    v = world.body_speed(J, np.ones(T, bool), np.array([0, 0, 1.0]), 30.0)
    assert v["median_mps"] == pytest.approx(speed, rel=0.1)


def test_track_rotations_drift_over_a_long_pan_with_many_keyframes():
    frames, Q = rotating_clip(T=120, pan_deg=60.0, shake_deg=0.5)   # 60 deg: the view is renewed
    Re, st = motion.track_rotations(frames, None, K)
    err = _angle(np.transpose(Re, (0, 2, 1)) @ Q)
    assert len(st["keyframes"]) >= 2                                 # chained across a keyframe change
    assert err[-1] < 0.3 and np.median(err) < 0.2


def test_travelling_camera_without_sfm_falls_back_to_rotation_and_warns_of_parallax(tmp_path, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    vj, intr, lm, _ = _tracking_shot_inputs(tmp_path)
    rec = calibrate.run(vj, tmp_path / "segment", lm, intr, tmp_path / "c.json", tmp_path / "c.png", {})
    assert rec["method"]["motion"] == "rotation"
    assert rec["camera_motion"]["rotation"]["parallax"] is True and "parallax" in rec["camera_motion"]["reason"]


def test_sfm_without_a_floor_in_the_cloud_takes_the_scale_from_the_depth_at_the_feet(tmp_path, monkeypatch):
    pytest.importorskip("pycolmap")

    def no_floor(*a, **k):
        raise sfm.SfmRejected("no plane level with the body's vertical")

    monkeypatch.setattr(stage, "sfm_floor_plane", no_floor)
    vj, intr, lm, c2w = _tracking_shot_inputs(tmp_path)
    rec = calibrate.run(vj, tmp_path / "segment", lm, intr, tmp_path / "c.json", tmp_path / "c.png", {})
    assert rec["method"]["motion"] == "sfm", rec["camera_motion"]["reason"]
    assert rec["camera_motion"]["sfm"]["method"] == "depth_near_feet"
    assert rec["gravity"]["upright"]["reference"] != "sfm_floor"
    M = np.asarray(rec["cam2world"])
    travel = np.linalg.norm(np.diff(M[:, :3, 3], axis=0), axis=1).sum()
    # the secondary scale is coarser (+18% here) than the floor's, still far better than no travel
    assert travel == pytest.approx(np.linalg.norm(np.diff(c2w[:, :3, 3], axis=0), axis=1).sum(), rel=0.25)
