"""stages.hmr and stages.blazepose: BlazePose -> SMPL-22 joints, PnP, the motion, invalid frames,
no-person videos, the crop for several people.

Person videos are the astronaut portrait (tests/fixtures/images/astronaut.jpg, NASA, public
domain; an upper body) repeated as a short static clip.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from scenemi.errors import InputError
from scenemi.core.motion import REQUIRED_KEYS, load_motion
from scenemi.core.skeleton import JOINT_INDEX, NUM_JOINTS, PARENTS
from stages import blazepose as bp
from helpers import astronaut, make_clip
from stages import geometry, hmr

N_FRAMES = 10
# the astronaut's nose and shoulders in the 512x512 portrait (px), as BlazePose sees them
NOSE = (222, 134)
L_SHOULDER, R_SHOULDER = (305, 254), (110, 240)  # her left shoulder is on the image's right






def write_intrinsics(path: Path, width: int, height: int, fov_deg: float = 60.0) -> tuple[Path, np.ndarray]:
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    path.write_text(json.dumps({"K": K.tolist(), "width": width, "height": height}))
    return path, K


def outputs(root: Path) -> tuple[Path, Path, Path]:
    return root / "hmr" / "landmarks.npz", root / "hmr" / "motion_cam.npz", root / "hmr" / "overlay.mp4"


def run_hmr(root: Path, vj: Path, intr: Path, segment_json=None, cfg=None):
    return hmr.run(vj, intr, segment_json, *outputs(root), cfg or {})


@pytest.fixture(scope="module")
def astro_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("hmr")
    vj = make_clip(root, [astronaut()] * N_FRAMES)
    intr, K = write_intrinsics(root / "intrinsics.json", 512, 512)
    meta = run_hmr(root, vj, intr)
    return root, meta, K


# ----------------------------------------------------------------------------------------
# The mapping and PnP (no MediaPipe)
# ----------------------------------------------------------------------------------------

def synthetic_landmarks() -> np.ndarray:
    """33 BlazePose world landmarks of a person standing, facing the camera (OpenCV axes: x right,
    y down; the person looks towards -z), so the person's left is at +x. Metres, hip-centred."""
    L = np.zeros((33, 3))

    def put(name, x, y, z=0.0, mirror=True):
        L[bp.LM[name]] = (x, y, z)
        if mirror and name.startswith("left_"):
            L[bp.LM["right_" + name[5:]]] = (-x, y, z)

    put("nose", 0.0, -0.62, -0.10, mirror=False)
    for name, x, y, z in [("left_eye_inner", 0.015, -0.66, -0.08), ("left_eye", 0.03, -0.66, -0.08),
                          ("left_eye_outer", 0.045, -0.66, -0.08), ("left_ear", 0.075, -0.64, 0.0),
                          ("left_shoulder", 0.17, -0.50, 0.0), ("left_elbow", 0.20, -0.22, 0.0),
                          ("left_wrist", 0.21, 0.02, -0.02), ("left_pinky", 0.21, 0.10, -0.02),
                          ("left_index", 0.20, 0.11, -0.03), ("left_thumb", 0.19, 0.08, -0.04),
                          ("left_hip", 0.11, 0.0, 0.0), ("left_knee", 0.10, 0.42, -0.01),
                          ("left_ankle", 0.09, 0.82, 0.03), ("left_heel", 0.09, 0.87, 0.07),
                          ("left_foot_index", 0.10, 0.89, -0.12)]:
        put(name, x, y, z)
    L[bp.LM["mouth_left"]] = (0.025, -0.57, -0.09)
    L[bp.LM["mouth_right"]] = (-0.025, -0.57, -0.09)
    return L


