"""The whole front end (frames -> segment -> intrinsics -> hmr -> calibrate -> raw_motion) through
Snakemake, on the shipped sample (rendered from our body and CMU motion, with its true camera) and
on a video with no person in it, which must fail alone."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from pipeline.paths import Layout
from scenemi.core.motion import load_motion

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "samples" / "videos" / "cmu_stand.mp4"
TRUTH = json.loads((REPO / "samples" / "ground_truth" / "cmu_stand.camera.json").read_text())


def test_front_end_on_the_sample_and_a_video_without_a_person(tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    shutil.copy(SAMPLE, videos / SAMPLE.name)
    rng = np.random.default_rng(0)
    w = cv2.VideoWriter(str(videos / "empty_room.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    room = cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (0, 0), 3)
    for _ in range(8):
        w.write(room)
    w.release()

    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "workflows" / "Snakefile"), "--cores", "2",
           "--keep-going", "--directory", str(tmp_path),
           "--config", f"videos={videos}", f"results={tmp_path / 'results'}", "refine_steps=10"]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    out = p.stdout + p.stderr
    assert p.returncode != 0, out  # the empty room failed ...
    lay = Layout(tmp_path / "results")
    assert "no person found" in lay.log("hmr", "empty_room").read_text()
    assert not lay.motion_raw("empty_room").exists() and not lay.landmarks("empty_room").exists()

    v = "cmu_stand"  # ... and the sample went through
    for name in ("motion_raw", "motion_raw_bvh", "raw_world_plot", "hmr_overlay", "camera_json", "floor_plot",
                 "camera_motion_plot",
                 "intrinsics_json", "segment_json", "background"):
        assert getattr(lay, name)(v).is_file(), name
    m = load_motion(lay.motion_raw(v))
    assert m.meta["frame"] == "world" and len(m) == 30 and m.valid.mean() >= 0.95
    assert 1.45 < m.skeleton.height() < 1.8
    cam = json.loads(lay.camera_json(v).read_text())
    assert cam["static"] is True
    assert abs(cam["camera_height"] - TRUTH["camera_height"]) < 0.15
    K = np.array(cam["K"])
    assert abs(K[0, 0] / TRUTH["K"][0][0] - 1) < 0.05  # vanishing points on the checkerboard room
    # standing on the fitted floor: the lowest foot joint within 5 cm of z = 0
    J = m.joints[m.valid]
    assert abs(np.median(J[:, [7, 8, 10, 11], 2].min(-1))) < 0.05
    lm = np.load(lay.landmarks(v))
    assert np.nanmedian(lm["reproj_err_px"]) < 15
    # the scene stages ran after it: the sample's checkerboard room holds no furniture, so the
    # scene is the floor alone, and the log says so
    det = json.loads(lay.detect_json(v).read_text())
    assert det["n_objects"] == 0 and det["floor"]["fraction"] > 0.2
    assert "floor only" in lay.log("detect", v).read_text()
    scene = json.loads(lay.scene_json(v).read_text())
    assert scene["n_objects"] == 0 and scene["raw_motion"]["inside_frame_ratio"] == 0.0
    from scenemi.core.scene import load_scene

    s = load_scene(lay.scene_sdf(v))
    assert s.sdf([[0.0, 2.0, 1.0]])[0] > 0.5 and s.sdf([[0.0, 2.0, -0.1]])[0] < 0
    for name in ("depth_png", "scene_glb", "scene_preview"):
        assert getattr(lay, name)(v).is_file(), name
    assert not lay.detect_json("empty_room").exists()   # no person, no floor seeds: stopped at hmr
    # ... and on to the key poses, SceneMI in the (floor-only) scene and the evaluation
    for name in ("keyframes", "keyframes_plot", "motion_refined", "motion_refined_bvh", "refine_overlay",
                 "refine_render", "metrics_json", "metrics_plot", "viewer_html", "hsi_glb"):
        assert getattr(lay, name)(v).is_file(), name
    refined = load_motion(lay.motion_refined(v))
    assert len(refined) == len(m) and refined.meta["steps"] == 10 and refined.meta["scene"] == "given"
    ev = json.loads(lay.metrics_json(v).read_text())
    assert ev["refined"]["jerk"] < ev["raw"]["jerk"] and "DDIM" in ev["sampler"]
    assert ev["refined"]["key_dist_median_m"] < 0.10
    assert "SceneMI:" in lay.log("refine", v).read_text()
    # ... which then followed the raw motion between the keys, and says so
    assert "following the raw below sigma 3" in ev["sampler"] and refined.meta["follow"]["observed_fraction"] > 0.9
    # the run's summary (what `scenemi run` prints): the sample finished, the empty room failed at hmr
    from pipeline.run_summary import summarize

    summ = summarize(tmp_path / "results", ["cmu_stand", "empty_room"])
    assert summ["totals"] == {"videos": 2, "finished": 1, "failed": 1}
    bad = summ["videos"]["empty_room"]
    assert bad["status"] == "failed" and bad["stage"] == "hmr" and "no person found" in (bad["error"] or "")
    assert bad["log"].endswith("logs/hmr/empty_room.log")
    # the browsable report, with each stage's pictures: of the videos that finished (a report of the
    # whole DAG refuses the empty room's missing pictures), named by their targets
    rep = subprocess.run(cmd + ["--report", str(tmp_path / "report.html"), str(lay.metrics_json(v)),
                                str(lay.refine_overlay(v))], cwd=REPO, capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert rep.returncode == 0, rep.stdout + rep.stderr
    html = (tmp_path / "report.html").read_text(errors="replace")
    assert all(c in html for c in ("keyframes", "refine", "evaluate"))
