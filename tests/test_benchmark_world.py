"""The world benchmark's evaluation (not the workflow run): a fake results folder whose raw
motion is the truth in another world (rotated about z and moved) gives RTE 0, W-MPJPE 0 and the
camera height error written into its camera.json."""
import json

import numpy as np
import pytest
from helpers import load_script

from scenemi.core.motion import save_motion
from scenemi.core.rotations import axis_angle_to_matrix
from scenemi.data.synthetic import synthetic_motion
from stages.raw_motion import to_world

N = 60


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/world.py", "bench_world")


def pan_cams(n, deg_per_frame):
    base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    C = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        C[i, :3, :3] = axis_angle_to_matrix(np.array([0, 0, np.radians(deg_per_frame * i)])) @ base
    C[:, :3, 3] = [0.0, -3.0, 1.3]
    return C


def fake_clip(tmp_path, moving: bool):
    results, truth = tmp_path / "results", tmp_path / "truth"
    clip = "walk"
    true = synthetic_motion(N, seed=3)
    save_motion(truth / f"{clip}.motion.npz", true)
    cams = pan_cams(N, 0.5 if moving else 0.0)
    (truth / f"{clip}.camera.json").write_text(json.dumps(
        {"cam2world": (cams if moving else cams[0]).tolist(), "camera_height": 1.3, "fps": 30,
         "camera_path": {"kind": "pan" if moving else "static"}}))
    # our world = the true world turned 40 deg about z and moved 1.5 m
    W = np.eye(4)
    W[:3, :3] = axis_angle_to_matrix(np.array([0, 0, np.radians(40.0)]))
    W[:3, 3] = [1.5, -0.5, 0.0]
    save_motion(results / clip / "hmr" / "motion_raw.npz", to_world(true, np.repeat(W[None], N, 0)))
    est_cams = W @ cams if moving else W @ cams[0]
    (results / clip / "camera").mkdir(parents=True)
    (results / clip / "camera" / "camera.json").write_text(json.dumps(
        {"cam2world": est_cams.tolist(), "camera_height": 1.38, "static": not moving,
         "method": {"motion": "sfm" if moving else "static"}}))
    (results / clip / "frames").mkdir(parents=True)
    (results / clip / "frames" / "video.json").write_text(json.dumps(
        {"fps": 30.0, "n_frames": N, "width": 64, "height": 36, "source": "walk.mp4", "source_fps": 30.0,
         "frame_times": [i / 30 for i in range(N)], "source_frame_indices": list(range(N))}))
    (results / "benchmarks" / "calibrate").mkdir(parents=True)
    (results / "benchmarks" / "calibrate" / f"{clip}.tsv").write_text("s\th:m:s\n2.5\t0:00:02\n")
    return clip, results, truth


@pytest.mark.parametrize("moving", [False, True])
def test_evaluation_of_a_rigidly_moved_truth(bench, tmp_path, moving):
    clip, results, truth = fake_clip(tmp_path, moving)
    row = bench.evaluate_clip(clip, results, truth)
    assert row["status"] == "ok" and row["compared_frames"] == N
    assert row["rte_pct"] == pytest.approx(0, abs=1e-3)                # float32 files
    assert row["w_mpjpe100_m"] == pytest.approx(0, abs=1e-5)
    assert row["wa_mpjpe100_m"] == pytest.approx(0, abs=1e-5)
    assert row["path_length_ratio"] == pytest.approx(1, abs=1e-4)
    assert row["camera_height_err_m"] == pytest.approx(0.08)
    assert row["head_above_toes"] == 1.0 and row["calibrate_s"] == 2.5
    assert row["camera_model"] == ("sfm" if moving else "static")
    if moving:
        assert row["truth_camera"] == "pan" and row["cam_rot_err_max_deg"] == pytest.approx(0, abs=1e-4)
    else:
        assert row["cam_rot_err_max_deg"] is None
    table = bench.markdown_table([{**row, "run": "current"}])
    cells = [c.strip() for c in table.splitlines()[2].split("|")[1:-1]]
    head = [c.strip() for c in table.splitlines()[0].split("|")[1:-1]]
    got = dict(zip(head, cells))
    assert got["RTE %"] == "0.0" and got["W-MPJPE100 m"] == "0.000" and got["cam height err m"] == "+0.080"


def test_failed_clip_shows_its_log_line_and_compare(bench, tmp_path):
    results = tmp_path / "results"
    log = results / "logs" / "hmr" / "bad.log"
    log.parent.mkdir(parents=True)
    (results / "logs" / "frames").mkdir(parents=True)
    (results / "logs" / "frames" / "bad.log").write_text("2025-01-01 00:00:00 INFO    frames: 30 frames\n")
    log.write_text("2025-01-01 00:00:01 INFO    hmr: start\n2025-01-01 00:00:02 ERROR   hmr: bad.mp4: no person\n")
    row = bench.evaluate_clip("bad", results, tmp_path)
    assert row["status"] == "failed" and row["error"] == "hmr: ERROR hmr: bad.mp4: no person"
    assert "FAILED: hmr:" in bench.markdown_table([row])
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"label": "current", "rows": [row]}))
    b.write_text(json.dumps({"label": "new",
                             "rows": [{"clip": "bad", "camera": "estimated", "status": "ok", "rte_pct": 3.0}]}))
    lines = bench.compare([a, b]).splitlines()
    assert "| bad | current |" in lines[2] and "| bad | new |" in lines[3] and "3.0" in lines[3]


def test_known_statures_are_the_true_skeletons_heights(bench, tmp_path):
    clip, _, truth = fake_clip(tmp_path, moving=False)
    from scenemi.core.motion import load_motion

    got = bench.true_statures({clip: truth / "walk.mp4", "nomotion": truth / "x.mp4"}, truth)
    assert got == {clip: pytest.approx(load_motion(truth / f"{clip}.motion.npz").skeleton.height(), abs=1e-4)}


def test_the_workflow_call_builds_the_front_end_only(bench, tmp_path, monkeypatch):
    """The workflow's default target is the whole pipeline; the benchmark asks for the raw motion
    of each clip (and so for frames -> raw_motion only)."""
    calls = []

    class Done:
        returncode, stdout, stderr = 0, "", "done\n"

    monkeypatch.setattr(bench.subprocess, "run", lambda cmd, **kw: calls.append(cmd) or Done())
    video = tmp_path / "walk.mp4"
    video.write_bytes(b"")
    results = tmp_path / "results"
    out = bench.run_workflow({"walk": video}, results, cores=2, statures={"walk": 1.6})
    assert out["returncode"] == 0 and len(calls) == 1
    cmd = calls[0]
    targets = cmd[cmd.index("--") + 1:]
    assert targets == [str(results / "walk" / "hmr" / "motion_raw.npz")]
    assert "--rerun-incomplete" in cmd and "--configfile" in cmd
    # the end-to-end benchmark builds the whole pipeline through the same call
    bench.run_workflow({"walk": video}, results, cores=2, front_end_only=False)
    assert "--" not in calls[1] and str(results / "walk" / "hmr" / "motion_raw.npz") not in calls[1]
