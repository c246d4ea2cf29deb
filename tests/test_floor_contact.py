"""scenemi.model.floor: the refined body is lifted out of the floor, smoothly, and only there."""
import json
from pathlib import Path

import numpy as np

from scenemi.core.body import BodyModel
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import import_motion
from scenemi.model.floor import FloorContactConfig, floor_contact_motion, lift_profile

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
        if not flag:
            assert printed["floor_contact"]["max_lift_m"] > 0.03     # it says how far it lifted the body
        res = load_motion(out_path)
        lows[bool(flag)] = _lowest(res, body)[res.valid].min()
    assert lows[False] > -1e-3 and lows[True] < -0.02, lows
