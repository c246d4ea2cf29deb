"""The workflow skeleton: artifact layout, video discovery, and the Snakefile end to end."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.paths import Layout, discover_videos, sanitize_name
from scenemi.errors import InputError

REPO = Path(__file__).parents[1]


# -- pipeline.paths -----------------------------------------------------------------------

def test_layout_paths_and_patterns():
    lay = Layout("res")
    assert lay.video_json("clip") == Path("res/clip/frames/video.json")
    assert lay.frames_dir("clip") == Path("res/clip/frames")
    assert lay.frame("clip", 7) == Path("res/clip/frames/000007.jpg")
    assert lay.camera_json("clip") == Path("res/clip/camera/camera.json")
    assert lay.motion_raw("clip") == Path("res/clip/hmr/motion_raw.npz")
    assert lay.motion_refined("clip") == Path("res/clip/refine/motion.npz")
    assert lay.keyframes("clip") == Path("res/clip/keyframes/keyframes.npz")
    assert lay.metrics_json("clip") == Path("res/clip/eval/metrics.json")
    for name in ("segment_dir", "depth_dir", "objects_dir", "scene_dir"):
        assert getattr(lay, name)("clip").parent == Path("res/clip")
    assert lay.log("frames", "clip") == Path("res/logs/frames/clip.log")
    assert lay.benchmark("frames", "clip") == Path("res/benchmarks/frames/clip.tsv")
    assert lay.pattern("video_json") == "res/{video}/frames/video.json"
    assert lay.pattern("log", stage="frames") == "res/logs/frames/{video}.log"
    assert lay.pattern("benchmark", stage="depth") == "res/benchmarks/depth/{video}.tsv"
    for name in Layout.ARTIFACTS:
        assert "{video}" in lay.pattern(name)
    with pytest.raises(KeyError):
        lay.pattern("nonsense")
    with pytest.raises(ValueError):
        lay.video_json("../escape")


def test_discover_videos(tmp_path):
    v = tmp_path / "videos"
    v.mkdir()
    for name in ("b clip.MP4", "a.avi", "clip.mov", "clip.mkv", "notes.txt", ".hidden.mp4", "logs.mp4"):
        (v / name).write_bytes(b"x")
    (v / "shots").mkdir()
    cv2.imwrite(str(v / "shots" / "0001.jpg"), np.zeros((4, 4, 3), np.uint8))
    (v / "MPH1Library_00034_01" / "Color").mkdir(parents=True)
    cv2.imwrite(str(v / "MPH1Library_00034_01" / "Color" / "f.jpg"), np.zeros((4, 4, 3), np.uint8))
    (v / "empty_dir").mkdir()
    found = discover_videos(v)
    assert list(found) == sorted(found)
    assert found == {
        "MPH1Library_00034_01": v / "MPH1Library_00034_01" / "Color",
        "a": v / "a.avi",
        "b_clip": v / "b clip.MP4",
        "clip_mkv": v / "clip.mkv",
        "clip_mov": v / "clip.mov",
        "logs_video": v / "logs.mp4",  # would collide with <results>/logs/
        "shots": v / "shots",
    }
    assert sanitize_name("..weird  name!") == "weird_name"


def test_discover_videos_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        discover_videos(tmp_path / "missing")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="holds no videos"):
        discover_videos(tmp_path)
    cv2.imwrite(str(tmp_path / "0001.jpg"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="sub-folder"):
        discover_videos(tmp_path)


# -- the Snakefile, end to end -------------------------------------------------------------

def make_video(path, fps, n):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (48, 32))
    for i in range(n):
        w.write(np.full((32, 48, 3), (i * 9) % 256, np.uint8))
    w.release()


def snakemake(tmp_path, *extra, config=()):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "workflows" / "Snakefile"),
           "--cores", "1", "--keep-going", "--directory", str(tmp_path),  # .snakemake/ goes there
           *extra,
           "--config", f"videos={tmp_path / 'videos'}", f"results={tmp_path / 'results'}", *config]
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120, env=env)


def test_workflow_end_to_end(tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    make_video(videos / "walk.avi", 60, 24)   # -> 12 frames at 30 fps
    make_video(videos / "slow.avi", 10, 6)    # keeps its 6 frames at 10 fps
    (videos / "broken.mp4").write_bytes(b"definitely not a video" * 50)
    res = tmp_path / "results"
    lay = Layout(res)

    t0 = time.time()
    p = snakemake(tmp_path, "all_frames")  # these clips hold no person: only the frames stage
    first = time.time() - t0
    out = p.stdout + p.stderr
    assert p.returncode != 0, out  # one video failed ...
    for video, n, fps in (("walk", 12, 30), ("slow", 6, 10)):  # ... the others went through
        rec = json.loads(lay.video_json(video).read_text())
        assert (rec["n_frames"], rec["fps"]) == (n, fps), out
        assert len(list(lay.frames_dir(video).glob("0*.jpg"))) == n
        assert (lay.frames_dir(video) / "preview.jpg").is_file()
        assert "wrote" in lay.log("frames", video).read_text()
        bench = lay.benchmark("frames", video).read_text().splitlines()
        assert bench[0].split("\t")[0] == "s" and len(bench) == 2
    log = lay.log("frames", "broken").read_text()
    assert "broken.mp4: cannot be opened as a video" in log
    assert not (res / "broken").exists() or not any(p.is_file() for p in (res / "broken").rglob("*"))
    assert not any(n.startswith(".") for n in os.listdir(res / "walk"))  # no temporary folders

    (videos / "broken.mp4").unlink()  # the user removes the bad file: nothing left to do
    p = snakemake(tmp_path, "all_frames")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Nothing to be done" in p.stdout + p.stderr
    assert not (REPO / ".snakemake").exists() or (REPO / ".snakemake").stat().st_mtime < t0
    print(f"first run {first:.1f} s")


def test_workflow_bad_config_is_explained(tmp_path):
    (tmp_path / "videos").mkdir()
    make_video(tmp_path / "videos" / "a.avi", 30, 3)
    p = snakemake(tmp_path, "-n", config=["fsp=30"])
    assert p.returncode != 0
    assert "unknown config key 'fsp' (did you mean 'fps'?)" in p.stdout + p.stderr


def test_workflow_stature_config_is_checked_against_the_videos(tmp_path):
    (tmp_path / "videos").mkdir()
    make_video(tmp_path / "videos" / "a.avi", 30, 3)
    extra = tmp_path / "stature.yaml"
    extra.write_text("subject_height_m: {b: 1.7}\n")
    p = snakemake(tmp_path, "-n", "--configfile", str(extra))
    assert p.returncode != 0
    assert "'subject_height_m' names videos that are not among the inputs: b (inputs: a)" in p.stdout + p.stderr
    p = snakemake(tmp_path, "-n", config=["subject_height_m=170"])
    assert p.returncode != 0 and "170 is greater than the maximum of 2.5" in p.stdout + p.stderr
    extra.write_text("subject_height_m: {a: 1.7}\n")
    p = snakemake(tmp_path, "-n", "--configfile", str(extra))
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_whole_dag_dry_runs_for_a_folder_of_two_videos(tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    make_video(videos / "one.avi", 30, 6)
    make_video(videos / "two.avi", 30, 6)
    p = snakemake(tmp_path, "-n")
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    # every stage of the DAG, once per video (the job-count table of the dry run)
    for rule in ("frames", "segment", "intrinsics", "hmr", "calibrate", "raw_motion", "detect", "depth", "objects",
                 "assemble", "keyframes", "refine", "evaluate"):
        jobs = [ln for ln in out.splitlines() if ln.strip().startswith(rule + " ") or ln.strip() == rule]
        assert any(ln.split()[-1] == "2" for ln in jobs if len(ln.split()) == 2), (rule, out)
    assert "checkpoint" in out
