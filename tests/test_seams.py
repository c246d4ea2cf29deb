"""Key-seam smoothing: the Gaussian with odd ends, the weights, exact frames, and the whole pass
on a real walk whose key frames were made to stand out."""
from pathlib import Path

import numpy as np
import pytest

from scenemi.core import metrics as M
from scenemi.model import seams as S
from scenemi.core.motion import Motion
from scenemi.core.retarget import import_motion
from scenemi.core.rotations import axis_angle_to_matrix

FIXTURES = Path(__file__).parent / "fixtures"
KEYS = np.arange(0, 121, 15)


@pytest.fixture(scope="module")
def walk():
    return import_motion(FIXTURES / "mocap" / "bandai_walk_normal_125.bvh").slice(0, 121)


def seamed(walk, keys=KEYS, seed=0):
    """The walk with every interior key frame knocked out of line, as the network leaves it: the
    root 1 cm off and every joint rotated by 1 degree (about a random axis), on that frame only."""
    rng = np.random.default_rng(seed)
    k = keys[(keys > 0) & (keys < len(walk) - 1)]
    L, tr = walk.local_rotmats.copy(), walk.transl.copy()
    aa = rng.normal(size=(len(k), 22, 3))
    aa *= np.deg2rad(1.0) / np.linalg.norm(aa, axis=-1, keepdims=True)
    L[k] = L[k] @ axis_angle_to_matrix(aa)
    d = rng.normal(size=(len(k), 3))
    tr[k] += 0.01 * d / np.linalg.norm(d, axis=-1, keepdims=True)
    return Motion(L, tr, walk.skeleton, walk.fps, None, {"key_frames": keys.tolist()})


def jerk_near(j, frames, radius=2):
    d = np.linalg.norm(j[3:] - 3 * j[2:-1] + 3 * j[1:-2] - j[:-3], axis=-1).mean(-1) * 30.0 ** 3
    centre = np.arange(len(d)) + 1.5
    near = np.abs(centre[:, None] - np.asarray(frames)[None]).min(1) <= radius
    return float(d[near].mean())


def test_gaussian_smooth_keeps_lines_and_ends_and_flattens_a_spike():
    t = np.arange(50, dtype=float)
    line = np.stack([0.3 * t - 2.0, -0.1 * t], 1)
    np.testing.assert_allclose(S.gaussian_smooth(line, 1.5), line, atol=1e-12)   # odd ends: no pull to rest
    x = np.sin(t / 5.0)[:, None]
    y = S.gaussian_smooth(x, 2.0)
    assert y[0, 0] == pytest.approx(x[0, 0]) and y[-1, 0] == pytest.approx(x[-1, 0])
    spike = np.zeros((41, 1))
    spike[20] = 1.0
    s = S.gaussian_smooth(spike, 1.5)
    assert s.sum() == pytest.approx(1.0) and s[20, 0] == pytest.approx(1 / (1.5 * np.sqrt(2 * np.pi)), rel=0.02)
    assert S.gaussian_smooth(x, 0.0) is not x and np.array_equal(S.gaussian_smooth(x, 0.0), x)


def test_seam_weights_ease_out_over_the_half_width():
    w = S.seam_weights(60, [10, 30, 59], half_width=8)
    assert w[10] == w[30] == w[59] == 1.0
    assert w[18] == 0.0 and w[22] == 0.0 and np.all(w[:3] == 0.0) and np.all(w[39:51] == 0.0)
    assert 0 < w[14] < 1 and w[12] > w[14] > w[16]                      # monotone, smooth
    assert np.abs(np.diff(w)).max() < 0.2
    assert not S.seam_weights(60, [], 8).any() and not S.seam_weights(60, [10], 0).any()


def test_through_exact_meets_dense_exact_frames():
    rng = np.random.default_rng(0)
    smooth, poses = rng.normal(size=(40, 4)), rng.normal(size=(40, 4))
    exact = np.zeros(40, bool)
    exact[[5, 6, 9, 30]] = True                   # neighbours closer than the half width
    out = S.through_exact(smooth, poses, exact, half_width=8)
    np.testing.assert_allclose(out[exact], poses[exact], atol=1e-12)
    assert np.array_equal(out[:1], smooth[:1]) and np.array_equal(out[-2:], smooth[-2:])


def test_smooth_seams_removes_the_kinks_and_leaves_the_rest(walk):
    m = seamed(walk)
    out = S.smooth_seams_motion(m)
    inner = KEYS[1:-1]
    # the kinks: jerk around the keys 3x the truth's before (5.0x seen), not above it after (0.4x
    # seen: the Gaussian smooths the walk's own detail there too)
    j_walk, j_in, j_out = (jerk_near(x.joints, inner) for x in (walk, m, out))
    assert j_in > 3.0 * j_walk and j_out < j_walk, (j_walk, j_in, j_out)
    # nearer the clean walk at the keys than the knocked-out poses (they are denoised); over all
    # frames smoothing a real walk costs millimetres (3.3 mm seen), against centimetres of model error
    err = lambda x, f: float(np.linalg.norm(x.joints[f] - walk.joints[f], axis=-1).mean())  # noqa: E731
    assert err(out, inner) < 0.8 * err(m, inner), (err(out, inner), err(m, inner))
    assert err(out, slice(None)) < 0.005
    # frames further than the half width from every key are bit-identical: none here with keys 15
    # apart, so check with keys 60 apart
    m60 = seamed(walk, keys=np.array([0, 60, 120]))
    o60 = S.smooth_seams_motion(m60)
    far = np.abs(np.arange(121)[:, None] - np.array([0, 60, 120])[None]).min(1) >= S.DEFAULT.half_width
    assert np.array_equal(o60.local_rotmats[far], m60.local_rotmats[far]) and np.array_equal(o60.transl[far], m60.transl[far])
    RtR = out.local_rotmats @ np.swapaxes(out.local_rotmats, -1, -2)
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-9)
    info = out.meta["seam_smoothing"]
    assert info["sigma"] == S.DEFAULT.sigma and info["frames_changed"] > 100 and 0 < info["max_root_move_m"] < 0.02


def test_exact_frames_and_window_seams(walk):
    m = seamed(walk)
    exact = [0, 45, 120]
    m.meta["exact_frames"] = exact
    out = S.smooth_seams_motion(m)
    assert np.array_equal(out.local_rotmats[exact], m.local_rotmats[exact]) and np.array_equal(out.transl[exact], m.transl[exact])
    # the exact key 45 keeps its (knocked-out) pose, and its neighbours bend to it: no kink there
    # (jerk around it 688 before, 71 after, the truth's 159 m/s^3 seen)
    assert jerk_near(out.joints, [45]) < jerk_near(walk.joints, [45]) < jerk_near(m.joints, [45])
    # window seams are smoothed as keys are
    w = Motion(m.local_rotmats, m.transl, m.skeleton, m.fps, None, {"key_frames": [], "window_seams": [30]})
    o = S.smooth_seams_motion(w)
    assert not np.array_equal(o.transl[30], w.transl[30]) and np.array_equal(o.transl[60], w.transl[60])
    # nothing to do: identical and recorded as such
    none = S.smooth_seams_motion(Motion(walk.local_rotmats, walk.transl, walk.skeleton, walk.fps, None, {}))
    assert np.array_equal(none.local_rotmats, walk.local_rotmats) and none.meta["seam_smoothing"]["frames_changed"] == 0
