"""The raw-world benchmark's evaluation (not a workflow run): a fake results folder whose
camera-frame motion is a mocap walk leaned 12 deg towards a side camera and 30 cm too far along
its rays reads those errors plain, and nearly none with both corrections."""
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import load_script
from test_raw_motion import leaned, side_camera, slid

from pipeline.paths import Layout
from scenemi.core.motion import Motion, save_motion
from scenemi.core.retarget import import_motion

MOCAP = Path(__file__).parent / "fixtures" / "mocap"


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/raw_world.py", "bench_raw_world")


def fake_clip(tmp_path):
    walk = import_motion(MOCAP / "bandai_walk_normal_125.bvh").slice(0, 121)
    results, truth, clip = tmp_path / "results", tmp_path / "truth", "walk"
    truth.mkdir()
    save_motion(truth / f"{clip}.motion.npz", walk)
    c2w = side_camera(walk)
    bad = slid(leaned(walk, c2w[:, :3, 0], 12.0), c2w, np.full(len(walk), 0.3))
    w2c = np.linalg.inv(c2w[0])
    L = bad.local_rotmats.copy()
    L[:, 0] = w2c[:3, :3] @ L[:, 0]
    lay = Layout(results)
    cam = Motion(L, bad.transl @ w2c[:3, :3].T + w2c[:3, 3], bad.skeleton, 30.0, meta={"frame": "camera"})
    save_motion(lay.motion_cam(clip), cam, frame="camera")
    lay.camera_json(clip).parent.mkdir(parents=True)
    lay.camera_json(clip).write_text(json.dumps({"cam2world": c2w[0].tolist()}))
    lay.video_json(clip).parent.mkdir(parents=True)
    lay.video_json(clip).write_text(json.dumps({"fps": 30.0, "n_frames": len(walk), "width": 64, "height": 48,
                                                "frame_times": (np.arange(len(walk)) / 30).tolist(),
                                                "source_frame_indices": list(range(len(walk)))}))
    return clip, results, truth


def test_the_corrections_take_back_a_lean_and_a_depth_error(bench, tmp_path):
    clip, results, truth = fake_clip(tmp_path)
    row = bench.evaluate_clip(clip, results, truth)
    plain, lean, both = row["plain"], row["lean"], row["both"]
    assert row["records"]["lean"]["applied"] and row["records"]["feet_on_floor"]["applied"]
    assert plain["lean_error_deg"] > 10 and lean["lean_error_deg"] < 2
    assert lean["pose_m"] < 0.5 * plain["pose_m"]
    assert both["wa_mpjpe100_m"] < plain["wa_mpjpe100_m"] and both["w_mpjpe100_m"] < 0.03
    assert abs(row["truth_roll_deg"]) < 3
    table = bench.markdown([row])
    assert table.count("\n| walk |") == 1 and "mean over 1 clips" in table
    bench.picture(tmp_path / "lean.png", clip, results, truth)
    assert (tmp_path / "lean.png").read_bytes()[:4] == b"\x89PNG"
