"""scenemi.model.floor: the refined body is lifted out of the floor, smoothly, and only there."""
import json
from pathlib import Path

import numpy as np

from scenemi.core.body import BodyModel
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import import_motion
from scenemi.model.floor import (FloorContactConfig, floor_contact_motion, ground_motion, ground_profile,
                                 lift_profile, support_frames)

MOCAP = Path(__file__).parent / "fixtures" / "mocap"


def _lowest(m: Motion, body) -> np.ndarray:
    V = np.asarray(body.pose(m.local_rotmats.astype(np.float32), m.transl.astype(np.float32), m.skeleton))
    return V[..., 2].min(axis=1)


def test_lift_profile_covers_every_penetration_smoothly_and_nothing_else():
    p = np.zeros(80)
    p[30:36] = [0.01, 0.03, 0.05, 0.04, 0.02, 0.005]
    lift = lift_profile(p, FloorContactConfig(spread=4, sigma=2.0))
    assert (lift >= p).all()
    assert lift[:15].max() == 0 and lift[55:].max() == 0           # far from the sink: untouched
    assert np.abs(np.diff(lift, 2)).max() < 0.02                    # no step: a smooth envelope
    assert not lift_profile(np.zeros(10)).any()


def test_a_sunken_walk_is_lifted_out_of_the_floor_and_nothing_else_moves():
    body = BodyModel.load()
    m = import_motion(MOCAP / "bandai_walk_normal_125.bvh")
    m = Motion(m.local_rotmats[:90], m.transl[:90].copy(), m.skeleton, m.fps)
    low = _lowest(m, body)
    tr = m.transl.copy()
    tr[:, 2] += 0.02 - low                                    # the sole 2 cm above the floor ...
    tr[40:55, 2] -= 0.07                                      # ... and 5 cm under it in frames 40-54
    sunk = Motion(m.local_rotmats, tr, m.skeleton, m.fps)
    assert _lowest(sunk, body)[40:55].max() < -0.04
    out = floor_contact_motion(sunk, body=body)
    after = _lowest(out, body)
    assert after.min() > -1e-4                                # nothing under the floor
    assert np.allclose(out.local_rotmats, sunk.local_rotmats)
    assert np.allclose(out.transl[:, :2], sunk.transl[:, :2])  # the horizontal path (and the plants) kept
    assert np.allclose(out.transl[:25], sunk.transl[:25]) and np.allclose(out.transl[70:], sunk.transl[70:])
    rec = out.meta["floor_contact"]
    assert rec["frames_under_floor"] == 15 and 0.049 < rec["max_lift_m"] < 0.06
    # keys the result meets exactly are the user's: they stay where they are
    sunk.meta["exact_frames"] = [45]
    kept = floor_contact_motion(sunk, body=body)
    assert np.allclose(kept.transl[45], sunk.transl[45]) and kept.transl[40, 2] > sunk.transl[40, 2]
    # a body that never touches the floor is left alone
    up = floor_contact_motion(Motion(m.local_rotmats, m.transl + [0, 0, 0.5], m.skeleton, m.fps), body=body)
    assert up.meta["floor_contact"]["frames_lifted"] == 0


def test_refine_command_lifts_sunken_keys_unless_told_not_to(tmp_path, capsys):
    from pipeline.cli import main

    body = BodyModel.load()
    m = import_motion(MOCAP / "bandai_walk_normal_125.bvh")
    tr = m.transl[:60].copy()
    tr[:, 2] -= 0.06                                          # a video's body, sunk 6 cm into the floor
    src = tmp_path / "sunk.npz"
    save_motion(src, Motion(m.local_rotmats[:60], tr, m.skeleton, m.fps))
    lows = {}
    for flag in ([], ["--no-floor-contact"]):
        out_path = tmp_path / f"out{len(flag)}.npz"
        assert main(["refine", "--motion", str(src), "--steps", "10", "--no-progress", "--out", str(out_path)]
                    + flag) == 0
        printed = json.loads(capsys.readouterr().out)
        assert (printed["floor_contact"] is False) == bool(flag)
        if not flag:       # it says how far it moved the body up: onto the floor, then out of it
            assert printed["ground"]["max_up_m"] + printed["floor_contact"]["max_lift_m"] > 0.03
        res = load_motion(out_path)
        lows[bool(flag)] = _lowest(res, body)[res.valid].min()
    assert lows[False] > -1e-3 and lows[True] < -0.02, lows


def _walk(frames=90):
    m = import_motion(MOCAP / "bandai_walk_normal_125.bvh")
    return Motion(m.local_rotmats[:frames], m.transl[:frames].copy(), m.skeleton, m.fps)


def test_ground_puts_a_floating_or_sunken_walk_on_the_floor_and_leaves_a_raised_one_alone():
    body = BodyModel.load()
    m = _walk()
    low = _lowest(m, body)
    assert np.abs(np.median(low)) < 0.01                     # the mocap walk stands on its floor
    for dz in (0.05, -0.06):                                 # floating 5 cm, sunken 6 cm
        off = Motion(m.local_rotmats, m.transl + [0, 0, dz], m.skeleton, m.fps)
        out = ground_motion(off, body=body)
        after = _lowest(out, body)
        assert np.abs(np.median(after)) < 0.01, (dz, np.median(after))
        assert np.abs(after - low).max() < 0.02               # back where the walk's own floor is
        assert np.allclose(out.local_rotmats, off.local_rotmats)
        assert np.allclose(out.transl[:, :2], off.transl[:, :2])
        rec = out.meta["ground"]
        assert rec["support_fraction"] > 0.9
        assert (rec["max_down_m"] > 0.04) == (dz > 0) and (rec["max_up_m"] > 0.04) == (dz < 0)
    # 40 cm up (on a box, a stage): no support from the floor, nothing moves
    up = Motion(m.local_rotmats, m.transl + [0, 0, 0.4], m.skeleton, m.fps)
    kept = ground_motion(up, body=body)
    assert np.allclose(kept.transl, up.transl) and kept.meta["ground"]["support_fraction"] == 0
    # keys held exact stay where they are
    off = Motion(m.local_rotmats, m.transl + [0, 0, 0.05], m.skeleton, m.fps, None, {"exact_frames": [45]})
    out = ground_motion(off, body=body)
    assert np.allclose(out.transl[45], off.transl[45]) and out.transl[20, 2] < off.transl[20, 2] - 0.04


def test_ground_profile_bridges_frames_without_support_and_never_sinks_the_lowest_frame():
    lowest = np.full(60, 0.04)
    lowest[20:26] = 0.25                                     # a jump: the body leaves the floor
    support = lowest < FloorContactConfig().max_float
    off = ground_profile(lowest, support, FloorContactConfig(ground_sigma=0.0))
    assert np.allclose(off, -0.04)                           # the flight is carried, not flattened
    assert np.allclose((lowest + off)[20:26], 0.21)
    toes = np.zeros((60, 2, 3))
    toes[:, 0, 0] = np.arange(60) * 0.1                      # 3 m/s: that foot supports nothing ...
    sup = support_frames(toes, lowest, 30.0)
    assert sup[:20].all() and not sup[20:26].any()           # ... the other, still, does (not in the air)
    toes[:, 1, 0] = np.arange(60) * 0.1
    assert not support_frames(toes, lowest, 30.0).any()
    assert not ground_profile(lowest, np.zeros(60, bool)).any()
