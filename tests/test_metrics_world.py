"""World-frame metrics (WHAM / GVHMR definitions) on constructed cases with known answers."""
import numpy as np
import pytest

from scenemi.core import metrics as M
from scenemi.errors import InputError
from scenemi.core.rotations import axis_angle_to_matrix
from scenemi.core.skeleton import FOOT_JOINTS, JOINT_INDEX

FPS = 30.0
HEAD = JOINT_INDEX["head"]


def rot(axis, deg):
    a = np.asarray(axis, float)
    return axis_angle_to_matrix(a / np.linalg.norm(a) * np.radians(deg))


R0 = rot([0.3, -0.2, 1.0], 70.0)          # a generic world rotation
T0 = np.array([2.0, -1.5, 0.4])


def moving_body(T=100, seed=0):
    """(T, 22, 3): a fixed random 3-D point layout (spread 0.3 m) carried along a curved path."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(0, 0.3, (22, 3))
    t = np.arange(T) / FPS
    path = np.stack([1.2 * t, 0.5 * np.sin(t), 0.9 + 0.02 * np.cos(3 * t)], -1)
    return rest[None] + path[:, None]


# ------------------------------------------------------------------ alignment
def test_rigid_align_recovers_transform_and_never_reflects():
    X = np.random.default_rng(1).normal(size=(50, 3))
    s, R, t = M.rigid_align(X, X @ R0.T + T0)
    assert s == 1.0 and np.allclose(R, R0, atol=1e-12) and np.allclose(t, T0, atol=1e-12)
    s, R, t = M.rigid_align(X, 1.7 * X @ R0.T + T0, with_scale=True)
    assert s == pytest.approx(1.7) and np.allclose(R, R0, atol=1e-12) and np.allclose(t, T0, atol=1e-12)
    s, R, t = M.rigid_align(X, X * np.array([-1.0, 1.0, 1.0]))    # a mirror image: best proper rotation
    assert np.linalg.det(R) == pytest.approx(1.0)
    # batched
    s, R, t = M.rigid_align(np.stack([X, X]), np.stack([X + 1.0, X @ R0.T]))
    assert np.allclose(R[0], np.eye(3)) and np.allclose(t[0], 1.0) and np.allclose(R[1], R0)
    assert np.allclose(M.apply_similarity(s, R, t, np.stack([X, X])), np.stack([X + 1.0, X @ R0.T]))


# ------------------------------------------------------------------ RTE
def test_rte_zero_for_rigid_motion_of_the_path():
    root = moving_body()[:, 0]
    assert M.rte(root @ R0.T + T0, root) == pytest.approx(0.0, abs=1e-10)


def test_rte_of_a_scaled_path():
    # true: 11 frames on a line, 1 m apart (L = 10 m); estimate: 1.1 x the path, then moved.
    # The best rigid fit only shifts the centroids: errors 0.1 |t - 5|, mean 0.1 * 30 / 11
    true = np.zeros((11, 3))
    true[:, 0] = np.arange(11.0)
    pred = (1.1 * true) @ R0.T + T0
    assert M.rte(pred, true) == pytest.approx(100 * 0.1 * 30 / 11 / 10, rel=1e-10)   # 2.727 %
    # and generally 100 |k - 1| mean |x - mean x| / L, for any path
    g = moving_body()[:, 0]
    L = np.linalg.norm(np.diff(g, axis=0), axis=-1).sum()
    expect = 100 * 0.1 * np.linalg.norm(g - g.mean(0), axis=-1).mean() / L
    assert M.rte(1.1 * g @ R0.T, g) == pytest.approx(expect, rel=1e-9)


def test_rte_valid_mask_and_errors():
    true = np.zeros((11, 3))
    true[:, 0] = np.arange(11.0)
    pred = true.copy()
    pred[5:] = np.nan                                  # never read
    v = np.arange(11) < 5
    assert M.rte(pred, true, valid=v) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="non-zero length"):
        M.rte(pred[:3], np.zeros((3, 3)), valid=None)


# ------------------------------------------------------------------ W-MPJPE / WA-MPJPE
def test_w_mpjpe_constant_offset_after_the_first_two_frames():
    g = moving_body(100)
    p = g.copy()
    p[2:] += np.array([0.03, -0.04, 0.0])           # 5 cm from frame 2 on
    # aligned on frames 0-1 (identity): 98 of 100 frames are 5 cm off
    assert M.w_mpjpe(p, g) == pytest.approx(0.05 * 98 / 100, rel=1e-9)
    assert M.w_mpjpe(p, g, with_scale=False) == pytest.approx(0.049, rel=1e-9)
    # WA fits the whole segment: better than W, not 0
    assert 0 < M.wa_mpjpe(p, g) < 0.049
    # a rotated, moved (and for the similarity variants scaled) copy: all 0
    q = 0.9 * g @ R0.T + T0
    assert M.w_mpjpe(q, g) == pytest.approx(0.0, abs=1e-9)
    assert M.wa_mpjpe(q, g) == pytest.approx(0.0, abs=1e-9)
    assert M.wa_mpjpe(q, g, with_scale=False) > 0.01


def test_w_mpjpe_segments_are_aligned_on_their_own():
    g = moving_body(250)                              # segments 0-99, 100-199, 200-249
    p = g.copy()
    p[100:200] += 0.5
    p[200:] = p[200:] @ R0.T
    assert M.w_mpjpe(p, g) == pytest.approx(0.0, abs=1e-9)
    assert M.wa_mpjpe(p, g) == pytest.approx(0.0, abs=1e-9)
    assert M.w_mpjpe(p, g, segment=250) > 0.1
    # an offset from frame 202 on: only the last segment's 48 of its frames, over 250 frames
    p = g.copy()
    p[202:] += np.array([0.0, 0.0, 0.1])
    assert M.w_mpjpe(p, g) == pytest.approx(0.1 * 48 / 250, rel=1e-9)
    # with a mask the first two VALID frames of a segment are the anchors
    p = g.copy()
    p[:2] = np.nan
    p[4:100] += np.array([0.0, 0.1, 0.0])             # anchors: frames 2 and 3
    v = np.ones(250, bool)
    v[:2] = False
    assert M.w_mpjpe(p, g, valid=v) == pytest.approx(0.1 * 96 / 248, rel=1e-9)


# ------------------------------------------------------------------ path length
def test_path_length_ignores_jitter():
    T = 150
    t = np.arange(T) / FPS
    line = np.stack([1.0 * t, np.zeros(T), np.full(T, 0.9)], -1)   # 1 m/s for 149 frames
    assert M.path_length(line, FPS) == pytest.approx(149 / 30, rel=1e-12)        # exact, ends too
    zig = line.copy()
    zig[:, 1] += 0.05 * np.tile([1.0, -1.0, 0.0], T // 3)                       # 5 cm zig-zag
    raw = M.path_length(zig, FPS, smooth_s=0)
    assert raw > 2.2 * 149 / 30                                                  # raw counts it
    assert M.path_length(zig, FPS) == pytest.approx(149 / 30, rel=0.01)          # smoothed does not
    # gaps are not counted: two runs of 50 frames -> 2 * 49 steps of 1/30 m
    v = np.zeros(T, bool)
    v[:50] = v[100:] = True
    assert M.path_length(line, FPS, valid=v) == pytest.approx(98 / 30, rel=1e-12)


# ------------------------------------------------------------------ head above toes
def test_head_above_toes_counts_heads_below_a_toe():
    j = moving_body(10)
    j[:, HEAD, 2] = 1.6
    j[:, list(FOOT_JOINTS), 2] = 0.02
    assert M.head_above_toes(j) == 1.0
    j[:3, HEAD, 2] = -0.5                           # three frames upside down
    j[3, FOOT_JOINTS[1], 2] = 1.7                   # one toe above the head
    assert M.head_above_toes(j) == pytest.approx(0.6)
    v = np.ones(10, bool)
    v[:4] = False
    assert M.head_above_toes(j, valid=v) == 1.0


# ------------------------------------------------------------------ camera
def pan(deg):
    """(T, 4, 4) camera->world: a camera 1.5 m up turning about the world z by deg[t]."""
    base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])     # looks along +y, image y down
    M4 = np.tile(np.eye(4), (len(deg), 1, 1))
    M4[:, :3, :3] = np.stack([rot([0, 0, 1], d) @ base for d in deg])
    M4[:, :3, 3] = [0.0, 0.0, 1.5]
    return M4


def test_camera_rotation_error_relative_to_frame_0():
    deg = np.linspace(0, 40, 21)
    true = pan(deg)
    other_world = np.eye(4)
    other_world[:3, :3], other_world[:3, 3] = R0, T0
    # the same path in another world: 0 at every frame
    assert np.allclose(M.camera_rotation_error_deg(other_world @ true, true), 0.0, atol=1e-6)
    # a pan estimated 10 % short: 0.1 * the true angle
    err = M.camera_rotation_error_deg(pan(0.9 * deg), true)
    assert err.shape == (21,) and np.allclose(err, 0.1 * deg, atol=1e-9)
    # a static estimate (one matrix, broadcast) misses the whole pan; 3x3 works too
    assert np.allclose(M.camera_rotation_error_deg(true[5], true), deg, atol=1e-9)
    assert np.allclose(M.camera_rotation_error_deg(true[:, :3, :3], true[0, :3, :3]), deg, atol=1e-9)
    with pytest.raises(InputError, match="differ in length"):
        M.camera_rotation_error_deg(true[:5], true)


def test_camera_height_error():
    assert M.camera_height_error(1.35, 1.3) == pytest.approx(0.05)
    assert M.camera_height_error(pan([0, 10]), 1.6) == pytest.approx(-0.1)
    assert M.camera_height_error(pan([0])[0], pan([0, 5])) == pytest.approx(0.0)


def test_compute_world_metrics():
    g = moving_body(120)
    g[:, HEAD, 2] = 1.7
    g[:, list(FOOT_JOINTS), 2] = 0.0
    p = g @ rot([0, 0, 1], 33).T + np.array([1.0, 2.0, 0.0])
    out = M.compute_world_metrics(p, g, FPS)
    assert list(out) == list(M.WORLD_METRIC_KEYS)
    assert out["rte"] == pytest.approx(0, abs=1e-9) and out["w_mpjpe100"] == pytest.approx(0, abs=1e-9)
    assert out["path_length_ratio"] == pytest.approx(1.0) and out["head_above_toes"] == 1.0
    standing = np.repeat(g[:1], 30, 0)
    out = M.compute_world_metrics(standing, standing, FPS)
    assert out["rte"] is None and out["path_length_ratio"] is None and out["w_mpjpe100"] == pytest.approx(0)
