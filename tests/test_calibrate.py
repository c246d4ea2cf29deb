"""stages.calibrate + stages.geometry: intrinsics chain, vanishing points, static camera test,
floor fit, world frame, and the stage on a synthetic person seen by a known camera."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from pipeline.paths import frame_name
from scenemi.errors import InputError
from scenemi.core.skeleton import JOINT_INDEX, Skeleton
from stages import calibrate, geometry as geo

W, H = 640, 480
F = 500.0
K_TRUE = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])


# ----------------------------------------------------------------------------------------
# Synthetic scenes
# ----------------------------------------------------------------------------------------

def world_to_cam(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Rotation world (z up) -> camera (OpenCV). yaw 0 looks along world +y; pitch > 0 looks
    down; roll about the optical axis."""
    def rz(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    def rx(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])

    base = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # rows: camera axes in the world
    return rz(math.radians(roll_deg)) @ rx(math.radians(pitch_deg)) @ base @ rz(math.radians(-yaw_deg))


CAM_R = world_to_cam(25, 15, 3)
CAM_C = np.array([0.5, -2.5, 1.5])      # camera centre (world); camera height 1.5 m


def room_lines(w=3.0, depth=4.0, h=2.6):
    """Floor tiles, wall panel lines and vertical edges of a box room (world, z up)."""
    L = []
    for x in np.arange(-w, w + 1e-9, 0.5):
        L.append(((x, -depth, 0), (x, depth, 0)))
    for y in np.arange(-depth, depth + 1e-9, 0.5):
        L.append(((-w, y, 0), (w, y, 0)))
    for x in np.arange(-w, w + 1e-9, 0.6):
        L.append(((x, depth, 0), (x, depth, h)))
    for z in np.arange(0.3, h, 0.4):
        L.append(((-w, depth, z), (w, depth, z)))
        L.append(((w, -depth, z), (w, depth, z)))
        L.append(((-w, -depth, z), (-w, depth, z)))
    for y in np.arange(-depth, depth + 1e-9, 0.6):
        L.append(((w, y, 0), (w, y, h)))
        L.append(((-w, y, 0), (-w, y, h)))
    return np.asarray(L, dtype=np.float64)