def test_mapping_rows_are_affine_and_left_stays_left():
    assert bp.MAPPING.shape == (NUM_JOINTS, 33)
    np.testing.assert_allclose(bp.MAPPING.sum(1), 1.0)
    L = synthetic_landmarks()
    J = bp.to_smpl22(L)
    for name in ("hip", "knee", "ankle", "foot", "collar", "shoulder", "elbow", "wrist"):
        assert J[JOINT_INDEX[f"l_{name}"], 0] > 0.02, name  # the person's left stays at +x
        assert J[JOINT_INDEX[f"r_{name}"], 0] < -0.02, name
        np.testing.assert_allclose(J[JOINT_INDEX[f"l_{name}"]] * [-1, 1, 1], J[JOINT_INDEX[f"r_{name}"]], atol=1e-12)
    # the same map in 2D and 3D: mapping commutes with a rigid move (affine rows)
    R = cv2.Rodrigues(np.array([0.2, -0.4, 0.1]))[0]
    t = np.array([0.3, -0.2, 3.0])
    np.testing.assert_allclose(bp.to_smpl22(L @ R.T + t), J @ R.T + t, atol=1e-12)


def test_mapping_hierarchy_is_plausible():
    J = bp.to_smpl22(synthetic_landmarks())
    y = J[:, 1]  # y down
    order = ["pelvis", "spine1", "spine2", "spine3", "neck", "head"]
    assert all(y[JOINT_INDEX[a]] > y[JOINT_INDEX[b]] for a, b in zip(order, order[1:]))  # rising up the spine
    assert y[JOINT_INDEX["pelvis"]] < y[JOINT_INDEX["l_hip"]]  # the pelvis joint is above the hip joints
    hip_w = np.linalg.norm(J[JOINT_INDEX["l_hip"]] - J[JOINT_INDEX["r_hip"]])
    assert 0.10 < hip_w < 0.18  # pulled in from BlazePose's 0.22 m
    lengths = np.linalg.norm(J[1:] - J[list(PARENTS[1:])], axis=1)
    assert (lengths > 0.03).all() and (lengths < 0.6).all()
    thigh = np.linalg.norm(J[JOINT_INDEX["l_knee"]] - J[JOINT_INDEX["l_hip"]])
    shin = np.linalg.norm(J[JOINT_INDEX["l_ankle"]] - J[JOINT_INDEX["l_knee"]])
    assert 0.3 < thigh < 0.5 and 0.3 < shin < 0.5
    # foot (toe base) in front of the ankle (towards the camera, -z), closer to the toe tip than the heel
    L = synthetic_landmarks()
    foot, heel, toe = J[JOINT_INDEX["l_foot"]], L[bp.LM["left_heel"]], L[bp.LM["left_foot_index"]]
    assert np.linalg.norm(foot - toe) < np.linalg.norm(foot - heel)
    assert foot[2] < J[JOINT_INDEX["l_ankle"], 2]
    vis = bp.joint_visibility(np.linspace(0, 1, 33))
    assert vis.shape == (22,) and vis[JOINT_INDEX["l_wrist"]] == pytest.approx(15 / 32)


def test_pnp_recovers_a_known_pose(rng):
    X = synthetic_landmarks()
    K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
    R_true = cv2.Rodrigues(np.array([0.05, 0.3, -0.04]))[0]
    t_true = np.array([0.35, -0.12, 3.6])
    x = bp.project(X @ R_true.T + t_true, K)
    vis = np.full(33, 0.95)
    # noise on the good points, two gross outliers that BlazePose marks as not visible
    x_obs = x + rng.normal(0, 0.5, x.shape)
    x_obs[[27, 31]] += [[80, -60], [-120, 40]]
    vis[[27, 31]] = 0.1
    R, t, err, used = bp.solve_pnp(X, x_obs, K, vis)
    assert not used[27] and not used[31]
    assert np.linalg.norm(t - t_true) < 0.01
    assert np.abs(cv2.Rodrigues(R.T @ R_true)[0]).max() < np.deg2rad(1.0)
    assert err < 1.5
    # from the previous frame's pose, exact data: exact answer
    guess = (R_true @ cv2.Rodrigues(np.array([0.02, 0, 0]))[0], t_true + 0.05)
    R2, t2, err2, _ = bp.solve_pnp(X, x, K, np.ones(33), init=guess)
    np.testing.assert_allclose(t2, t_true, atol=1e-4)
    assert err2 < 1e-3


