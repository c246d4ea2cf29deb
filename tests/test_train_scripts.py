"""The training scripts end to end on a tiny corpus: scripts/mocap_root.py lays out the 4x root
(the sample's clips keep their ids), scripts/train_gpu.sh trains a chunk on a time budget and a
second call resumes it (run on the CPU here with DEVICE=cpu and the tiny network)."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
MOCAP = REPO / "tests" / "fixtures" / "mocap"


def test_mocap_root_links_only_the_clips_beside_the_sample(tmp_path):
    src = tmp_path / "shared"
    for d in ("bandai-namco/dataset-1", "bandai-namco/dataset-2-sample", "cmu", "hdm05"):
        (src / d).mkdir(parents=True)
    shutil.copy(MOCAP / "bandai_walk_excerpt.bvh", src / "bandai-namco/dataset-2-sample/dataset-2_walk_normal_001.bvh")
    full = tmp_path / "full" / "data"
    full.mkdir(parents=True)
    for name in ("dataset-2_walk_normal_001.bvh", "dataset-2_walk_normal_002.bvh", "dataset-2_run_active_001.bvh"):
        shutil.copy(MOCAP / "bandai_walk_excerpt.bvh", full / name)
    p = subprocess.run([sys.executable, "scripts/mocap_root.py", str(src), str(tmp_path / "full"), str(tmp_path / "root")],
                       cwd=REPO, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert sorted(os.listdir(tmp_path / "root/bandai-namco/dataset-2")) == ["dataset-2_run_active_001.bvh",
                                                                           "dataset-2_walk_normal_002.bvh"]
    assert (tmp_path / "root/bandai-namco/dataset-2-sample/dataset-2_walk_normal_001.bvh").is_file()
    p = subprocess.run([sys.executable, "scripts/mocap_root.py", str(src), str(tmp_path / "nothing"), str(tmp_path / "r2")],
                       cwd=REPO, capture_output=True, text=True)
    assert p.returncode == 2 and "no .bvh under" in p.stderr


def test_train_gpu_script_trains_a_chunk_and_resumes_it(tmp_path):
    root = tmp_path / "mocap"
    (root / "bandai-namco" / "dataset-1").mkdir(parents=True)
    shutil.copy(MOCAP / "bandai_walk_normal_125.bvh", root / "bandai-namco/dataset-1/dataset-1_walk_normal_002.bvh")
    out = tmp_path / "run"
    env = {**os.environ, "DEVICE": "cpu", "PYTHON": sys.executable}
    cmd = ["bash", "scripts/train_gpu.sh", str(root), "-", str(out), "0", "tiny", "2"]
    for step in (1, 2):          # a zero-minute chunk stops after one step; the second call resumes
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr + (out / "train.log").read_text()
        ck = torch.load(out / "checkpoint.pt", weights_only=True)
        assert ck["step"] == step and ck["train_config"]["aug_speed_max"] == 1.25
    assert (out / "model.safetensors").is_file()
    assert json.loads((out / "corpus" / "corpus.json").read_text())["totals"]["splits"]["train"]["windows"] == 4   # 0 and the tail, mirrored