def render_room(K=K_TRUE, R=CAM_R, C=CAM_C, size=(W, H), seed=0) -> np.ndarray:
    """The room's lines drawn anti-aliased on a grey image (BGR), near-plane clipped."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 90, np.uint8)
    for a, b in room_lines():
        pa, pb = R @ (a - C), R @ (b - C)
        near = 0.05
        if pa[2] < near and pb[2] < near:
            continue
        if pa[2] < near:
            pa = pa + (near - pa[2]) / (pb[2] - pa[2]) * (pb - pa)
        if pb[2] < near:
            pb = pb + (near - pb[2]) / (pa[2] - pb[2]) * (pa - pb)
        ua, ub = K @ pa, K @ pb
        ua, ub = ua[:2] / ua[2], ub[:2] / ub[2]
        cv2.line(img, tuple(np.round(ua * 16).astype(int)), tuple(np.round(ub * 16).astype(int)),
                 int(rng.integers(190, 240)), 2, cv2.LINE_AA, shift=4)
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def box_texture(n=512, seed=0) -> np.ndarray:
    """A multi-scale noise texture (float32, 0-255) for the ray-cast room."""
    rng = np.random.default_rng(seed)
    t = np.zeros((n, n), np.float32)
    for cells, a in ((n // 64, 0.4), (n // 8, 0.35), (n // 2, 0.25)):
        g = rng.uniform(0, 255, (cells, cells)).astype(np.float32)
        t += a * cv2.resize(g, (n, n), interpolation=cv2.INTER_CUBIC)
    return np.clip(t, 0, 255).astype(np.float32)


def render_textured_box(K, R, C, size, texs, box=((-3, 3), (-4, 4), (0, 2.6)), ppm=250) -> np.ndarray:
    """Ray-cast the inside of a box room whose walls, floor and ceiling carry noise textures
    (``ppm`` texture pixels per metre). Grey uint8."""
    w, h = size
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).astype(np.float64) @ np.linalg.inv(K).T @ R
    best = np.full(len(rays), np.inf)
    out = np.zeros(len(rays), np.float32)
    for k, (ax, val) in enumerate((ax, val) for ax in range(3) for val in box[ax]):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (val - C[ax]) / rays[:, ax]
        ok = (t > 0) & (t < best)
        P = C + np.where(ok, t, 0)[:, None] * rays
        o = [a for a in range(3) if a != ax]
        tex = texs[k % len(texs)]
        mx = ((P[:, o[0]] * ppm) % tex.shape[1]).reshape(h, w).astype(np.float32)
        my = ((P[:, o[1]] * ppm) % tex.shape[0]).reshape(h, w).astype(np.float32)
        vals = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).ravel()
        out = np.where(ok, vals, out)
        best = np.where(ok, t, best)
    return np.clip(out.reshape(h, w), 0, 255).astype(np.uint8)


def texture(w, h, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 255, (h // 4, w // 4)).astype(np.float32)
    t = cv2.resize(t, (w, h), interpolation=cv2.INTER_CUBIC)
    t = cv2.GaussianBlur(t, (0, 0), 1.5)
    return np.clip(t, 0, 255).astype(np.uint8)


def walking_person(T=60, fps=30.0, standing=False, seed=0):
    """World-frame (z up, floor z = 0) SMPL-22 joints, heels and toes of a person walking an
    arc (stance/swing gait: a foot in stance does not move), or standing still."""
    rng = np.random.default_rng(seed)
    rest = Skeleton.default().rest_joints()                      # canonical y up, faces +z
    t = np.arange(T) / fps
    centre, radius = np.array([0.8, 1.2]), 0.9
    speed = 0.0 if standing else 1.0
    theta = -1.2 + speed * t / radius
    path = centre + radius * np.stack([np.cos(theta), np.sin(theta)], 1)
    heading = np.stack([-np.sin(theta), np.cos(theta)], 1)        # tangent
    left = np.stack([-heading[:, 1], heading[:, 0]], 1)
    joints = np.zeros((T, 22, 3))
    heels = np.zeros((T, 2, 3))
    toes = np.zeros((T, 2, 3))
    period = 1.0                                                  # s per gait cycle
    for k in range(T):
        fwd3 = np.array([heading[k, 0], heading[k, 1], 0.0])
        lft3 = np.array([left[k, 0], left[k, 1], 0.0])
        # rest pose turned to the heading: canonical +z -> fwd, canonical +x -> left
        Rb = np.stack([lft3, np.array([0, 0, 1.0]), fwd3], 1)
        body = (Rb @ rest.T).T
        pelvis = np.array([path[k, 0], path[k, 1], 0.95])
        joints[k] = body + pelvis
    # feet: stance (fixed footprint) / swing (move to the next footprint)
    for s, side in enumerate((+1, -1)):
        ank, foot = (JOINT_INDEX["l_ankle"], JOINT_INDEX["l_foot"]) if s == 0 else \
                    (JOINT_INDEX["r_ankle"], JOINT_INDEX["r_foot"])
        phase = (t / period + 0.5 * s) % 1.0
        for k in range(T):
            t0 = t[k] - phase[k] * period  # stance started then (footprint: the path there)
            if standing:
                base_t = 0.0
                lift = 0.0
            elif phase[k] < 0.5:        # stance: at the footprint placed at t0
                base_t, lift = t0, 0.0
            else:                        # swing: from the old footprint to the next one
                u = (phase[k] - 0.5) / 0.5
                base_t = (t[k] - (phase[k] - 0.5) * period - 0.5 * period) * (1 - u) + \
                         (t[k] - (phase[k] - 0.5) * period + 0.5 * period) * u
                lift = 0.08 * math.sin(math.pi * u)
            th = -1.2 + speed * base_t / radius
            p = centre + radius * np.array([math.cos(th), math.sin(th)])
            hd = np.array([-math.sin(th), math.cos(th)])
            lf = np.array([-hd[1], hd[0]])
            sole = np.array([p[0] + side * 0.1 * lf[0], p[1] + side * 0.1 * lf[1], 0.0])
            up = np.array([0, 0, 1.0])
            f3 = np.array([hd[0], hd[1], 0.0])
            joints[k, ank] = sole + up * (calibrate.CONTACT_HEIGHTS["ankle"] + lift) - 0.04 * f3
            joints[k, foot] = sole + up * (calibrate.CONTACT_HEIGHTS["foot"] + lift) + 0.10 * f3
            heels[k, s] = sole + up * (calibrate.CONTACT_HEIGHTS["heel"] + lift) - 0.09 * f3
            toes[k, s] = sole + up * (calibrate.CONTACT_HEIGHTS["toe"] + lift) + 0.16 * f3
    noise = lambda a: a + rng.normal(0, 0.005, a.shape)  # noqa: E731
    return noise(joints), noise(heels), noise(toes), t


def write_landmarks(path, joints_w, heels_w, toes_w, times, R=CAM_R, C=CAM_C, valid=None):
    cam = lambda X: (X - C) @ R.T  # noqa: E731 - world -> camera
    T = len(joints_w)
    jc = cam(joints_w)
    np.savez(path, joints_cam=jc, valid=np.ones(T, bool) if valid is None else valid,
             world_landmarks=np.zeros((T, 33, 3)), image_xy=np.zeros((T, 33, 2)),
             visibility=np.ones((T, 33)), heels_cam=cam(heels_w), toes_cam=cam(toes_w),
             frame_times=times, meta=np.array(json.dumps({"frame": "camera", "units": "m"})))


def write_frames(folder, images, fps=30.0, source=None, source_size=None):
    folder.mkdir(parents=True, exist_ok=True)
    for i, im in enumerate(images):
        cv2.imwrite(str(folder / frame_name(i)), im)
    h, w = images[0].shape[:2]
    sw, sh = source_size or (w, h)
    rec = {"fps": fps, "n_frames": len(images), "width": w, "height": h,
           "source": str(source) if source else str(folder), "source_fps": fps,
           "frame_times": [i / fps for i in range(len(images))], "source_width": sw, "source_height": sh}
    (folder / "video.json").write_text(json.dumps(rec))
    return folder / "video.json"


# ----------------------------------------------------------------------------------------
# (a) vanishing points
# ----------------------------------------------------------------------------------------

def test_vanishing_points_recover_the_focal_length():
    img = render_room()
    seg = geo.detect_segments(img)
    r = geo.estimate_focal_from_vps(seg, W, H)
    assert r["ok"], r["reason"]
    assert r["f"] == pytest.approx(F, rel=0.05)
    # the room's directions, up to order and sign, are the true ones
    Rt = np.asarray(r["rotation"])
    for axis in np.eye(3):
        true_dir = CAM_R @ axis
        assert max(abs(Rt[:, k] @ true_dir) for k in range(3)) > math.cos(math.radians(2))


def test_vanishing_points_can_hold_segments_to_their_direction():
    """Short texture edges a few degrees off a vanishing point pass the distance test (1.5 px at
    a 6 px half-length is 14 deg) and pull the fit; with ``inlier_deg`` they are no inliers,
    while the room's own lines still are and f stays right."""
    img = render_room()
    seg = geo.detect_segments(img)
    rng = np.random.default_rng(0)
    vps = [K_TRUE @ (CAM_R @ e) for e in np.eye(3)]
    extra = []
    for k in range(60):
        v = vps[k % 3]
        p = rng.uniform([40, 40], [W - 40, H - 40])
        t = v[:2] / v[2] - p if abs(v[2]) > 1e-9 else v[:2]
        a = math.atan2(t[1], t[0]) + math.radians(5.0)
        d = 6.0 * np.array([math.cos(a), math.sin(a)])
        extra.append([*(p - d), *(p + d)])
    allseg = np.vstack([seg, extra])
    loose = geo.estimate_focal_from_vps(allseg, W, H)
    tight = geo.estimate_focal_from_vps(allseg, W, H, inlier_deg=0.5)
    assert loose["ok"] and tight["ok"], (loose["reason"], tight["reason"])
    n = len(seg)
    assert (np.asarray(loose["labels"][n:]) >= 0).sum() > 40
    assert (np.asarray(tight["labels"][n:]) >= 0).sum() <= 3
    assert (np.asarray(tight["labels"][:n]) >= 0).mean() > 0.5
    assert tight["f"] == pytest.approx(F, rel=0.02)