def test_intrinsics_scaled_to_the_frames(tmp_path):
    p, K = write_intrinsics(tmp_path / "i.json", 1024, 1024)
    K2 = hmr.read_intrinsics(p, 512, 512)
    # focal lengths halve; pixel centres are kept (c' = (c + 0.5) s - 0.5), as the intrinsics stage does
    np.testing.assert_allclose(K2[[0, 1], [0, 1]], 0.5 * K[[0, 1], [0, 1]])
    np.testing.assert_allclose(K2[:2, 2], (K[:2, 2] + 0.5) * 0.5 - 0.5)
    np.testing.assert_allclose(K2, geometry.scale_intrinsics(K, (1024, 1024), (512, 512)))
    (tmp_path / "bad.json").write_text(json.dumps({"K": [[1, 0], [0, 1]]}))
    with pytest.raises(InputError, match="3x3"):
        hmr.read_intrinsics(tmp_path / "bad.json", 512, 512)


def test_missing_model_complexity_says_which_file_and_where(tmp_path, monkeypatch):
    monkeypatch.setattr(hmr, "model_path", lambda c: tmp_path / hmr.MODEL_FILES[c])
    with pytest.raises(InputError) as e:
        hmr.check_model(2)
    msg = str(e.value)
    assert "pose_landmark_heavy.tflite" in msg and "@mediapipe/pose" in msg and "pose_model_complexity" in msg
    monkeypatch.undo()
    assert hmr.check_model(1).is_file()  # the full model ships in the wheel


# ----------------------------------------------------------------------------------------
# The stage on the astronaut clip
# ----------------------------------------------------------------------------------------

def test_landmarks_in_every_frame(astro_run):
    root, meta, K = astro_run
    lm_path, _, _ = outputs(root)
    with np.load(lm_path) as z:
        d = {k: z[k] for k in z.files}
    T = N_FRAMES
    shapes = {"image_xy": (T, 33, 2), "visibility": (T, 33), "presence": (T, 33), "world_landmarks": (T, 33, 3),
              "joints_cam": (T, 22, 3), "joints_fit_cam": (T, 22, 3), "joints_2d": (T, 22, 2),
              "heels_cam": (T, 2, 3), "toes_cam": (T, 2, 3), "reproj_err_px": (T,), "valid": (T,),
              "frame_times": (T,)}
    for k, s in shapes.items():
        assert d[k].shape == s, k
    assert d["valid"].all() and meta["n_valid"] == T
    for k in ("image_xy", "world_landmarks", "joints_cam", "joints_fit_cam", "joints_2d"):
        assert np.isfinite(d[k]).all(), k
    # the upper body is found where it is, left on the image's right (she faces the camera)
    xy = d["image_xy"]
    assert np.linalg.norm(xy[:, bp.LM["nose"]] - NOSE, axis=-1).max() < 25
    assert np.linalg.norm(xy[:, bp.LM["left_shoulder"]] - L_SHOULDER, axis=-1).max() < 35
    assert np.linalg.norm(xy[:, bp.LM["right_shoulder"]] - R_SHOULDER, axis=-1).max() < 35
    assert (d["visibility"][:, [0, 11, 12]] > 0.8).all()
    # camera frame: in front of the camera; joints project back near the mapped image joints
    assert (d["joints_cam"][..., 2] > 0.2).all()
    head = d["joints_2d"][:, JOINT_INDEX["head"]]
    proj = bp.project(d["joints_cam"][:, JOINT_INDEX["head"]], K)
    assert np.linalg.norm(proj - head, axis=-1).max() < 30
    assert np.nanmedian(d["reproj_err_px"]) < 25
    m = json.loads(str(d["meta"]))
    assert m["frame"] == "camera" and m["n_valid"] == T and np.allclose(m["K"], K)
    assert m["model"]["file"] == "pose_landmark_full.tflite"


