"""What a workflow run left behind, per video: finished, or failed and at which stage, with its log.

``scenemi run`` calls :func:`summarize` after Snakemake ends and writes the result to
``<results>/summary.json``. The summary reads only files (it needs no Snakemake state), so it
is the same after a run, a cluster run or a rerun:

- a video is **finished** when every declared output of the stages its target needs exists;
- otherwise it **failed** at the first stage (in DAG order) whose outputs are missing while its
  inputs exist, i.e. the stage that could run and produced nothing; its log
  ``<results>/logs/<stage>/<video>.log`` says why (its last ERROR record is quoted);
- a stage not in :data:`STAGES` whose log *ends* in an error also counts (a rule added to the
  workflow before this table learnt about it still shows up).

Paths come from :class:`pipeline.paths.Layout`; :data:`STAGES` mirrors the rules' declared
inputs and outputs in workflows/rules/ (tests/test_run_summary.py checks it against the DAG).
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from pipeline.paths import Layout


@dataclass(frozen=True)
class Stage:
    """One rule: the Layout artifacts it reads (besides the video) and the ones it declares."""

    rule: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


#: The rules of the workflow in DAG order (a topological order of workflows/rules/*.smk).
STAGES: tuple[Stage, ...] = (
    Stage("frames", (), ("video_json",)),
    Stage("intrinsics", ("video_json",), ("intrinsics_json",)),
    Stage("segment", ("video_json",), ("segment_json",)),
    Stage("hmr", ("video_json", "intrinsics_json", "segment_json"), ("landmarks", "motion_cam", "hmr_overlay")),
    Stage("calibrate", ("video_json", "segment_json", "landmarks", "intrinsics_json"),
          ("camera_json", "floor_plot", "camera_motion_plot")),
    Stage("raw_motion", ("motion_cam", "camera_json", "video_json"), ("motion_raw", "motion_raw_bvh", "raw_world_plot")),
    Stage("detect", ("segment_json", "camera_json", "motion_raw"), ("detect_json",)),
    Stage("depth", ("detect_json", "camera_json", "motion_raw", "segment_json"), ("depth_npz", "depth_png")),
    Stage("objects", ("detect_json", "depth_npz", "camera_json", "motion_raw", "segment_json"), ("objects_json",)),
    Stage("assemble", ("objects_json", "camera_json", "motion_raw", "segment_json"),
          ("scene_json", "scene_sdf", "scene_glb", "scene_preview")),
    Stage("keyframes", ("motion_raw", "landmarks"), ("keyframes", "keyframes_plot")),
    Stage("refine", ("keyframes", "scene_sdf", "scene_glb", "motion_raw", "video_json", "camera_json"),
          ("motion_refined", "motion_refined_bvh", "refine_overlay", "refine_render")),
    Stage("evaluate", ("motion_raw", "motion_refined", "keyframes", "scene_sdf", "scene_glb"),
          ("metrics_json", "metrics_plot", "viewer_html", "hsi_glb")),
)
_BY_RULE = {s.rule: s for s in STAGES}
#: Aggregate targets of the Snakefile -> the artifacts they ask for (the default `all`: everything).
TARGET_ARTIFACTS: dict[str, tuple[str, ...]] = {"all_frames": ("video_json",)}

# A log record starts as pipeline.logging.LOG_FORMAT writes it: "YYYY-mm-dd HH:MM:SS LEVEL name: message"
# (the name is the stage's logger, left out of the message quoted).
_RECORD = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d (\w+)\s+(?:[\w.-]+: )?(.*)$")


def stages_for(target: str | None) -> list[Stage]:
    """The stages ``target`` needs, in DAG order: a rule of :data:`STAGES` and what it depends on,
    an aggregate target of :data:`TARGET_ARTIFACTS`, or (None, ``all``, anything else) every stage."""
    if target in TARGET_ARTIFACTS:
        wanted = set(TARGET_ARTIFACTS[target])
        roots = [s for s in STAGES if wanted & set(s.outputs)]
    elif target in _BY_RULE:
        roots = [_BY_RULE[target]]
    else:
        return list(STAGES)
    producer = {out: s for s in STAGES for out in s.outputs}
    needed, todo = set(), list(roots)
    while todo:
        s = todo.pop()
        if s.rule not in needed:
            needed.add(s.rule)
            todo.extend(producer[i] for i in s.inputs if i in producer)
    return [s for s in STAGES if s.rule in needed]


def _log_records(path: Path) -> list[tuple[str, str]]:
    """(level, message) of each record of a stage log; lines without a timestamp (tracebacks)
    belong to the record before them and are left out."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    return [(m.group(1), m.group(2)) for m in map(_RECORD.match, text.splitlines()) if m]