def test_vertical_vanishing_direction_is_the_world_up():
    up_true = CAM_R @ np.array([0, 0, 1.0])
    d = geo.vertical_vanishing_direction(render_room(), K_TRUE)
    assert d is not None and geo.angle_deg(d, up_true) < 1.5
    assert geo.vertical_vanishing_direction(np.full((H, W), 100, np.uint8), K_TRUE) is None


def render_lines(lines, R, K=K_TRUE, C=CAM_C, size=(W, H), seed=0) -> np.ndarray:
    """World line segments drawn anti-aliased on a noisy grey image (segments behind the camera dropped)."""
    rng = np.random.default_rng(seed)
    img = np.full((size[1], size[0]), 90, np.uint8)
    for a, b in lines:
        pa, pb = R @ (a - C), R @ (b - C)
        if pa[2] < 0.05 or pb[2] < 0.05:
            continue
        ua, ub = K @ pa, K @ pb
        ua, ub = ua[:2] / ua[2], ub[:2] / ub[2]
        cv2.line(img, tuple(np.round(ua * 16).astype(int)), tuple(np.round(ub * 16).astype(int)),
                 int(rng.integers(190, 240)), 2, cv2.LINE_AA, shift=4)
    return np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)


def tiles_and_posts(seed=0, posts=12):
    """A tiled floor (0.5 m) and a few short posts (0.55 m): too short for a vertical vanishing point."""
    rng = np.random.default_rng(seed)
    L = [((x, -1.5, 0), (x, 6, 0)) for x in np.arange(-3, 3.01, 0.5)]
    L += [((-3, y, 0), (3, y, 0)) for y in np.arange(-1.5, 6.01, 0.5)]
    for _ in range(posts):
        x, y = rng.uniform(-2.5, 2.5), rng.uniform(1, 5)
        L.append(((x, y, 0.05), (x, y, 0.6)))
    return np.asarray(L, dtype=np.float64)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_up_from_lines_finds_the_horizon_of_a_tiled_floor_from_a_coarse_start(seed):
    R = world_to_cam(20 + 5 * seed, 12 + 2 * seed, -2 + seed)
    up = R @ np.array([0, 0, 1.0])
    img = render_lines(tiles_and_posts(seed), R, seed=seed)
    assert geo.vertical_vanishing_direction(img, K_TRUE) is None     # the posts are too short
    axis = _unit(np.cross(up, [1.0, 0, 0]))
    start = cv2.Rodrigues(axis * math.radians(12))[0] @ up           # a body's vertical, 12 deg off
    u, info = geo.up_from_lines(img, K_TRUE, start, coarse=True, return_info=True)
    assert u is not None, info["reason"]
    assert geo.angle_deg(u, up) < 0.3
    assert sum(f["kind"] == "horizontal" for f in info["families"]) >= 2
    # from a fine start the 12 deg are beyond the turn it may make
    assert geo.up_from_lines(img, K_TRUE, start) is None


