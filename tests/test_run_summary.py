"""`scenemi run`'s summary: per video finished, or failed at a stage with its log; the totals."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.paths import Layout
from pipeline.run_summary import STAGES, format_summary, stages_for, summarize, write_summary
from scenemi.errors import InputError
from test_workflow import make_video

REPO = Path(__file__).resolve().parents[1]


def _touch(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")


def _artifacts(lay: Layout, video: str, upto: str | None = None) -> None:
    """Every declared output of the stages before `upto` (all stages when None)."""
    for s in STAGES:
        if s.rule == upto:
            return
        for o in s.outputs:
            _touch(getattr(lay, o)(video))


def _log(lay: Layout, stage: str, video: str, *records: tuple[str, str]) -> Path:
    path = lay.log(stage, video)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"2026-01-02 03:04:05 {lvl:<7} {stage}: {msg}\n" for lvl, msg in records))
    return path


def test_summary_of_a_results_folder_built_by_hand(tmp_path):
    res = tmp_path / "results"
    lay = Layout(res)
    _artifacts(lay, "good")
    _log(lay, "frames", "good", ("INFO", "wrote 12 frames"))
    # hmr failed: its inputs are there, its outputs are not, its log says why (then a traceback)
    _artifacts(lay, "nobody", upto="hmr")
    log = _log(lay, "hmr", "nobody", ("INFO", "pose on 12 frames"), ("ERROR", "clip.mp4: no person found"))
    with log.open("a") as f:
        f.write("Traceback (most recent call last):\n  File ...\n")
    # an error from an earlier run, then a successful rerun: finished
    _artifacts(lay, "rerun")
    _log(lay, "depth", "rerun", ("ERROR", "depth failed: RuntimeError: boom"), ("INFO", "wrote depth.npz"))
    # a rule this table does not know (added to the workflow later) whose log ends in an error
    _artifacts(lay, "later")
    _log(lay, "publish", "later", ("INFO", "uploading"), ("ERROR", "publish failed: OSError: offline"))
    # never ran: not even a frames log
    s = summarize(res, ["good", "later", "never", "nobody", "rerun"], returncode=1)

    assert s["totals"] == {"videos": 5, "finished": 2, "failed": 3}
    assert s["keep_going"] is True and s["snakemake_returncode"] == 1 and s["target"] == "all"
    v = s["videos"]
    assert v["good"] == {"status": "finished"} and v["rerun"] == {"status": "finished"}
    assert v["nobody"]["status"] == "failed" and v["nobody"]["stage"] == "hmr"
    assert v["nobody"]["log"] == os.fspath(lay.log("hmr", "nobody"))
    assert v["nobody"]["error"] == "clip.mp4: no person found"
    assert v["nobody"]["missing"] == [os.fspath(lay.landmarks("nobody")), os.fspath(lay.motion_cam("nobody")),
                                      os.fspath(lay.hmr_overlay("nobody"))]
    assert v["nobody"]["failed_stages"] == ["hmr"]  # the stages after it could not run: not blamed
    assert v["later"]["stage"] == "publish" and v["later"]["error"] == "publish failed: OSError: offline"
    assert v["later"]["log"] == os.fspath(lay.log("publish", "later"))
    assert v["never"]["stage"] == "frames" and v["never"]["log"] is None
    assert v["never"]["error"] == "did not run (no log)"

    text = format_summary(s)
    assert text.splitlines()[0] == ("5 video(s): 2 finished, 3 failed "
                                    "(--keep-going: a failed video did not stop the others)")
    assert re.search(r"nobody\s+failed at hmr: clip.mp4: no person found\n\s+log: .*logs/hmr/nobody.log", text)
    path = write_summary(s, res / "summary.json")
    assert json.loads(path.read_text()) == s

    # with a target, only its stages count: the frames are all `all_frames` asks for
    s = summarize(res, ["nobody", "never"], target="all_frames")
    assert s["stages"] == ["frames"]
    assert s["videos"]["nobody"] == {"status": "finished"} and s["videos"]["never"]["stage"] == "frames"


def test_stages_for_a_rule_are_it_and_its_ancestors_in_dag_order():
    assert [s.rule for s in stages_for("calibrate")] == ["frames", "intrinsics", "segment", "hmr", "calibrate"]
    assert [s.rule for s in stages_for(None)] == [s.rule for s in STAGES]
    seen = set()  # DAG order: every input is made by an earlier stage
    for s in STAGES:
        assert {i for i in s.inputs} <= {o for t in STAGES if t.rule in seen for o in t.outputs}, s.rule
        seen.add(s.rule)


def test_stage_table_matches_the_workflow(tmp_path):
    """STAGES is the rules' declared inputs and outputs: the DAG of the default target says so."""
    (tmp_path / "videos").mkdir()
    make_video(tmp_path / "videos" / "walk.avi", 30, 3)
    res = tmp_path / "results"
    p = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(REPO / "workflows" / "Snakefile"),
                        "--cores", "1", "--dry-run", "--forceall", "--directory", str(tmp_path),
                        "--config", f"videos={tmp_path / 'videos'}", f"results={res}"],
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "OMP_NUM_THREADS": "1"})
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    jobs, rule = {}, None
    for line in out.splitlines():
        m = re.match(r"^(?:rule|checkpoint) (\w+):$", line)
        if m:
            rule = m.group(1)
            jobs[rule] = {"input": set(), "output": set()}
        elif rule and re.match(r"^    (input|output): ", line):
            key, val = line.strip().split(": ", 1)
            jobs[rule][key] = set(val.split(", "))
    jobs = {r: j for r, j in jobs.items() if j["output"]}  # the aggregate target `all` has none
    table = {s.rule: s for s in STAGES}
    lay = Layout(res)
    assert set(jobs) == set(table), ("pipeline/run_summary.py STAGES must list the workflow's rules",
                                     sorted(set(jobs) ^ set(table)))
    for r, j in jobs.items():
        assert j["output"] == {os.fspath(getattr(lay, o)("walk")) for o in table[r].outputs}, r
        assert {os.fspath(getattr(lay, i)("walk")) for i in table[r].inputs} <= j["input"], r


