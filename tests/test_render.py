"""The ground-truth renderer (scenemi.data.render): projection, per-frame cameras, camera paths,
textures and the ground-truth files. Tiny images (160x90) and a few frames: seconds in all."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from scenemi.data import render
from scenemi.core.motion import Motion, load_motion
from scenemi.core.retarget import import_motion
from scenemi.core.skeleton import JOINT_NAMES, Skeleton

W, H = 160, 90
K = render.intrinsics(W, H, 60.0)
REPO_TRUTH_KEYS = ("K", "width", "height", "cam2world", "static", "fps", "n_frames", "hfov_deg",
                   "camera_height", "floor", "wall", "conventions", "motion", "generator", "video",
                   "camera_path", "texture")


def _rx(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rz(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def standing(n=1, left_arm_up=False, x=0.0) -> Motion:
    """An upright T-pose facing -y (towards a camera on the -y side), soles about on z = 0."""
    L = np.tile(np.eye(3), (n, 22, 1, 1))
    L[:, 0] = _rx(90.0)                        # canonical y up -> z up, facing +z -> -y
    if left_arm_up:
        L[:, JOINT_NAMES.index("l_shoulder")] = _rz(90.0)   # the arm (along canonical +x) points up
    sk = Skeleton.default()
    m = Motion(L, np.zeros((n, 3)), sk)
    z0 = m.joints[..., 2].min()
    return Motion(L, np.tile([x, 0.0, -z0 + 0.03], (n, 1)), sk)


def front_camera(x=0.0):
    return render.look_at(np.array([x, -4.0, 1.0]), np.array([x, 0.0, 1.0]))


def test_look_at_and_projection_of_known_points():
    c2w = front_camera()
    R = c2w[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 2], [0, 1, 0]) and np.allclose(R[:, 0], [1, 0, 0])   # looks +y, x right
    w2c = np.linalg.inv(c2w)
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    assert np.isclose(f, (W / 2) / np.tan(np.radians(30.0))) and (cx, cy) == ((W - 1) / 2, (H - 1) / 2)
    P = np.array([[0.0, 0.0, 1.0],      # the target: principal point, depth 4
                  [1.0, 0.0, 1.0],      # 1 m to the right (world +x): image right
                  [0.0, 0.0, 2.0],      # 1 m up: image up (v smaller)
                  [0.0, 4.0, 1.0]])     # twice as far: principal point again
    uvz = render.project(P, K, w2c)
    assert np.allclose(uvz[0], [cx, cy, 4.0])
    assert np.allclose(uvz[1], [cx + f / 4.0, cy, 4.0])
    assert np.allclose(uvz[2], [cx, cy - f / 4.0, 4.0])
    assert np.allclose(uvz[3], [cx, cy, 8.0])
    # supersampled K keeps pixel centres at integer coordinates: centre of pixel 0 = mean of 0..s-1
    Ks = render.scaled(K, 2)
    assert np.isclose((Ks[0, 2] - 0.5) / 2, cx) and np.isclose(Ks[0, 0], 2 * f)


def test_body_lands_where_it_projects_and_is_not_mirrored():
    m = standing(left_arm_up=True)
    c2w = front_camera()
    room = render.Room(wall_y=3.0, texture="none")
    body = render.render_clip(m, c2w, K, W, H, room=room)[0].astype(int)
    empty = render.render_clip(None, c2w, K, W, H, room=room)[0].astype(int)
    mask = np.abs(body - empty).sum(-1) > 30     # body and its shadow
    ys, xs = np.nonzero(mask)
    J = render.project(m.joints[0], K, np.linalg.inv(c2w))
    head = J[JOINT_NAMES.index("head")]
    assert mask[int(round(head[1])), int(round(head[0]))]
    # the subject faces the camera, so its left hand (raised) is on the image's right
    hand_l, hand_r = J[JOINT_NAMES.index("l_wrist")], J[JOINT_NAMES.index("r_wrist")]
    assert hand_l[0] > W / 2 > hand_r[0] and hand_l[1] < head[1] < hand_r[1] + 30
    above_head = ys < head[1] - 8
    assert above_head.any() and (xs[above_head] > head[0]).all()


def test_per_frame_camera_moves_the_image():
    """Frame i of a moving-camera clip is the static render from camera i; a dolly to the right
    by d moves a subject at depth z left by f d / z pixels."""
    n = 3
    m = standing(n)
    cams = np.stack([front_camera(x) for x in (0.0, 0.25, 0.5)])
    room = render.Room(wall_y=3.0, texture="none")
    frames = render.render_clip(m, cams, K, W, H, room=room)
    assert len(frames) == n and frames[0].shape == (H, W, 3) and frames[0].dtype == np.uint8
    for i in (0, 2):
        alone = render.render_clip(m.slice(i, i + 1), cams[i], K, W, H, room=room)[0]
        assert np.array_equal(frames[i], alone)
    empties = render.render_clip(None, cams, K, W, H, room=room)
    cols = []
    for f, e in zip(frames, empties):
        mask = np.abs(f.astype(int) - e.astype(int)).sum(-1) > 30
        mask[int(0.8 * H):] = False           # drop the shadow on the floor
        cols.append(np.nonzero(mask)[1].mean())
    expected = K[0, 0] * 0.25 / 4.0           # the body is 4 m away
    assert np.allclose(np.diff(cols), -expected, atol=1.0)


def test_moving_camera_shifts_the_background():
    """A yaw of a few degrees to the right moves the (noise-textured) room left by f tan(yaw)."""
    eye, target = np.array([0.0, -4.0, 1.4]), np.array([0.0, 0.0, 1.2])
    c0 = render.look_at(eye, target)
    yaw = 2.0
    c1 = c0.copy()
    c1[:3, :3] = _rz(-yaw) @ c0[:3, :3]       # turn right (towards +x) about the vertical
    room = render.Room(wall_y=2.0, texture="noise", seed=3)
    f0, f1 = render.render_clip(None, np.stack([c0, c1]), K, W, H, room=room)
    g0, g1 = (cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float64) for f in (f0, f1))
    win = cv2.createHanningWindow((W, H), cv2.CV_64F)
    (dx, dy), _ = cv2.phaseCorrelate(g0, g1, win)
    assert dx == pytest.approx(-K[0, 0] * np.tan(np.radians(yaw)), abs=0.6)
    assert abs(dy) < 0.6


def test_tracking_path_travels_the_subjects_distance():
    T = 150
    t = np.arange(T) / 30.0
    subject = np.stack([10.0 * t / t[-1] + 0.02 * np.sin(2 * np.pi * 1.8 * t),     # gait sway
                        0.03 * np.sin(2 * np.pi * 0.9 * t), np.full(T, 0.95)], 1)
    M = render.tracking_path(subject, side_m=4.0, height_m=1.4)
    assert M.shape == (T, 4, 4)
    stats = render.path_stats(M)
    assert stats["travel_m"] == pytest.approx(10.0, abs=0.1)
    assert stats["rotation_range_deg"] < 1e-6             # no lead: a pure translation
    C = M[:, :3, 3]
    assert np.allclose(C[:, 1], -4.0, atol=0.05) and np.allclose(C[:, 2], 1.4)   # 4 m to its right
    assert np.allclose(M[0, :3, 2], [0, 1, -0.5 / np.hypot(4.0, 0.5)], atol=0.01)  # looks at it
    lead = render.tracking_path(subject, side_m=4.0, lead_m=0.5)
    s2 = render.path_stats(lead)
    assert s2["travel_m"] == pytest.approx(11.0, abs=0.1)
    assert s2["rotation_range_deg"] == pytest.approx(2 * np.degrees(np.arctan(0.5 / 4.0)), abs=0.5)


def test_handheld_path_shake_is_small_and_smooth():
    base = front_camera()
    M = render.handheld_path(base, 90, 30.0, rotation_deg=2.0, translation_m=0.03, seed=5)
    assert np.array_equal(M[0], base)
    stats = render.path_stats(M)
    assert 1.0 <= stats["rotation_range_deg"] <= 3.0
    assert stats["rotation_range_deg"] == pytest.approx(2.0, abs=1e-6)
    assert np.linalg.norm(M[:, :3, 3] - base[:3, 3], axis=1).max() == pytest.approx(0.03)
    R = M[:, :3, :3]
    assert np.allclose(np.einsum("tji,tjk->tik", R, R), np.eye(3))
    step = render._rotation_angle_deg(R[:-1], R[1:])
    assert step.max() < 1.5                                # smooth: no frame-to-frame jumps
    assert not np.array_equal(M, render.handheld_path(base, 90, 30.0, seed=6))
    assert np.array_equal(M, render.handheld_path(base, 90, 30.0, rotation_deg=2.0, seed=5))


def test_pan_path_turns_on_the_spot():
    T = 60
    subject = np.stack([np.linspace(-3.0, 3.0, T), np.zeros(T), np.full(T, 0.95)], 1)
    eye = np.array([0.0, -4.0, 1.5])
    M = render.pan_path(eye, subject, target_height_m=1.5)
    stats = render.path_stats(M)
    assert stats["travel_m"] == 0.0
    assert stats["rotation_range_deg"] == pytest.approx(2 * np.degrees(np.arctan(3.0 / 4.0)), abs=0.01)


@pytest.mark.parametrize("direction", ["floor", "wall", "both"])
def test_texture_none_has_no_edges(direction):
    eye = np.array([0.0, -4.0, 1.5])
    target = {"floor": [0.0, -3.5, 0.0], "wall": [0.0, 0.0, 3.0], "both": [0.0, 0.0, 0.9]}[direction]
    c2w = render.look_at(eye, np.array(target))
    flat = render.render_clip(None, c2w, K, W, H, room=render.Room(wall_y=2.0, texture="none"))[0]
    gray = cv2.cvtColor(flat, cv2.COLOR_RGB2GRAY)
    corners = cv2.goodFeaturesToTrack(gray, 200, 0.01, 3)
    assert corners is None or len(corners) == 0
    if direction != "both":
        assert np.ptp(flat.reshape(-1, 3), axis=0).max() == 0     # one flat colour
    else:   # only the floor/wall line: a single straight edge
        edges = cv2.Canny(gray, 10, 30)
        assert 0 < np.count_nonzero(edges) <= 2 * W
    noisy = render.render_clip(None, c2w, K, W, H, room=render.Room(wall_y=2.0, texture="noise"))[0]
    n = cv2.goodFeaturesToTrack(cv2.cvtColor(noisy, cv2.COLOR_RGB2GRAY), 200, 0.01, 3)
    assert n is not None and len(n) > 50


def test_textures_are_seeded():
    c2w = render.look_at(np.array([0.3, -4.0, 1.3]), np.array([0.0, 0.0, 0.8]))
    a, b, c = (render.render_clip(None, c2w, K, W, H, room=render.Room(wall_y=2.0, texture="noise", seed=s))[0]
               for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ValueError):
        render.Room(texture="marble")


@pytest.mark.parametrize("moving", [True, False])
def test_ground_truth_files_round_trip(tmp_path, fixtures, moving):
    motion = import_motion(fixtures / "mocap" / "cmu_01_01_excerpt.bvh").slice(0, 4)
    T = len(motion)
    base = render.look_at(np.array([0.5, -3.5, 1.3]), np.r_[motion.joints[:, 0, :2].mean(0), 0.9])
    cams = render.handheld_path(base, T, 30.0, seed=1) if moving else base
    room = render.Room(wall_y=3.0, texture="checker+noise", seed=2)
    out = render.write_clip("tiny", motion, cams, K, W, H, tmp_path / "world", tmp_path / "gt", room=room,
                            camera_path={"kind": "handheld" if moving else "static", "seed": 1})
    cam = json.loads((tmp_path / "gt" / "tiny.camera.json").read_text())
    assert set(REPO_TRUTH_KEYS) <= set(cam)
    M = np.array(cam["cam2world"])
    assert cam["static"] is (not moving) and cam["n_frames"] == T and cam["fps"] == 30
    assert M.shape == ((T, 4, 4) if moving else (4, 4))
    assert np.allclose(M, cams)
    assert cam["camera_height"] == pytest.approx((M[0] if moving else M)[2, 3])
    assert cam["camera_path"]["kind"] == ("handheld" if moving else "static")
    assert cam["camera_path"]["travel_m"] == pytest.approx(render.path_stats(cams)["travel_m"])
    assert cam["texture"] == "checker+noise" and cam["width"] == W and cam["height"] == H
    assert np.allclose(cam["K"], K) and cam["hfov_deg"] == pytest.approx(60.0)
    m = load_motion(tmp_path / "gt" / "tiny.motion.npz")
    assert len(m) == T and m.fps == 30.0 and m.meta["frame"] == "world"
    assert np.allclose(m.joints, motion.joints, atol=1e-4)
    with np.load(tmp_path / "gt" / "tiny.motion.npz") as z:
        assert z["joints"].shape == (T, 22, 3)
    cap = cv2.VideoCapture(str(out["video"]))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        assert frame.shape == (H, W, 3)
        n += 1
    assert n == T


def test_place_motion_is_a_proper_rigid_map():
    m = standing(2, left_arm_up=True)
    p = render.place_motion(m, 90.0, (1.0, -2.0))
    J, Jp = m.joints, p.joints
    Rz = _rz(90.0)
    assert np.allclose(Jp, J @ Rz.T + [1.0, -2.0, 0.0])
    assert p.meta["render_transform"]["yaw_deg"] == 90.0


def test_shipped_sample_is_what_the_renderer_draws(fixtures):
    """Frame 0 of samples/videos/cmu_stand.mp4 (H.264) against a fresh render of it."""
    from helpers import load_script

    repo = fixtures.parents[1]
    script = load_script("scripts/make_sample_video.py")
    truth = json.loads((repo / "samples" / "ground_truth" / "cmu_stand.camera.json").read_text())
    motion = import_motion(fixtures / "mocap" / "cmu_01_01_excerpt.bvh").slice(0, 1)
    room = render.Room(wall_y=truth["wall"]["y"], texture="checker")
    ours = render.render_clip(motion, np.array(truth["cam2world"]), np.array(truth["K"]), 640, 360,
                              room=room, ss=script.BODY_SS, bg_ss=script.BG_SS)[0]
    cap = cv2.VideoCapture(str(repo / "samples" / "videos" / "cmu_stand.mp4"))
    ok, frame = cap.read()
    assert ok
    diff = np.abs(frame[:, :, ::-1].astype(int) - ours.astype(int))
    assert diff.mean() < 4.0 and np.percentile(diff, 99) < 30     # H.264 at CRF 28, yuv420p


# ------------------------------------------------------------------------------ furniture
RED = (1.0, 0.0, 0.0)


def _red_box(size, pos, yaw=0.0, name="b"):
    return render.PlacedItem(render.box_item(size), yaw, pos, RED, "box", name)


def _red_mask(img):
    f = img.astype(int)
    return (f[..., 0] > 60) & (f[..., 1] < 12) & (f[..., 2] < 12)


def test_furniture_lands_where_it_projects_lit_and_shadowed():
    # from the right and above: the shadow (cast toward +x, +y) lies in view
    c2w = render.look_at(np.array([2.5, -3.0, 3.0]), np.array([0.3, 0.3, 0.3]))
    room = render.Room(wall_y=3.0, texture="none")
    box = _red_box((0.8, 0.5, 0.6), (0.3, 0.2), yaw=30.0)
    img = render.render_clip(None, c2w, K, W, H, room=room, furniture=[box])[0]
    empty = render.render_clip(None, c2w, K, W, H, room=room)[0]
    red = _red_mask(img)
    # the silhouette of a convex item: the convex hull of its projected corners
    uv = render.project(box.world_vertices(), K, np.linalg.inv(c2w))[:, :2]
    hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
    sil = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(sil, hull, 1, lineType=cv2.LINE_8, shift=4)
    sil = sil.astype(bool)
    iou = (red & sil).sum() / (red | sil).sum()
    assert iou > 0.85, iou
    assert not (red & ~cv2.dilate(sil.astype(np.uint8), np.ones((3, 3))).astype(bool)).any()
    # lit like the body (Lambert, one light plus ambient): the top face (normal +z) has the
    # colour times AMBIENT + DIFFUSE * LIGHT_z, the sides are darker
    R = img[..., 0].astype(int)
    V = box.world_vertices()
    top_face = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(top_face, cv2.convexHull(np.round(uv[V[:, 2] > 0.5] * 16).astype(np.int32)), 1, shift=4)
    inner = cv2.erode(top_face, np.ones((3, 3))).astype(bool)
    assert inner.sum() > 20
    lit = 255 * (render.AMBIENT + render.DIFFUSE * render.LIGHT[2])
    assert np.median(R[inner]) == pytest.approx(lit, abs=2)
    assert np.median(R[red & ~top_face.astype(bool)]) < lit - 30
    # its shadow darkens the floor beside it by SHADOW, nothing else changes outside it
    diff = np.abs(img.astype(int) - empty.astype(int)).sum(-1) > 0
    shadow = diff & ~cv2.dilate(sil.astype(np.uint8), np.ones((3, 3))).astype(bool)
    assert shadow.sum() > 20
    ratio = img[shadow].astype(float).sum(-1) / np.maximum(empty[shadow].astype(float).sum(-1), 1)
    assert np.median(ratio) == pytest.approx(render.SHADOW, abs=0.03)
    # no furniture, or an empty list: the render of before
    assert np.array_equal(render.render_clip(None, c2w, K, W, H, room=room, furniture=[])[0], empty)


@pytest.mark.parametrize("where", ["front", "behind"])
def test_body_and_furniture_occlude_each_other(where):
    m = standing()
    c2w = front_camera()
    room = render.Room(wall_y=3.0, texture="none")
    y = -1.0 if where == "front" else 1.0         # the body stands at y = 0, the camera at y = -4
    box = _red_box((1.0, 0.3, 1.3), (0.0, y))
    img = render.render_clip(m, c2w, K, W, H, room=room, furniture=[box])[0]
    body_only = render.render_clip(m, c2w, K, W, H, room=room)[0]
    J = render.project(m.joints[0], K, np.linalg.inv(c2w))
    red = _red_mask(img)
    for name in ("pelvis", "spine2", "l_knee", "r_knee"):
        u, v = (int(round(c)) for c in J[JOINT_NAMES.index(name), :2])
        assert red[v, u] == (where == "front"), name
        if where == "behind":        # the body as drawn without the box
            assert np.array_equal(img[v, u], body_only[v, u])
    assert red.sum() > 100           # the box shows beside the body in both cases
    # a box in front of the body hides the body where they overlap: the same pixels as alone
    alone = render.render_clip(None, c2w, K, W, H, room=room, furniture=[box])[0]
    if where == "front":
        assert np.array_equal(img[red], alone[red])


def test_scene_truth_files(tmp_path, fixtures):
    motion = import_motion(fixtures / "mocap" / "cmu_01_01_excerpt.bvh").slice(0, 2)
    c = motion.joints[:, 0, :2].mean(0)
    cam = render.look_at(np.array([c[0] + 0.5, c[1] - 4.0, 1.6]), np.r_[c, 0.7])
    room = render.Room(wall_y=float(c[1]) + 3.0, texture="checker")
    items = [_red_box((0.6, 0.4, 0.4), (c[0] + 1.2, c[1] + 0.8), 20.0, "box"),
             render.PlacedItem(render.box_item((0.5, 0.5, 0.7), id="b2"), 45.0, (c[0] - 1.2, c[1] + 0.5),
                               (0.2, 0.4, 0.7), "table", "low")]
    out = render.write_clip("tiny", motion, cam, K, W, H, tmp_path / "v", tmp_path / "gt", room=room,
                            furniture=items, catalogue={"name": "test"})
    gt = tmp_path / "gt"
    cam_rec = json.loads((gt / "tiny.camera.json").read_text())
    assert cam_rec["scene"] == "tiny.scene.json" and out["scene"] == gt / "tiny.scene.json"
    rec = json.loads((gt / "tiny.scene.json").read_text())
    assert rec["frame"] == "world" and rec["floor_z"] == 0.0 and rec["mesh"] == "tiny.scene.ply"
    assert [o["id"] for o in rec["objects"]] == ["box", "low"]
    a, b = rec["objects"]
    assert a["label"] == "box" and a["catalogue_id"] is None and b["label"] == "table"
    assert set(a) >= {"id", "catalogue_id", "label", "yaw_deg", "centre", "size", "pose"}
    assert a["symmetry_deg"] == 180 and b["symmetry_deg"] == 90
    P = np.array(b["pose"])
    assert np.allclose(P[:3, :3], _rz(45.0)) and np.allclose(P[:3, 3], [c[0] - 1.2, c[1] + 0.5, 0.0])
    assert np.allclose(b["centre"], [c[0] - 1.2, c[1] + 0.5, 0.35]) and np.allclose(b["size"], [0.5, 0.5, 0.7])
    import trimesh

    mesh = trimesh.load(gt / "tiny.scene.ply", force="mesh", process=False)
    assert np.allclose(mesh.vertices, np.concatenate([p.world_vertices() for p in items]), atol=1e-5)
    assert mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-6)       # standing on the floor
    # signed distance: negative inside an item, the gap outside
    d = render.furniture_sdf(items, [[c[0] - 1.2, c[1] + 0.5, 0.3], [c[0] - 1.2, c[1] + 0.5, 1.0]])
    assert d[0] < 0 and d[1] == pytest.approx(0.3, abs=1e-3)
    # without furniture: no scene files, no "scene" key
    render.write_clip("bare", motion, cam, K, W, H, tmp_path / "v", gt, room=room)
    assert "scene" not in json.loads((gt / "bare.camera.json").read_text())
    assert not (gt / "bare.scene.json").exists()


@pytest.mark.parametrize("clip", ["scene_room", "scene_side"])
def test_shipped_scene_clip_is_what_its_truth_says(fixtures, clip):
    """samples/scene/<clip>.mp4 against its truth: the items (rebuilt from <clip>.scene.ply, one
    per face colour) stand on the floor, the true body keeps clear of them, and frame 0 re-rendered
    from the truth files is the video's frame 0 (H.264)."""
    import trimesh

    from scenemi.core.scene import Scene

    repo = fixtures.parents[1]
    gt = repo / "samples" / "ground_truth"
    video = repo / "samples" / "scene" / f"{clip}.mp4"
    cam = json.loads((gt / f"{clip}.camera.json").read_text())
    rec = json.loads((gt / f"{clip}.scene.json").read_text())
    assert video.stat().st_size < 1.5e6 and cam["scene"] == f"{clip}.scene.json" and cam["static"]
    assert 60 <= cam["n_frames"] <= 120 and (cam["width"], cam["height"]) == (640, 360)
    assert len(rec["objects"]) >= 3 and rec["floor_z"] == 0.0
    for o in rec["objects"]:
        P = np.array(o["pose"])
        assert np.allclose(P[:3, :3], _rz(o["yaw_deg"])) and P[2, 3] == 0.0
        assert np.allclose(o["centre"], P[:3, 3] + [0, 0, o["size"][2] / 2])
    mesh = trimesh.load(gt / rec["mesh"], force="mesh", process=False)
    colours = mesh.visual.face_colors[:, :3]
    keys, inverse = np.unique(colours, axis=0, return_inverse=True)
    assert len(keys) == len(rec["objects"])
    items = []
    for k in range(len(keys)):
        sub = mesh.submesh([np.flatnonzero(inverse.ravel() == k)], append=True)
        assert sub.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-6)      # on the floor, not in it
        item = render.box_item((1, 1, 1))
        item.vertices, item.faces = np.asarray(sub.vertices, np.float32), np.asarray(sub.faces, np.int32)
        items.append(render.PlacedItem(item, 0.0, (0.0, 0.0), tuple(keys[k] / 255.0)))
    motion = load_motion(gt / f"{clip}.motion.npz")
    verts, _ = render.posed_vertices(motion.slice(0, len(motion)))
    assert len(verts) == cam["n_frames"]
    d = Scene.from_mesh(mesh).sdf(verts[::10, ::4].reshape(-1, 3))
    assert d.min() > 0.09                                                    # nothing intersects
    room = render.Room(wall_y=cam["wall"]["y"], texture=cam["texture"], seed=cam["texture_seed"])
    from helpers import load_script

    script = load_script("scripts/make_sample_video.py")
    ours = render.render_clip(motion.slice(0, 1), np.array(cam["cam2world"]), np.array(cam["K"]), 640, 360,
                              room=room, ss=script.BODY_SS, bg_ss=script.BG_SS, furniture=items)[0]
    cap = cv2.VideoCapture(str(video))
    ok, frame = cap.read()
    assert ok
    diff = np.abs(frame[:, :, ::-1].astype(int) - ours.astype(int))
    assert diff.mean() < 4.0 and np.percentile(diff, 99) < 30


def test_furniture_with_a_moving_camera():
    """Frame i of a moving camera with furniture is the static render from camera i."""
    m = standing(2)
    cams = np.stack([front_camera(x) for x in (0.0, 0.4)])
    room = render.Room(wall_y=3.0, texture="none")
    box = [_red_box((0.6, 0.4, 0.5), (0.7, -0.5), 15.0)]
    frames = render.render_clip(m, cams, K, W, H, room=room, furniture=box)
    for i in (0, 1):
        alone = render.render_clip(m.slice(i, i + 1), cams[i], K, W, H, room=room, furniture=box)[0]
        assert np.array_equal(frames[i], alone)
    assert not np.array_equal(_red_mask(frames[0]), _red_mask(frames[1]))