def _last_error(records: list[tuple[str, str]]) -> str | None:
    for level, msg in reversed(records):
        if level in ("ERROR", "CRITICAL"):
            return msg
    return None


def video_status(layout: Layout, video: str, stages: list[Stage]) -> dict:
    """One video's entry of the summary (see the module docstring)."""
    def exists(name: str) -> bool:
        return getattr(layout, name)(video).exists()

    failed = []
    for s in stages:
        missing = [os.fspath(getattr(layout, o)(video)) for o in s.outputs if not exists(o)]
        if missing and all(exists(i) for i in s.inputs):
            failed.append((s.rule, missing))
    known = {s.rule for s in STAGES}
    logs_dir = layout.results / "logs"
    # rules this table does not know: their log ending in an error is the only sign
    for stage_dir in sorted(logs_dir.iterdir()) if logs_dir.is_dir() else ():
        if stage_dir.name not in known and (stage_dir / f"{video}.log").is_file():
            records = _log_records(stage_dir / f"{video}.log")
            if records and records[-1][0] in ("ERROR", "CRITICAL"):
                failed.append((stage_dir.name, []))
    if not failed:
        return {"status": "finished"}
    stage, missing = failed[0]
    log = layout.log(stage, video)
    error = _last_error(_log_records(log)) if log.is_file() else None
    return {"status": "failed", "stage": stage,
            "log": os.fspath(log) if log.is_file() else None,
            "error": error if error is not None else ("did not run (no log)" if not log.is_file() else None),
            "missing": missing, "failed_stages": [f for f, _ in failed]}


def summarize(results: str | os.PathLike, videos: list[str], target: str | None = None,
              returncode: int | None = None) -> dict:
    """The run's summary: per video its status, and the totals. JSON-ready."""
    layout = Layout(results)
    stages = stages_for(target)
    per_video = {v: video_status(layout, v, stages) for v in videos}
    finished = sum(r["status"] == "finished" for r in per_video.values())
    return {
        "results": os.fspath(results),
        "target": target or "all",
        "stages": [s.rule for s in stages],
        "snakemake_returncode": returncode,
        "keep_going": True,  # scenemi run always passes --keep-going: one failure stops no other video
        "totals": {"videos": len(per_video), "finished": finished, "failed": len(per_video) - finished},
        "videos": per_video,
    }


def write_summary(summary: dict, path: str | os.PathLike) -> Path:
    """Write the summary as JSON (atomically: a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def format_summary(summary: dict) -> str:
    """The summary for people: one line per video, the failed ones with their stage and log."""
    t = summary["totals"]
    lines = [f"{t['videos']} video(s): {t['finished']} finished, {t['failed']} failed"
             + (" (--keep-going: a failed video did not stop the others)" if t["failed"] else "")]
    width = max((len(v) for v in summary["videos"]), default=0)
    for video, r in summary["videos"].items():
        if r["status"] == "finished":
            lines.append(f"  {video:<{width}}  finished")
        else:
            lines.append(f"  {video:<{width}}  failed at {r['stage']}" + (f": {r['error']}" if r["error"] else ""))
            if r["log"]:
                lines.append(f"  {'':<{width}}  log: {r['log']}")
    return "\n".join(lines)
