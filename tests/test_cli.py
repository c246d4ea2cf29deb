import json
import subprocess
import sys
from pathlib import Path

import trimesh

from pipeline.cli import main
from scenemi.core.motion import load_motion

MOCAP = Path(__file__).parent / "fixtures" / "mocap"


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_convert_bvh_to_npz_and_bvh(tmp_path, capsys):
    code, out, _ = run_cli(["convert", MOCAP / "bandai_walk_excerpt.bvh", tmp_path / "m.npz"], capsys)
    assert code == 0
    info = json.loads(out)
    assert info["frames"] == 40 and info["source_skeleton"] == "bandai"
    m = load_motion(tmp_path / "m.npz")
    code, _, _ = run_cli(["convert", tmp_path / "m.npz", tmp_path / "m.bvh"], capsys)
    assert code == 0 and (tmp_path / "m.bvh").read_text().startswith("HIERARCHY")
    assert m.joints.shape == (40, 22, 3)


def test_convert_amc_needs_asf(tmp_path, capsys):
    amc = MOCAP / "hdm05_bd_squat1Reps_001_120_excerpt.amc"
    code, _, err = run_cli(["convert", amc, tmp_path / "m.npz"], capsys)
    assert code == 2 and "--asf" in err and not (tmp_path / "m.npz").exists()
    code, out, _ = run_cli(["convert", amc, tmp_path / "m.npz", "--asf", MOCAP / "hdm05_bd.asf"], capsys)
    assert code == 0 and json.loads(out)["frames"] == 30


def test_metrics_json_with_reference_keyframes_and_scene(tmp_path, capsys):
    run_cli(["convert", MOCAP / "cmu_01_01_excerpt.bvh", tmp_path / "m.npz"], capsys)
    # a box the standing subject is inside of: every frame collides
    m = load_motion(tmp_path / "m.npz")
    c = m.joints[:, 0].mean(0)
    box = trimesh.creation.box(extents=(3, 3, 3))
    box.apply_translation(c)
    box.export(tmp_path / "box.ply")
    code, out, _ = run_cli(["metrics", tmp_path / "m.npz", "--reference", tmp_path / "m.npz",
                            "--keyframes", "10", "--scene", tmp_path / "box.ply"], capsys)
    assert code == 0
    res = json.loads(out)
    assert res["mpje_all"] == 0.0 and res["mpje_key"] == 0.0
    assert res["collision_frame_ratio"] == 1.0 and res["penetration_max"] > 0.5
    assert 0.0 <= res["foot_skating"] <= 1.0 and res["accel"] > 0


def test_bad_input_is_one_clear_line(tmp_path, capsys):
    bad = tmp_path / "cut.bvh"
    text = (MOCAP / "bandai_walk_excerpt.bvh").read_text()
    bad.write_text(text[: len(text) // 2])
    code, out, err = run_cli(["convert", bad, tmp_path / "o.npz"], capsys)
    assert code == 2 and "cut.bvh" in err and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()


def test_console_script_is_installed():
    exe = Path(sys.executable).parent / "scenemi"
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "convert" in r.stdout and "metrics" in r.stdout


def test_run_needs_a_folder(tmp_path, capsys):
    code, _, err = run_cli(["run", tmp_path / "nope"], capsys)
    assert code == 2 and "no such folder of videos" in err