def test_motion_file_has_every_key_in_the_camera_frame(astro_run):
    root, meta, _ = astro_run
    _, motion_path, overlay = outputs(root)
    with np.load(motion_path) as z:
        keys = set(z.files)
        assert set(REQUIRED_KEYS) | {"offsets"} <= keys
        assert z["joints"].shape == (N_FRAMES, 22, 3) and np.isfinite(z["joints"]).all()
        assert z["body_pose"].shape == (N_FRAMES, 21, 3) and z["valid"].all()
        assert json.loads(str(z["meta"]))["frame"] == "camera"
        assert float(z["fps"]) == 30
    motion = load_motion(motion_path)
    assert len(motion) == N_FRAMES and motion.meta["frame"] == "camera"
    assert 1.0 < motion.skeleton.height() < 2.2 and meta["body_height_m"] == pytest.approx(motion.skeleton.height())
    # the overlay video has every frame
    cap = cv2.VideoCapture(str(overlay))
    count = 0
    while cap.read()[0]:
        count += 1
    cap.release()
    assert count == N_FRAMES


def test_known_stature_scales_the_body_and_its_distance_not_its_image(astro_run, tmp_path):
    """subject_height_m: the body gets that stature and its distance grows with it, while every
    projection stays where it was (PnP is exact under a common scale)."""
    root, meta, K = astro_run
    est = meta["body_height_m"]
    target = round(est * 1.1, 3)
    meta2 = run_hmr(tmp_path, root / "frames" / "video.json", root / "intrinsics.json",
                    cfg={"subject_height_m": target})
    assert meta2["body_height_m"] == pytest.approx(target, abs=1e-6)
    assert meta2["body_height_estimated_m"] == pytest.approx(est, abs=1e-6)
    s = meta2["stature_scale"]
    assert 1.1 < s < 1.15 and meta["stature_scale"] == 1.0  # the sole and head-top margins do not scale
    a, b = (dict(np.load(outputs(r)[0])) for r in (root, tmp_path))
    for k in ("joints_cam", "joints_fit_cam", "heels_cam", "toes_cam", "cam_t", "world_landmarks"):
        np.testing.assert_allclose(b[k], a[k] * s, rtol=1e-4, atol=1e-5, err_msg=k)
    np.testing.assert_allclose(bp.project(b["joints_fit_cam"], K), bp.project(a["joints_fit_cam"], K), atol=0.05)
    assert load_motion(outputs(tmp_path)[1]).skeleton.height() == pytest.approx(target, abs=1e-6)


def test_a_per_video_stature_mapping_must_be_resolved_first(astro_run, tmp_path):
    root, _, _ = astro_run
    with pytest.raises(InputError, match="subject_height_m.*pipeline.config.subject_height"):
        run_hmr(tmp_path, root / "frames" / "video.json", root / "intrinsics.json",
                cfg={"subject_height_m": {"clip": 1.7}})
    assert not outputs(tmp_path)[0].exists()


def test_blank_frames_are_invalid_not_invented(tmp_path):
    blank = np.full((512, 512, 3), 128, np.uint8)
    images = [astronaut()] * 4 + [blank] * 3 + [astronaut()] * 4
    vj = make_clip(tmp_path, images)
    intr, _ = write_intrinsics(tmp_path / "intrinsics.json", 512, 512)
    meta = run_hmr(tmp_path, vj, intr)
    lm_path, motion_path, _ = outputs(tmp_path)
    with np.load(lm_path) as z:
        valid = z["valid"]
        expected = np.array([True] * 4 + [False] * 3 + [True] * 4)
        np.testing.assert_array_equal(valid, expected)
        for k in ("image_xy", "world_landmarks", "joints_cam", "joints_fit_cam", "joints_2d", "heels_cam"):
            assert np.isnan(z[k][~valid]).all(), k
            assert np.isfinite(z[k][valid]).all(), k
        assert np.isnan(z["reproj_err_px"][~valid]).all()
    assert meta["n_valid"] == 8 and meta["invalid"]["no_detection"] == 3
    with np.load(motion_path) as z:
        np.testing.assert_array_equal(z["valid"], expected)
        for k in ("transl", "global_orient", "body_pose", "joints"):
            assert np.isfinite(z[k]).all(), k  # invalid frames hold a copy, flagged invalid