def test_up_from_lines_sharpens_the_vertical_and_needs_horizontal_lines():
    up = CAM_R @ np.array([0, 0, 1.0])
    img = render_room()
    v = geo.vertical_vanishing_direction(img, K_TRUE)
    u, info = geo.up_from_lines(img, K_TRUE, v, return_info=True)
    assert geo.angle_deg(u, up) < 0.3 and u @ v > 0 and info["std_deg"] < geo.LINES_MAX_STD_DEG
    posts = [((x, y, 0.0), (x, y, 2.5)) for x in np.arange(-2, 2.01, 0.5) for y in (3.0, 4.0)]
    only_vertical = render_lines(np.asarray(posts, dtype=np.float64), CAM_R)
    u, info = geo.up_from_lines(only_vertical, K_TRUE, up, return_info=True)
    assert u is None and "horizontal" in info["reason"]


def tiles_walls_and_a_ladder(lean_deg=15.0):
    """A tiled floor, four short verticals on the back wall and a ladder's six long rails leaning
    ``lean_deg`` sideways: more vertical-ish length than the room's verticals."""
    L = [((x, -1.5, 0), (x, 6, 0)) for x in np.arange(-3, 3.01, 0.5)]
    L += [((-3, y, 0), (3, y, 0)) for y in np.arange(-1.5, 6.01, 0.5)]
    L += [((x, 6.0, 0.0), (x, 6.0, 1.2)) for x in (-2.5, -1.0, 1.0, 2.5)]
    d = np.array([math.sin(math.radians(lean_deg)), 0, math.cos(math.radians(lean_deg))])
    for k in range(6):
        a = np.array([1.5 + 0.15 * k, 4.0 + 0.1 * k, 0.0])
        L.append((a, a + 2.8 * d))
    return np.asarray(L, dtype=np.float64)


@pytest.mark.parametrize("seed", [0, 1])
def test_image_up_tells_the_room_from_a_leaning_ladder(seed):
    R = world_to_cam(20, 10 + 2 * seed, 0.5 * seed)
    up = R @ np.array([0, 0, 1.0])
    img = render_lines(tiles_walls_and_a_ladder(), R, seed=seed)
    v = geo.vertical_vanishing_direction(img, K_TRUE)
    assert v is not None and geo.angle_deg(v, up) > 15          # the rails out-vote the walls
    u, info = geo.image_up(img, K_TRUE)
    assert info["source"] == "scene_lines" and geo.angle_deg(u, up) < 0.5
    assert len(info["candidates"]) >= 2 and info["vertical_vp"] is not None


def test_image_up_without_lines_is_none_and_says_why():
    flat = np.full((H, W), 100, np.uint8)
    u, info = geo.image_up(flat, K_TRUE, body_up=CAM_R @ np.array([0, 0, 1.0]))
    assert u is None and info["source"] is None
    assert "segments" in info["candidates"][0]["reason"]        # the coarse try from the body


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def test_intrinsics_from_vanishing_points_and_fov_fallback(tmp_path):
    vj = write_frames(tmp_path / "room" / "frames", [render_room(seed=i) for i in range(3)])
    out = tmp_path / "room" / "camera" / "intrinsics.json"
    rec = calibrate.run_intrinsics(vj, out, {}, plot_png=tmp_path / "room" / "camera" / "vp.png")
    assert rec["method"] == "vanishing_points"
    assert rec["K"][0][0] == pytest.approx(F, rel=0.05) and rec["K"][1][1] == rec["K"][0][0]
    assert rec["vanishing_points"]["accepted"] and len(rec["vanishing_points"]["runs"]) >= 2
    assert (tmp_path / "room" / "camera" / "vp.png").is_file()
    on_disk = json.loads(out.read_text())
    assert set(on_disk) >= {"K", "width", "height", "fov_deg", "method", "source", "dist",
                            "vanishing_points", "meta"}
    assert on_disk["meta"]["units"] == "px" and on_disk["meta"]["frame"] == "camera"

    # no lines at all: the field-of-view prior
    rng = np.random.default_rng(1)
    blank = [np.clip(rng.normal(120, 3, (H, W, 3)), 0, 255).astype(np.uint8) for _ in range(2)]
    vj2 = write_frames(tmp_path / "blank" / "frames", blank)
    rec2 = calibrate.run_intrinsics(vj2, tmp_path / "blank" / "intrinsics.json", {"fov_prior_deg": 70})
    assert rec2["method"] == "fov_prior"
    assert rec2["fov_deg"] == pytest.approx(70)
    assert rec2["K"][0][2] == pytest.approx((W - 1) / 2) and rec2["K"][1][2] == pytest.approx((H - 1) / 2)
    assert rec2["vanishing_points"]["accepted"] is False


# ----------------------------------------------------------------------------------------
# (d) the intrinsics chain
# ----------------------------------------------------------------------------------------

PROX_K = [[1060.53, 0.0, 951.30], [0.0, 1060.38, 536.77], [0.0, 0.0, 1.0]]


