"""Key-pose selection and pre-filter, the keyframes / refine / evaluate stages, and the two file
commands (`scenemi refine`, `scenemi inbetween`) on small fixtures with the shipped model."""
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.cli import main
from scenemi.core import rotations as rot
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import export_motion, import_motion
from scenemi.errors import InputError
from scenemi.model.refine import follow_evidence, key_poses, select_keys

MOCAP = Path(__file__).parent / "fixtures" / "mocap"


def walk(n=None) -> Motion:
    m = import_motion(MOCAP / "bandai_walk_normal_125.bvh")
    return m if n is None else Motion(m.local_rotmats[:n], m.transl[:n], m.skeleton, m.fps)


def jittered(m: Motion, cm=2.0, deg=3.0, seed=0) -> Motion:
    rng = np.random.default_rng(seed)
    L = m.local_rotmats @ rot.axis_angle_to_matrix(rng.normal(scale=np.deg2rad(deg), size=m.local_rotmats.shape[:2] + (3,)))
    return Motion(L, m.transl + rng.normal(scale=cm / 100, size=m.transl.shape), m.skeleton, m.fps)


def test_select_keys_every_15_with_first_last_moved_and_dropped():
    ok = np.ones(100, bool)
    keys, moved, dropped = select_keys(ok, 15)
    assert keys.tolist() == [0, 15, 30, 45, 60, 75, 90, 99] and moved == [] and dropped == []
    ok[[0, 1, 30, 31]] = False          # first frame and a planned key unusable: moved
    ok[52:69] = False                   # no usable frame within 7 of 60: dropped
    ok[97:] = False                     # the last usable frame is 96
    keys, moved, dropped = select_keys(ok, 15)
    assert keys[0] == 2 and keys[-1] == 96 and 60 not in keys and dropped == [60]
    assert (30, 29) in moved and (0, 2) in moved and (99, 96) in moved
    assert np.all(np.diff(keys) > 0) and ok[keys].all()
    with pytest.raises(InputError, match="fewer than two"):
        select_keys(np.eye(1, 50, 7, dtype=bool)[0], 15)


def test_prefilter_brings_jittered_keys_closer_to_the_truth_and_estimates_their_noise():
    truth = walk()
    noisy = jittered(truth)
    keys_motion, rec = key_poses(noisy, 15)
    k = np.asarray(rec["key_frames"])
    assert keys_motion.valid.sum() == len(k) and keys_motion.valid[k].all()
    # over every frame the keys could come from (a handful of keys alone is a noisy statistic)
    err_raw = np.linalg.norm(noisy.joints - truth.joints, axis=-1).mean()
    err_key = np.linalg.norm(keys_motion.joints - truth.joints, axis=-1).mean()
    assert err_key < 0.6 * err_raw, (err_key, err_raw)
    est = rec["noise"]["key_noise_estimate_m"]
    assert 0.3 * err_key < est < 3.0 * err_key, (est, err_key)   # the right order of magnitude


def _turn_z(deg):
    return rot.axis_angle_to_matrix(np.array([0.0, 0.0, np.deg2rad(deg)]))