def test_video_without_a_person_fails_and_writes_nothing(tmp_path):
    y, x = np.mgrid[0:256, 0:320]
    texture = np.stack([x * 255 // 319, y * 255 // 255, ((x // 32 + y // 32) % 2) * 200 + 20], -1).astype(np.uint8)
    vj = make_clip(tmp_path, [texture] * 6)
    intr, _ = write_intrinsics(tmp_path / "intrinsics.json", 320, 256)
    with pytest.raises(InputError, match="no person found in any of the 6 frames"):
        run_hmr(tmp_path, vj, intr)
    assert not (tmp_path / "hmr").exists() or not any((tmp_path / "hmr").iterdir())


def test_several_people_crop_to_the_main_track(tmp_path):
    """Two people: the big astronaut (right) is the main track; a small copy stands on the left.
    BlazePose runs on the crop, and its landmarks come back in full-image pixels."""
    big = astronaut()
    canvas = np.full((512, 900, 3), 235, np.uint8)
    canvas[:, 388:900] = big
    canvas[256:512, 40:296] = cv2.resize(big, (256, 256), interpolation=cv2.INTER_AREA)
    vj = make_clip(tmp_path, [canvas] * 6)
    intr, _ = write_intrinsics(tmp_path / "intrinsics.json", 900, 512)
    seg = {"n_frames": 6, "n_people": 2, "main_track": 0,
           "main_bbox": [[400, 10, 900, 512]] * 5 + [None]}
    (tmp_path / "segment.json").write_text(json.dumps(seg))
    meta = run_hmr(tmp_path, vj, intr, segment_json=tmp_path / "segment.json")
    assert meta["crop"] is not None
    lm_path, _, _ = outputs(tmp_path)
    with np.load(lm_path) as z:
        assert z["valid"].all()
        nose = z["image_xy"][:, bp.LM["nose"]]
        assert np.linalg.norm(nose - (NOSE[0] + 388, NOSE[1]), axis=-1).max() < 25
        box = z["crop_box"]
        assert (box[:, 2] <= 900).all() and (box[:, 0] >= 0).all() and (box[:, 0] > 100).all()


def test_crop_boxes_fill_unseen_frames_and_stay_inside(tmp_path):
    seg = {"n_people": 2, "main_bbox": [None, [100, 50, 200, 250], None, [120, 50, 220, 250]] + [None] * 16}
    (tmp_path / "s.json").write_text(json.dumps(seg))
    boxes, searched = hmr.crop_boxes(tmp_path / "s.json", 20, 640, 300)
    assert boxes.shape == (20, 4)
    # frames far from the main track are not searched (someone else could be there)
    np.testing.assert_array_equal(searched, np.arange(20) <= 3 + hmr.CROP_MAX_GAP)
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    assert (w == 125).all() and (h == 250).all()  # one size for the video: the largest box + 25%
    assert (boxes[:, 1] >= 0).all() and (boxes[:, 3] <= 300).all()
    (tmp_path / "one.json").write_text(json.dumps({"n_people": 1, "main_bbox": [[0, 0, 1, 1]] * 5}))
    assert hmr.crop_boxes(tmp_path / "one.json", 5, 640, 300) is None
    with pytest.raises(InputError, match="main_bbox"):
        hmr.crop_boxes(tmp_path / "s.json", 5, 640, 300)
    assert hmr.crop_boxes(None, 5, 640, 300) is None