def _prox_tree(tmp_path, frame_size=(480, 270)):
    """A PROX-layout root: recordings/<rec>/Color/ (source images, 1920x1080 as recorded),
    calibration/Color.json; and our extracted (resized) frames elsewhere."""
    root = tmp_path / "prox"
    color = root / "recordings" / "N3OpenArea_00157_01" / "Color"
    color.mkdir(parents=True)
    (root / "calibration").mkdir()
    (root / "calibration" / "Color.json").write_text(json.dumps(
        {"camera_mtx": PROX_K, "k": [0.04, -0.05, 0, 0, 0], "R": np.eye(3).tolist(), "T": [0, 0, 0],
         "view_mtx": np.eye(4).tolist()}))
    frames = [render_room(size=frame_size, K=geo.intrinsic_matrix(120, 120, 239.5, 134.5))]
    vj = write_frames(tmp_path / "res" / "frames", frames, source=color, source_size=(1920, 1080))
    return root, color, vj


def test_prox_calibration_found_next_to_color_and_scaled(tmp_path):
    root, color, vj = _prox_tree(tmp_path)
    assert calibrate.find_calibration_file(color) == root / "calibration" / "Color.json"
    rec = calibrate.run_intrinsics(vj, tmp_path / "res" / "camera" / "intrinsics.json", {})
    assert rec["method"] == "calibration_file"
    assert rec["source"].endswith("Color.json")
    s = 480 / 1920
    K = np.asarray(rec["K"])
    assert K[0, 0] == pytest.approx(1060.53 * s) and K[1, 1] == pytest.approx(1060.38 * s)
    assert K[0, 2] == pytest.approx((951.30 + 0.5) * s - 0.5)
    assert K[1, 2] == pytest.approx((536.77 + 0.5) * s - 0.5)
    assert rec["dist"] == [0.04, -0.05, 0, 0, 0]
    assert (rec["width"], rec["height"]) == (480, 270)


def test_config_beats_calibration_file_beats_vanishing_points(tmp_path):
    # a video file with its own calibration beside it, frames of a room with lines
    vid = tmp_path / "videos" / "clip.mp4"
    vid.parent.mkdir()
    vid.write_bytes(b"")
    (tmp_path / "videos" / "clip.calibration.json").write_text(json.dumps(
        {"K": [[800, 0, 640], [0, 800, 360], [0, 0, 1]], "width": 1280, "height": 720}))
    vj = write_frames(tmp_path / "frames", [render_room()], source=vid, source_size=(1280, 720))
    out = tmp_path / "intrinsics.json"
    cfg = {"intrinsics": {"fx": 1000, "fy": 1000, "cx": 640, "cy": 360}}
    rec = calibrate.run_intrinsics(vj, out, cfg)
    assert rec["method"] == "config" and rec["source"] is None
    assert rec["K"][0][0] == pytest.approx(500)  # 1280 -> 640
    rec = calibrate.run_intrinsics(vj, out, {})
    assert rec["method"] == "calibration_file" and rec["K"][0][0] == pytest.approx(400)
    (tmp_path / "videos" / "clip.calibration.json").unlink()
    rec = calibrate.run_intrinsics(vj, out, {})
    assert rec["method"] == "vanishing_points"
    # an explicit calibration file wins over the one beside the video
    other = tmp_path / "mine.json"
    other.write_text(json.dumps({"camera_mtx": [[640, 0, 640], [0, 640, 360], [0, 0, 1]]}))
    rec = calibrate.run_intrinsics(vj, out, {"calibration_file": str(other)})
    assert rec["method"] == "calibration_file" and rec["K"][0][0] == pytest.approx(320)


def test_missing_or_bad_calibration_file_is_an_input_error(tmp_path):
    vj = write_frames(tmp_path / "frames", [render_room()])
    missing = tmp_path / "nope" / "Color.json"
    with pytest.raises(InputError) as e:
        calibrate.run_intrinsics(vj, tmp_path / "i.json", {"calibration_file": str(missing)})
    assert str(missing) in str(e.value) and "calibration_file" in str(e.value)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"camera_mtx": [[1, 2], [3, 4]]}))
    with pytest.raises(InputError, match="3x3"):
        calibrate.run_intrinsics(vj, tmp_path / "i.json", {"calibration_file": str(bad)})
    assert not (tmp_path / "i.json").exists()


# ----------------------------------------------------------------------------------------
# (b) static or moving
# ----------------------------------------------------------------------------------------

def test_static_camera_with_a_moving_person_is_static():
    rng = np.random.default_rng(0)
    bg = texture(320, 240)
    frames, masks = [], []
    for i in range(20):
        f = np.clip(bg + rng.normal(0, 2, bg.shape), 0, 255).astype(np.uint8)
        m = np.zeros_like(bg)
        centre = (60 + 8 * i, 120)
        cv2.circle(f, centre, 30, 255, -1)
        cv2.circle(f, centre, 12, 0, -1)     # corners on the person that move
        cv2.circle(m, centre, 32, 255, -1)
        frames.append(f)
        masks.append(m)
    static, stats = calibrate.decide_static(frames, masks)
    assert static and stats["per_frame_px"] < 0.2 and stats["clip_px"] < 0.5
    assert not stats["undetermined"]
    static, _ = calibrate.decide_static(frames, None)  # the median ignores the small blob
    assert static