def test_follow_takes_the_evidence_slow_course_and_keeps_the_motion_fast_part():
    ev = walk(120)
    T = len(ev)
    fast = 0.02 * np.sin(2 * np.pi * np.arange(T) / 4.0)          # 7.5 Hz: the network's own detail
    L = ev.local_rotmats.copy()
    L[:, 4] = _turn_z(20.0) @ L[:, 4]                             # a knee turned 20 deg throughout
    L[:, 0] = _turn_z(-10.0) @ L[:, 0]                            # and the whole body faced 10 deg off
    tr = ev.transl + np.array([0.30, -0.20, 0.05]) + 0.5 * np.linspace(0, 1, T)[:, None] * [1, 0, 0]
    tr[:, 1] += fast
    m = Motion(L, tr, ev.skeleton, ev.fps)
    out, rec = follow_evidence(m, ev, 3.0)
    # the offset, the drift and the turns are slow: gone (odd-reflected ends keep a linear trend)
    d = out.transl - ev.transl
    assert np.abs(d[:, [0, 2]]).max() < 1e-9
    # the 7.5 Hz wiggle passes (a Gaussian of 3 frames keeps 1e-8 of it)
    assert np.abs(d[10:-10, 1] - fast[10:-10]).max() < 1e-3
    ang = np.degrees(np.arccos(np.clip((np.trace(np.swapaxes(out.local_rotmats, -1, -2) @ ev.local_rotmats,
                                                 axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert ang.max() < 1e-4, ang.max()
    assert rec["frames"] == T and rec["observed_fraction"] == 1.0 and 0.3 < rec["root_shift_m_mean"] < 0.7
    assert 1.0 < rec["rotation_deg_mean"] < 2.0     # (20 + 10) / 22 joints


def test_follow_pulls_nothing_across_a_gap_in_the_evidence_or_outside_its_span():
    ev = walk(120)
    m = Motion(ev.local_rotmats, ev.transl + [0.4, 0.0, 0.0], ev.skeleton, ev.fps)
    seen = np.ones(len(ev), bool)
    seen[40:80] = False
    out, rec = follow_evidence(m, ev, 3.0, slice(10, 110), seen)
    shift = (out.transl - m.transl)[:, 0]
    assert np.abs(shift[:10]).max() == 0 and np.abs(shift[110:]).max() == 0      # outside the span
    assert np.abs(shift[50:70]).max() < 1e-9                                       # deep in the gap
    assert np.allclose(shift[15:30], -0.4) and np.allclose(shift[90:105], -0.4)    # seen: followed
    assert np.all(np.diff(shift[28:52]) >= -1e-12)                                # and eased into the gap
    assert rec["observed_fraction"] == 0.6
    # a joint half a turn off, its axis-angle flipping sign frame by frame: left as it is, not
    # averaged into a spin (the other joints still follow)
    L = ev.local_rotmats.copy()
    L[:, 3] = rot.axis_angle_to_matrix(np.array([0.0, 0.0, np.deg2rad(179.0)])) @ L[:, 3]
    L[1::2, 3] = rot.axis_angle_to_matrix(np.array([0.0, 0.0, np.deg2rad(2.0)])) @ L[1::2, 3]   # 181 deg: -179
    half = Motion(L, ev.transl, ev.skeleton, ev.fps)
    out, _ = follow_evidence(half, ev, 3.0)
    assert np.allclose(out.local_rotmats[:, 3], half.local_rotmats[:, 3])
    assert np.allclose(out.local_rotmats[:, 4:], ev.local_rotmats[:, 4:])
    with pytest.raises(InputError, match="follow_sigma"):
        follow_evidence(m, ev, 0.0)
    with pytest.raises(InputError, match="frames"):
        follow_evidence(m, walk(60), 3.0)


def _landmarks(path, T, vis=None, err=None):
    np.savez(path, joints_visibility=np.ones((T, 22)) if vis is None else vis,
             reproj_err_px=np.full(T, 5.0) if err is None else err)


def test_keyframes_stage_moves_keys_off_unconfident_frames_and_writes_a_motion_file(tmp_path):
    from stages import keyframes

    m = jittered(walk(), seed=1)
    raw = tmp_path / "motion_raw.npz"
    save_motion(raw, m)
    T = len(m)
    vis = np.ones((T, 22))
    vis[14:17] = 0.1                       # occluded around planned key 15
    err = np.full(T, 5.0)
    err[45] = 80.0                         # a bad fit on planned key 45
    _landmarks(tmp_path / "lm.npz", T, vis, err)
    rec = keyframes.run(raw, tmp_path / "lm.npz", tmp_path / "kf.npz", tmp_path / "kf.png", {"keyframe_every": 15})
    assert 15 not in rec["key_frames"] and 45 not in rec["key_frames"]
    assert [15, 13] in rec["moved"] and [45, 44] in rec["moved"] or [45, 46] in rec["moved"]
    assert rec["not_confident"]["low_visibility"] == 3 and rec["not_confident"]["high_reprojection_error"] == 1
    kf = load_motion(tmp_path / "kf.npz")
    assert kf.meta["not_confident_frames"] == [14, 15, 16, 45]
    from stages.refine import observed_frames

    seen = observed_frames(kf, m)
    assert seen.sum() == T - 4 and not seen[[14, 15, 16, 45]].any()
    assert len(kf) == T and np.flatnonzero(kf.valid).tolist() == rec["key_frames"]
    assert (tmp_path / "kf.png").stat().st_size > 10_000
    # every frame unconfident but one: a clear error naming the file, and nothing written
    _landmarks(tmp_path / "lm2.npz", T, np.r_[np.ones((1, 22)), np.zeros((T - 1, 22))])
    with pytest.raises(InputError, match="motion_raw.npz.*fewer than two confident frames"):
        keyframes.run(raw, tmp_path / "lm2.npz", tmp_path / "kf2.npz", tmp_path / "kf2.png")
    assert not (tmp_path / "kf2.npz").exists()


def test_keyframes_stage_does_not_trust_a_body_deep_in_the_floor(tmp_path):
    """A failed fit at the edge of a gap: the pre-filter would fill the gap from it and carry it
    into the first key."""
    from stages import keyframes

    m = walk()
    m.valid[:5] = False                          # the person not found yet
    m.transl[5, 2] -= 0.6                        # then found 60 cm under the floor for a frame
    save_motion(tmp_path / "raw.npz", m)
    rec = keyframes.run(tmp_path / "raw.npz", None, tmp_path / "kf.npz", tmp_path / "kf.png", {"keyframe_every": 15})
    assert rec["not_confident"]["under_floor"] == 1 and rec["key_frames"][0] == 6
    kf = load_motion(tmp_path / "kf.npz")
    assert kf.joints[6, :, 2].min() > -0.05 and 5 in kf.meta["not_confident_frames"]
    # switched off, the same frame becomes the first key, 25+ cm under the floor after the pre-filter
    rec = keyframes.run(tmp_path / "raw.npz", None, tmp_path / "kf2.npz", tmp_path / "kf2.png",
                        {"keyframe_every": 15, "keyframe_max_under_floor": 10.0})
    assert rec["key_frames"][0] == 5 and load_motion(tmp_path / "kf2.npz").joints[5, :, 2].min() < -0.25


def _box_scene(path):
    trimesh.creation.box(extents=(0.6, 0.6, 0.8), transform=trimesh.transformations.translation_matrix(
        [3.0, 3.0, 0.4])).export(path)
    return path


def test_refine_command_cleans_a_jittered_motion_in_a_scene(tmp_path, capsys):
    truth = walk(90)
    noisy = jittered(truth, cm=1.5, deg=2.0, seed=2)
    src = tmp_path / "noisy.npz"
    save_motion(src, noisy)
    scene = _box_scene(tmp_path / "box.ply")
    assert main(["refine", "--motion", str(src), "--scene", str(scene), "--steps", "10", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    res = load_motion(out["output"])
    assert out["output"].endswith("noisy_refined.npz") and len(res) == 90 and out["keys"] == 7
    assert res.meta["foot_lock"]["exact_frames_held"] is False     # noisy keys: no frame held exact
    assert out["key_validation"] is False and "key_validation" not in res.meta   # off for captured keys
    assert out["follow"]["sigma_frames"] == 3.0 and res.meta["follow"]["frames"] == 90   # first to last key
    from scenemi.core.metrics import jerk

    assert jerk(res.joints, 30) < 0.5 * jerk(noisy.joints, 30)
    d = np.linalg.norm(res.joints - truth.joints, axis=-1).mean()
    assert d < 0.15, d     # near the true motion, not somewhere else
    # 0: keys only, the paper's sampler: nothing followed
    assert main(["refine", "--motion", str(src), "--steps", "2", "--follow-sigma", "0", "--no-progress",
                 "--out", str(tmp_path / "keys_only.npz")]) == 0
    assert json.loads(capsys.readouterr().out)["follow"] is None
    assert "follow" not in load_motion(tmp_path / "keys_only.npz").meta
    # a follow width that is no width is a clear error, not a traceback
    assert main(["refine", "--motion", str(src), "--steps", "2", "--follow-sigma", "-1", "--no-progress"]) == 2
    assert "follow_sigma must be a number > 0, got -1" in capsys.readouterr().err
    # an unreadable scene is a clear error naming it
    bad = tmp_path / "broken.ply"
    bad.write_text("ply\nthis is not a mesh\n")
    assert main(["refine", "--motion", str(src), "--scene", str(bad), "--steps", "2"]) == 2
    assert "broken.ply" in capsys.readouterr().err


def test_inbetween_command_from_key_poses_spaced_apart(tmp_path, capsys):
    m = walk()
    keys = Motion(m.local_rotmats[[0, 30, 60]], m.transl[[0, 30, 60]], m.skeleton, m.fps)
    kfile = tmp_path / "keys.bvh"
    export_motion(kfile, keys)
    assert main(["inbetween", "--keyframes", str(kfile), "--spacing", "30", "--steps", "10", "--no-progress",
                 "--out", str(tmp_path / "full.npz")]) == 0
    out = json.loads(capsys.readouterr().out)
    res = load_motion(tmp_path / "full.npz")
    assert len(res) == 61 and out["keys"] == 3
    kv = out["key_validation"]                  # the middle key held out, the weight reported
    assert kv["held_keys"] == [30] and kv["kept_keys"] == [0, 60] and 0.0 <= kv["weight_mean"] <= 1.0
    ref = import_motion(kfile)
    assert np.linalg.norm(res.joints[[0, 30, 60]] - ref.joints, axis=-1).mean() < 0.05
    assert main(["inbetween", "--keyframes", str(kfile), "--spacing", "30", "--steps", "10", "--no-progress",
                 "--no-key-validation", "--out", str(tmp_path / "plain.npz")]) == 0
    assert json.loads(capsys.readouterr().out)["key_validation"] is False
    # one pose is not enough: the error names the file
    one = tmp_path / "one.bvh"
    export_motion(one, Motion(m.local_rotmats[:1], m.transl[:1], m.skeleton, m.fps))
    assert main(["inbetween", "--keyframes", str(one), "--spacing", "30"]) == 2
    err = capsys.readouterr().err
    assert "one.bvh" in err and "at least two" in err


def test_evaluate_stage_compares_raw_smoothed_and_refined(tmp_path):
    from stages import evaluate

    truth = walk(60)
    raw = jittered(truth, seed=3)
    save_motion(tmp_path / "raw.npz", raw)
    save_motion(tmp_path / "refined.npz", truth)       # a perfect "refinement"
    mask = np.zeros(60, bool)
    mask[::15] = True
    mask[-1] = True
    save_motion(tmp_path / "kf.npz", Motion(raw.local_rotmats, raw.transl, raw.skeleton, 30.0, mask))
    scene = _box_scene(tmp_path / "box.ply")
    rec = evaluate.run(tmp_path / "raw.npz", tmp_path / "refined.npz", tmp_path / "kf.npz", scene,
                       tmp_path / "metrics.json", tmp_path / "metrics.png")
    assert json.loads((tmp_path / "metrics.json").read_text())["refined"] == rec["refined"]
    assert set(rec) >= {"raw", "smoothed", "refined", "change_refined_vs_raw_pct"}
    assert max(rec["refined"]["jerk"], rec["smoothed"]["jerk"]) < 0.5 * rec["raw"]["jerk"]
    assert rec["change_refined_vs_raw_pct"]["jerk"] < -50
    assert rec["smoothed"]["raw_dist_mean_m"] < rec["refined"]["raw_dist_mean_m"]  # smoothing stays near the raw
    assert 0.01 < rec["refined"]["key_dist_median_m"] < 0.08     # the raw keys' jitter
    assert rec["refined"]["collision_frame_ratio"] == 0.0        # the box is far from the walk
    assert (tmp_path / "metrics.png").stat().st_size > 20_000
    short = tmp_path / "short.npz"
    save_motion(short, Motion(truth.local_rotmats[:30], truth.transl[:30], truth.skeleton, 30.0))
    with pytest.raises(InputError, match="short.npz.*one timeline"):
        evaluate.run(tmp_path / "raw.npz", short, tmp_path / "kf.npz", scene, tmp_path / "m2.json", tmp_path / "m2.png")


def test_a_gpu_asked_for_where_there_is_none_is_a_clear_error():
    import torch

    from scenemi.model.train import pick_device

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    assert str(pick_device(None)) == "cpu" and str(pick_device("auto")) == "cpu"
    with pytest.raises(InputError, match="'cuda:1' asked for, but torch sees no GPU"):
        pick_device("cuda:1")
