"""Foot-contact clean-up: plants, their eased displacement, two-bone leg IK, and the whole pass on
a real walk made to slide."""
from pathlib import Path

import numpy as np
import pytest
import torch

from scenemi.model import footlock as F
from scenemi.core.motion import Motion
from scenemi.core.retarget import import_motion
from scenemi.core.skeleton import FOOT_JOINTS, forward_kinematics

FIXTURES = Path(__file__).parent / "fixtures"
LEG_JOINTS = {1, 2, 4, 5, 7, 8, 10, 11}


@pytest.fixture(scope="module")
def walk():
    return import_motion(FIXTURES / "mocap" / "bandai_walk_normal_125.bvh").slice(0, 121)


def sliding(walk, amp=0.05, period=40.0):
    """The walk with a smooth horizontal sway of the root: planted feet slide at up to
    amp * 2 pi / period * fps = 0.24 m/s, as the model's do."""
    t = np.arange(len(walk))
    tr = walk.transl.copy()
    tr[:, 0] += amp * np.sin(2 * np.pi * t / period)
    return Motion(walk.local_rotmats, tr, walk.skeleton, walk.fps, None, {})


def planted_speed(m: Motion, planted) -> float:
    """Median horizontal toe speed (m/s) over the given planted frames of both feet."""
    toe = m.joints[:, list(FOOT_JOINTS), :2]
    v = np.linalg.norm(np.gradient(toe, axis=0), axis=-1) * m.fps
    return float(np.median(v[planted]))


def test_detect_plants_on_real_walk(walk):
    for f in FOOT_JOINTS:
        p = F.detect_plants(walk.joints[:, f], walk.fps)
        runs = F._runs(p)
        # a normal walk at 30 fps: each foot planted about half the time, in 2-4 stance phases
        assert 0.3 < p.mean() < 0.75 and 2 <= len(runs) <= 4, (p.mean(), runs)
        assert all(b - a >= F.DEFAULT.min_frames for a, b in runs)


def test_displacement_locks_eases_and_keeps_exact_frames():
    T = 60
    toe = np.zeros((T, 3))
    toe[:, 0] = np.linspace(0, 0.3, T)                     # sliding at 0.15 m/s (30 fps)
    planted = np.zeros(T, bool)
    planted[20:40] = True
    d = F.displacement(toe, planted, blend=8)
    locked = toe[:, :2] + d
    assert np.allclose(locked[20:40], locked[20:40].mean(0)) and np.allclose(locked[20:40, 0], toe[20:40, 0].mean())
    assert np.all(d[:12] == 0) and np.all(d[48:] == 0)     # eased to 0 within 8 frames of the plant
    assert np.abs(np.diff(d, axis=0)).max() < 0.01         # no jump: the largest step is 1 cm per frame
    exact = np.zeros(T, bool)
    exact[25] = True                                       # a key inside the plant: the lock goes there
    d = F.displacement(toe, planted, exact, blend=8)
    assert d[25].tolist() == [0.0, 0.0] and np.allclose(toe[20:40, :2] + d[20:40], toe[25, :2])
    # keys that disagree (the foot moves between them): the path runs through both
    exact[35] = True
    locked = toe[:, :2] + F.displacement(toe, planted, exact, blend=8)
    assert np.allclose(locked[20:26], toe[25, :2]) and np.allclose(locked[35:40], toe[35, :2])
    assert np.allclose(locked[25:36], toe[25:36, :2])        # the toe moves linearly between them
    # a toe travelling 1.2 m while "planted": the constant-velocity path, here the toe itself
    fast = toe * [12.0, 1.0, 1.0]
    assert np.abs(F.displacement(fast, planted, blend=8)).max() < 1e-12
    # ... and on a curve (radius 0.8 m): not a foot standing still, left alone
    ang = np.linspace(0, 6 * np.pi, T)           # one turn over the plant
    curve = np.stack([0.8 * np.cos(ang), 0.8 * np.sin(ang), np.zeros(T)], 1)
    assert not F.displacement(curve, planted, blend=8).any()
    # a plant the leg cannot follow (foot_lock's reach check) is left alone too
    seen = []
    veto = lambda a, b, corr: seen.append((a, b, corr.shape)) or False  # noqa: E731
    assert not F.displacement(toe, planted, blend=8, reachable=veto).any() and seen == [(20, 40, (20, 2))]