def test_panning_camera_is_moving():
    big = texture(480, 300, seed=3)
    frames = [big[20:260, 10 + 2 * i:330 + 2 * i] for i in range(20)]  # 2 px per frame
    static, stats = calibrate.decide_static(frames, None)
    assert not static and stats["per_frame_px"] == pytest.approx(2.0, abs=0.2)
    # a slow drift: below the per-frame threshold, caught over the clip
    frames = [big[20:260, 10 + int(round(0.3 * i)):330 + int(round(0.3 * i))] for i in range(30)]
    static, stats = calibrate.decide_static(frames, None)
    assert not static and stats["clip_px"] > calibrate.STATIC_MAX_PX_CLIP


def test_textureless_frames_are_undetermined_static():
    frames = [np.full((120, 160), 128, np.uint8) for _ in range(5)]
    static, stats = calibrate.decide_static(frames)
    assert static and stats["undetermined"]


# ----------------------------------------------------------------------------------------
# (c) the floor and the world frame
# ----------------------------------------------------------------------------------------

def _plane_points(n, d, N, rng, extent=2.0):
    n = n / np.linalg.norm(n)
    a = np.cross(n, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    uv = rng.uniform(-extent, extent, (N, 2))
    return uv[:, :1] * a + uv[:, 1:] * b - d * n


def test_floor_fit_recovers_a_noisy_plane_with_outliers(rng):
    n = CAM_R @ np.array([0, 0, 1.0])
    d = 1.5
    X = _plane_points(n, d, 300, rng) + rng.normal(0, 0.005, (300, 3))
    out = rng.uniform(-2, 2, (60, 3)) + np.array([0, 0, 3])  # 17% outliers
    fit = geo.fit_floor(np.vstack([X, out]))
    assert fit["normal_from"] == "points" and fit["degenerate"] is None
    assert geo.angle_deg(fit["normal"], n) < 1.0
    assert abs(fit["d"] - d) < 0.01
    assert fit["inliers"][:300].mean() > 0.95 and fit["rms"] < 0.01
    # the normal points to the camera side (d > 0) even when given the other way round
    assert fit["d"] > 0 and fit["normal"] @ n > 0


def test_floor_fit_degenerate_contacts_use_the_up_hint(rng):
    n = CAM_R @ np.array([0, 0, 1.0])
    d = 1.5
    foot = -d * n + np.array([0.2, 0.0, 0.0])
    foot = foot - (foot @ n + d) * n
    blob = foot + rng.normal(0, 0.02, (80, 3))                 # standing still
    hint = geo._unit(n + np.array([0.02, 0.0, 0.01]))          # ~1.3 deg off
    fit = geo.fit_floor(blob, up_hint=hint)
    assert fit["normal_from"] == "up_hint" and fit["degenerate"] == "blob"
    np.testing.assert_allclose(fit["normal"], hint)
    assert abs(fit["d"] - d) < 0.02
    # a straight line of footsteps: the normal is the hint made orthogonal to the line
    u = geo._unit(np.cross(n, [1.0, 0, 0]))
    line = foot + np.linspace(-1, 1, 60)[:, None] * u + rng.normal(0, 0.005, (60, 3))
    fit = geo.fit_floor(line, up_hint=geo._unit(n + 0.05 * u))
    assert fit["degenerate"] == "line" and fit["normal_from"] == "up_hint"
    assert geo.angle_deg(fit["normal"], n) < 0.5
    # no hint: the camera's up axis, said so
    assert geo.fit_floor(blob)["normal_from"] == "camera_axis"


def test_world_from_floor_is_right_handed_with_the_camera_height(rng):
    n = CAM_R @ np.array([0, 0, 1.0])
    d = 1.37
    M = geo.world_from_floor(n, d)
    R = M[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert M[2, 3] == pytest.approx(d) == geo.camera_height(n, d)
    np.testing.assert_allclose(M[:2, 3], 0, atol=1e-12)           # origin under the camera
    X = _plane_points(n, d, 50, rng)
    Xw = X @ R.T + M[:3, 3]
    np.testing.assert_allclose(Xw[:, 2], 0, atol=1e-12)
    fwd = R @ np.array([0, 0, 1.0])                               # camera forward in the world
    assert fwd[0] == pytest.approx(0, abs=1e-12) and fwd[1] > 0   # along world +y
    # the synthetic world's up maps to world z
    np.testing.assert_allclose(R @ n, [0, 0, 1], atol=1e-12)


def test_select_contact_points_keeps_still_feet():
    J, heels, toes, t = walking_person(T=60)
    groups = [[0, 1, 2, 3], [4, 5, 6, 7]]
    P = np.stack([J[:, JOINT_INDEX["l_ankle"]], J[:, JOINT_INDEX["l_foot"]], heels[:, 0], toes[:, 0],
                  J[:, JOINT_INDEX["r_ankle"]], J[:, JOINT_INDEX["r_foot"]], heels[:, 1], toes[:, 1]], 1)
    hts = np.array([calibrate.CONTACT_HEIGHTS[k] for k in ("ankle", "foot", "heel", "toe")] * 2)
    c = geo.select_contact_points(P, np.ones(60, bool), 30.0, groups, heights=hts, up=(0, 0, 1))
    assert 30 <= len(c["points"]) <= 80
    assert np.abs(c["points"][:, 2]).max() < 0.03                # on the floor (z = 0)
    assert set(np.unique(c["feet"])) == {0, 1}
    assert (c["speed"] < geo.CONTACT_MAX_SPEED).all()


def test_body_up_hint_is_the_vertical_of_an_upright_person():
    J, _, _, _ = walking_person(T=20, standing=True)
    Jc = (J - CAM_C) @ CAM_R.T
    up = calibrate.body_up_hint(Jc, np.ones(20, bool))
    assert geo.angle_deg(up, CAM_R @ np.array([0, 0, 1.0])) < 0.5


# ----------------------------------------------------------------------------------------
# (e) the stage
# ----------------------------------------------------------------------------------------

def _stage_inputs(tmp_path, standing=False, n_frames=60):
    images = [render_room(seed=i % 3) for i in range(n_frames)]
    vj = write_frames(tmp_path / "frames", images)
    intr = tmp_path / "camera" / "intrinsics.json"
    calibrate.run_intrinsics(vj, intr, {"intrinsics": {"fx": F, "fy": F, "cx": (W - 1) / 2,
                                                       "cy": (H - 1) / 2}})
    J, heels, toes, t = walking_person(T=n_frames, standing=standing)
    masks = tmp_path / "segment" / "person"
    masks.mkdir(parents=True)
    for i in range(0, n_frames, 2):  # a person-sized box, every other frame (others missing)
        m = np.zeros((H, W), np.uint8)
        m[150:400, 280:360] = 255
        cv2.imwrite(str(masks / f"{i:06d}.png"), m)
    lm = tmp_path / "hmr" / "landmarks.npz"
    lm.parent.mkdir(parents=True)
    write_landmarks(lm, J, heels, toes, t)
    return vj, intr, lm


@pytest.mark.parametrize("standing", [False, True])
def test_run_writes_the_camera_record_and_plot(tmp_path, standing):
    vj, intr, lm = _stage_inputs(tmp_path, standing=standing)
    out = tmp_path / "camera" / "camera.json"
    png = tmp_path / "camera" / "floor_fit.png"
    rec = calibrate.run(vj, tmp_path / "segment", lm, intr, out, png, {})
    disk = json.loads(out.read_text())
    assert set(disk) >= {"K", "width", "height", "static", "cam2world", "floor", "camera_height",
                         "gravity", "method", "motion_stats", "meta"}
    assert set(disk["floor"]) >= {"normal_cam", "d_cam", "n_points", "n_inliers", "rms_m", "normal_from"}
    assert set(disk["gravity"]) >= {"up_cam", "vp_check_deg"}
    assert disk["method"] == {"intrinsics": "config", "motion": "static", "floor": "foot_contacts"}
    assert disk["static"] is True
    assert rec["camera_height"] == pytest.approx(1.5, abs=0.02)
    M = np.asarray(disk["cam2world"])
    assert M.shape == (4, 4) and M[2, 3] == pytest.approx(rec["camera_height"])
    up_true = CAM_R @ np.array([0, 0, 1.0])
    assert geo.angle_deg(disk["floor"]["normal_cam"], up_true) < (3.0 if standing else 2.0)
    # standing: two feet; walking: an arc of 2 m (second principal spread 0.16 m), too narrow to
    # turn the plane by: either way the vanishing direction gives the normal, the feet its offset
    assert disk["floor"]["normal_from"] == "up_hint" and disk["floor"]["degenerate"] is not None
    # the room's tiles and panel lines sharpen the vertical vanishing direction
    assert disk["gravity"]["upright"]["reference"] == "scene_lines"
    assert geo.angle_deg(disk["gravity"]["lines_up_cam"], up_true) < 0.5
    assert {f["kind"] for f in disk["gravity"]["lines"]["families"]} == {"vertical", "horizontal"}
    assert disk["gravity"]["vp_check_deg"] is not None and disk["gravity"]["vp_check_deg"] < 3.0
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 200 and img.std() > 5


def test_run_rejects_landmarks_without_a_person(tmp_path):
    vj, intr, lm = _stage_inputs(tmp_path, n_frames=4)
    z = dict(np.load(lm))
    z["valid"] = np.zeros(4, bool)
    np.savez(lm, **z)
    with pytest.raises(InputError, match="no frame with a person"):
        calibrate.run(vj, None, lm, intr, tmp_path / "c.json", tmp_path / "c.png", {"static_camera": True})
    assert not (tmp_path / "c.json").exists()


# ----------------------------------------------------------------------------------------
# Moving camera: structure from motion
# ----------------------------------------------------------------------------------------

def test_moving_camera_without_pycolmap_degrades_to_rotation_and_says_why(tmp_path, monkeypatch):
    import sys
    from stages.calibrate import motion
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap -> ImportError
    monkeypatch.setattr(motion, "ROT_PURE_MAX_PX", -1.0)  # these still frames would skip SfM
    vj, intr, lm = _stage_inputs(tmp_path, n_frames=4)
    rec = calibrate.run(vj, None, lm, intr, tmp_path / "c.json", tmp_path / "c.png", {"static_camera": False})
    assert rec["method"]["motion"] == "rotation" and rec["static"] is False
    assert "pycolmap" in rec["camera_motion"]["reason"]
    assert np.asarray(rec["cam2world"]).shape == (4, 4, 4)


def test_moving_camera_poses_from_sfm_at_the_person_scale(tmp_path):
    pytest.importorskip("pycolmap")
    T, w, h, fps = 12, 320, 240, 6.0
    K = geo.intrinsic_matrix(F * w / W, F * w / W, (w - 1) / 2, (h - 1) / 2)
    texs = [box_texture(512, s) for s in range(3)]
    Rs, Cs, images = [], [], []
    for i in range(T):  # 9 cm and 0.6 deg of yaw per frame
        R = world_to_cam(25 + 0.6 * i, 15, 3)
        C = CAM_C + np.array([0.08 * i, 0.04 * i, 0.0])
        Rs.append(R)
        Cs.append(C)
        images.append(cv2.cvtColor(render_textured_box(K, R, C, (w, h), texs), cv2.COLOR_GRAY2BGR))
    vj = write_frames(tmp_path / "frames", images, fps=fps)
    (tmp_path / "segment" / "person").mkdir(parents=True)
    for i in range(T):  # masks reach COLMAP (features there are ignored)
        m = np.zeros((h, w), np.uint8)
        m[40:90, 20:60] = 255
        cv2.imwrite(str(tmp_path / "segment" / "person" / f"{i:06d}.png"), m)
    intr = tmp_path / "camera" / "intrinsics.json"
    calibrate.run_intrinsics(vj, intr, {"intrinsics": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}})
    J, heels, toes, t = walking_person(T=T, fps=fps)
    cam = lambda X, i: (X - Cs[i]) @ Rs[i].T  # noqa: E731
    lm = tmp_path / "hmr" / "landmarks.npz"
    lm.parent.mkdir(parents=True)
    np.savez(lm, joints_cam=np.stack([cam(J[i], i) for i in range(T)]), valid=np.ones(T, bool),
             heels_cam=np.stack([cam(heels[i], i) for i in range(T)]),
             toes_cam=np.stack([cam(toes[i], i) for i in range(T)]), frame_times=t)
    out = tmp_path / "camera" / "camera.json"
    rec = calibrate.run(vj, tmp_path / "segment", lm, intr, out, tmp_path / "camera" / "floor_fit.png", {})
    assert rec["static"] is False and rec["method"]["motion"] == "sfm"   # decided from the frames
    M = np.asarray(json.loads(out.read_text())["cam2world"])
    assert M.shape == (T, 4, 4)
    assert rec["camera_height"] == pytest.approx(1.5, abs=0.05) == M[0, 2, 3]
    np.testing.assert_allclose(M[:, 2, 3], 1.5, atol=0.06)                 # the camera moves level
    step = np.linalg.norm(np.diff(M[:, :3, 3], axis=0), axis=1)
    assert np.median(step) == pytest.approx(np.linalg.norm(Cs[1] - Cs[0]), rel=0.08)  # metric scale
    # relative rotations are the true ones
    for i in (3, T - 1):
        R_rel_true = Rs[i] @ Rs[0].T
        R_rel = np.linalg.inv(M[i, :3, :3]) @ M[0, :3, :3]                # cam_i <- cam_0
        ang = np.degrees(np.arccos(np.clip((np.trace(R_rel_true.T @ R_rel) - 1) / 2, -1, 1)))
        assert ang < 0.5
    assert rec["motion_stats"]["sfm"]["n_registered"] == T
    assert rec["camera_motion"]["sfm"]["method"] == "floor_plane"        # the scale from the person's floor
    # repeatable: SfM is seeded and its mapper runs on one thread
    out2 = tmp_path / "camera" / "camera2.json"
    calibrate.run(vj, tmp_path / "segment", lm, intr, out2, tmp_path / "camera" / "floor_fit2.png", {})
    assert json.loads(out2.read_text())["cam2world"] == json.loads(out.read_text())["cam2world"]


def test_fit_floor_two_feet_stance_takes_the_up_hint():
    # a person standing still: contacts at two feet 20 cm apart, their depths jittered (monocular
    # PnP) so the "line" through them is skewed; the plane must take the hint's normal
    rng = np.random.default_rng(3)
    up = np.array([0.0, -np.cos(0.3), -np.sin(0.3)])  # camera pitched down
    base = np.array([0.0, 1.2, 3.5])
    base = base - (base @ up + 1.3) * up  # on the plane up . X + 1.3 = 0
    side = np.cross(up, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    pts = np.concatenate([base + s * 0.1 * side + rng.normal(scale=0.005, size=(15, 3)) for s in (-1, 1)])
    pts += np.outer(rng.normal(scale=0.08, size=len(pts)), np.array([0.0, 0.0, 1.0]))  # depth noise
    fit = geo.fit_floor(pts, up_hint=up)
    assert fit["normal_from"] == "up_hint" and fit["degenerate"] in ("short_line", "blob", "line_along_ray")
    assert geo.angle_deg(fit["normal"], up) < 1e-6