def test_scenemi_run_summarizes_a_good_and_a_broken_video(tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    make_video(videos / "walk.avi", 60, 24)
    (videos / "broken.mp4").write_bytes(b"definitely not a video" * 50)
    res = tmp_path / "results"
    p = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", str(videos), "--results", str(res),
                        "--target", "all_frames"],
                       cwd=tmp_path,  # snakemake's .snakemake/ goes there
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "OMP_NUM_THREADS": "1",
                            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])})
    assert p.returncode != 0, p.stderr  # one video failed (snakemake's status) ...
    out = json.loads(p.stdout)  # stdout is the one JSON document; snakemake's output is on stderr
    assert "--cores" in out["command"] and out["command"][out["command"].index("--cores") + 1] == "all"
    assert {"--keep-going", "--rerun-incomplete"} <= set(out["command"])
    assert out["totals"] == {"videos": 2, "finished": 1, "failed": 1}
    assert out["videos"]["walk"] == {"status": "finished"}  # ... the other went through
    broken = out["videos"]["broken"]
    lay = Layout(res)
    assert broken["stage"] == "frames" and broken["log"] == os.fspath(lay.log("frames", "broken"))
    assert broken["error"] == (f"{videos / 'broken.mp4'}: cannot be opened as a video "
                               "(unreadable file or corrupt container)")
    assert json.loads((res / "summary.json").read_text())["videos"] == out["videos"]
    assert re.search(r"broken\s+failed at frames: .*cannot be opened as a video.*\n\s+log: .*frames/broken.log",
                     p.stderr)
    assert "Building DAG of jobs" in p.stderr  # snakemake's progress is shown


def test_stature_from_furniture_reruns_the_videos_whose_furniture_disagrees(tmp_path, monkeypatch):
    """`scenemi run --stature-from-furniture`: a first pass up to the objects; a video whose
    catalogue furniture fits at 1.08 times its real size gets the stature that agrees with it in
    a config file for the second pass; one whose furniture fits at its size, or that has no
    evidence, keeps the world's own scale."""
    from pipeline import cli

    videos = tmp_path / "videos"
    videos.mkdir()
    for name in ("walk", "still", "bare"):
        make_video(videos / f"{name}.avi", 6, 24)
    res = tmp_path / "results"
    lay = Layout(res)
    # meta.world_scale as stages.objects.stage.scale_evidence writes it
    from stages.objects.stage import scale_evidence

    def ev(*scales):
        return scale_evidence([{"source": "catalogue", "scale": k, "label_source": "objectron", "mask_iou": 0.9}
                               for k in scales], 1.62, (0.7, 1.4))
    evidence = {"walk": ev(1.07, 1.08, 1.09), "still": ev(1.0, 1.02), "bare": ev()}
    calls = []

    def snakemake(cmd, stdout=None):
        calls.append(cmd)
        if "all_objects" in cmd:            # the first pass leaves each video's objects.json
            for v, ev in evidence.items():
                p = lay.objects_json(v)
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(json.dumps({"objects": [], "meta": {"world_scale": ev}}))
        return 0
    monkeypatch.setattr(subprocess, "call", snakemake)
    out = cli._run(_args(cli, videos, res, ["--stature-from-furniture"]))
    assert len(calls) == 2 and "all_objects" in calls[0] and "all_objects" not in calls[1]
    second = calls[1]
    cfg = Path(second[second.index("--configfile") + 1])
    assert second.index("--configfile") < second.index("--config")
    assert json.loads(cfg.read_text()) == {"subject_height_m": {"walk": 1.5}}
    assert out["statures_from_furniture"] == {"walk": {"subject_height_m": 1.5, "median_scale": 1.08, "objects": 3,
                                                       "body_height_m": 1.62}}
    # a stature of the user's own and this option contradict each other
    with pytest.raises(InputError, match="subject_height_m"):
        cli._run(_args(cli, videos, res, ["--stature-from-furniture"], ["--config", "subject_height_m=1.7"]))


def _args(cli, videos, res, flags, snakemake_args=()):
    args = cli.build_parser().parse_args(["run", str(videos), "--results", str(res), *flags])
    args.snakemake_args = list(snakemake_args)
    return args