def test_two_bone_ik_reaches_without_flipping_the_knee(walk):
    L = torch.as_tensor(walk.local_rotmats)
    J, G = forward_kinematics(L, torch.as_tensor(walk.transl), torch.as_tensor(walk.skeleton.offsets))
    gen = torch.Generator().manual_seed(0)
    for leg in F.LEGS:
        h, k, a, _ = leg
        off = torch.randn(len(J), 3, generator=gen, dtype=torch.float64) * 0.03
        target = J[:, a] + off
        Gh, Gk = F.two_bone_ik(G, J, leg, target)
        knee = J[:, h] + Gh @ torch.as_tensor(walk.skeleton.offsets[k])
        ankle = knee + Gk @ torch.as_tensor(walk.skeleton.offsets[a])
        thigh, shin = J[:, k] - J[:, h], J[:, a] - J[:, k]
        reach = thigh.norm(dim=-1) + shin.norm(dim=-1)
        flex = torch.arccos(torch.nn.functional.cosine_similarity(thigh, shin, dim=-1))
        bent = flex > F.STRAIGHT[1]
        ok = ((target - J[:, h]).norm(dim=-1) < 0.995 * reach) & bent
        assert ok.float().mean() > 0.2, ok.float().mean()  # bent knees, reachable targets: met exactly
        err = (ankle - target).norm(dim=-1)
        assert err[ok].max() < 1e-6
        # a straight knee keeps its angle (the hip swings the leg): nearer the target, never farther
        assert (err <= off.norm(dim=-1) + 1e-9).all() and err.mean() < 0.5 * off.norm(dim=-1).mean()
        # the knee bends the same way as before: its side of the hip-ankle line is kept
        def bend(kn, an):
            u = an - J[:, h]
            u = u / u.norm(dim=-1, keepdim=True)
            v = kn - J[:, h]
            return v - (v * u).sum(-1, keepdim=True) * u
        cos = torch.nn.functional.cosine_similarity(bend(knee, ankle), bend(J[:, k], J[:, a]), dim=-1)
        assert cos[ok].min() > 0.9


def test_foot_lock_stops_the_slide_and_touches_only_the_legs(walk):
    m = sliding(walk)
    planted = np.stack([F.detect_plants(walk.joints[:, f], walk.fps) for f in FOOT_JOINTS], 1)
    assert planted_speed(walk, planted) < 0.05             # the real walk: planted toes stand still
    assert planted_speed(m, planted) > 0.12                # the sway makes them slide
    exact = np.zeros(len(m), bool)
    exact[[0, 60, 120]] = True
    L, info = F.foot_lock(m.local_rotmats, m.transl, m.skeleton, m.fps, exact)
    out = Motion(L, m.transl, m.skeleton, m.fps, None, {})
    assert planted_speed(out, planted) < 0.03, planted_speed(out, planted)
    assert 0.3 < min(info["planted_fraction"]) and max(info["max_correction_m"]) < 0.12
    assert info["held_fraction"] == info["planted_fraction"]   # a sway the legs can follow: all held
    # root and upper body untouched; exact frames identical; toe heights kept
    others = [j for j in range(22) if j not in LEG_JOINTS]
    assert np.array_equal(L[:, others], m.local_rotmats[:, others])
    assert np.allclose(out.joints[exact], m.joints[exact], atol=1e-9)
    dz = np.abs(out.joints[:, list(FOOT_JOINTS), 2] - m.joints[:, list(FOOT_JOINTS), 2])
    # (only where a target lies past the leg's reach does the toe end up a little off: 1.1 cm seen)
    assert np.median(dz) < 1e-6 and dz.max() < 0.02, (np.median(dz), dz.max())
    # rotations stay rotations
    assert np.allclose(L @ np.swapaxes(L, -1, -2), np.eye(3), atol=1e-9)


def test_foot_lock_motion_records_what_it_did(walk):
    m = sliding(walk)
    m.meta["exact_frames"] = [0, 120]
    out = F.foot_lock_motion(m)
    fl = out.meta["foot_lock"]
    assert fl["speed"] == F.DEFAULT.speed and len(fl["planted_fraction"]) == len(fl["held_fraction"]) == 2
    assert np.allclose(out.joints[[0, 120]], m.joints[[0, 120]], atol=1e-9)
    # a motion with nothing near the floor is returned unchanged
    high = Motion(walk.local_rotmats, walk.transl + [0.0, 0.0, 0.5], walk.skeleton, walk.fps, None, {})
    assert np.array_equal(F.foot_lock_motion(high).local_rotmats, high.local_rotmats)


def test_plants_are_cut_to_the_frames_other_evidence_allows(walk):
    m = sliding(walk)
    none = np.zeros((len(m), 2), bool)
    L, info = F.foot_lock(m.local_rotmats, m.transl, m.skeleton, m.fps, allowed=none)
    assert np.array_equal(L, m.local_rotmats) and info["planted_fraction"] == [0.0, 0.0]
    left_only = none.copy()
    left_only[:, 0] = True
    L, info = F.foot_lock(m.local_rotmats, m.transl, m.skeleton, m.fps, allowed=left_only)
    assert info["planted_fraction"][0] > 0.3 and info["planted_fraction"][1] == 0.0
    assert np.array_equal(L[:, [2, 5, 8, 11]], m.local_rotmats[:, [2, 5, 8, 11]])   # the right leg untouched


def test_capture_plants_follow_the_captured_toes(walk):
    from scenemi.model.refine import capture_plants

    allowed = capture_plants(walk)
    assert allowed.shape == (len(walk), 2) and 0.3 < allowed.mean() < 0.9      # a walk's stances
    lifted = Motion(walk.local_rotmats, walk.transl + [0.0, 0.0, 0.3], walk.skeleton, walk.fps, None, {})
    assert not capture_plants(lifted).any()                                     # feet 30 cm up: no plant
