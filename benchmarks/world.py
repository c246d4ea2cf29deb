"""World-frame accuracy of the front end on clips with ground truth (WHAM / GVHMR metrics).

    python benchmarks/world.py [--clips NAME|GLOB ...] [--results DIR] [--skip-run] [--true-camera]
                               [--known-stature] [--truth DIR] [--label L] [--json OUT] [--cores 2]
    python benchmarks/world.py --compare A.json B.json [C.json ...]

Runs the workflow (frames -> segment -> intrinsics -> hmr -> calibrate -> raw_motion, one
Snakemake call with --keep-going) on the clips, then compares every clip's
``<results>/<clip>/hmr/motion_raw.npz`` and ``camera/camera.json`` with its truth in ``--truth``
(default ``samples/ground_truth/``): ``<clip>.camera.json`` (``cam2world`` one 4x4 for a static
camera, else one per video frame; ``camera_height``; ``camera_path.kind``) and, where it exists,
``<clip>.motion.npz`` (the true motion, world z up, floor z = 0, frame i = video frame i).

Clips: by default every video of ``samples/videos/`` and ``samples/world/`` that has a
``<clip>.camera.json`` truth; ``--clips`` takes names, globs over those names, or video paths.

Per clip (``scenemi.core.metrics`` has the definitions; the estimated world differs from the true one
by a rigid transform, which each metric aligns away as it says):

* ``rte_pct``: RTE, % of the true root path length (WHAM); ``w_mpjpe100_m``, ``wa_mpjpe100_m``:
  W-MPJPE100 / WA-MPJPE100 (m; similarity fits as WHAM / GVHMR's code, the rigid fits in the
  ``*_rigid_m`` keys of the JSON); ``path_length_ratio``: 0.5 s-smoothed root path, estimate /
  truth; these need the true motion;
* ``camera_height_err_m``: camera.json ``camera_height`` minus the truth's (signed);
* ``cam_rot_err_median_deg`` / ``_max_deg``: per-frame angle between the estimated and true camera
  rotations relative to frame 0, when the true camera moves (a static estimate counts as no
  rotation);
* ``head_above_toes``, ``foot_skating``, ``jerk`` (m/s^3) of the raw motion; ``camera_model``
  (camera.json ``method.motion``); ``calibrate_s`` (the calibrate rule's benchmark file).

``--known-stature`` gives the workflow each subject's true stature (``subject_height_m``, the true
motion's ``Skeleton.height()``), as a user who knows it would: the metric scale then comes from it
instead of BlazePose's size. Give it its own ``--results`` so both runs stay.

``--true-camera`` adds a second row per clip: the truth's cam2world written into a copy of
camera.json (``<results>/<clip>/true_camera/camera.json``) and raw_motion rerun on it
(``true_camera/motion_raw.npz``), i.e. what the same pose estimate gives with a perfect camera.
For a static camera the two worlds differ by one rigid transform, so RTE, W-MPJPE, WA-MPJPE and
the path ratio are the same in both rows; only a moving camera's error shows in them.

The workflow's results go to ``--results`` (default ``benchmarks/out/world/``, kept, so
``--skip-run`` can evaluate them again); its Snakemake output to
``<results>/world_benchmark.snakemake.log``.

Prints a Markdown table (a failed clip shows the error line of its log); ``--json OUT`` writes
the rows; ``--compare`` prints the rows of several such files (each run under its ``--label``)
in one table, clip by clip.
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.formats import read_rule_seconds  # noqa: E402
from pipeline.paths import Layout  # noqa: E402
from scenemi.core import metrics as M  # noqa: E402
from scenemi.errors import InputError  # noqa: E402

SNAKEFILE = REPO / "workflows" / "Snakefile"
CLIP_GLOBS = ("samples/videos/*", "samples/world/*")
TRUTH = REPO / "samples" / "ground_truth"
DEFAULT_RESULTS = REPO / "benchmarks" / "out" / "world"
STAGES = ("frames", "segment", "intrinsics", "hmr", "calibrate", "raw_motion")
VIDEO_EXT = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")

# (JSON key, table header, format)
COLUMNS = (
    ("rte_pct", "RTE %", "{:.1f}"),
    ("w_mpjpe100_m", "W-MPJPE100 m", "{:.3f}"),
    ("wa_mpjpe100_m", "WA-MPJPE100 m", "{:.3f}"),
    ("camera_height_err_m", "cam height err m", "{:+.3f}"),
    ("head_above_toes", "head>toes", "{:.2f}"),
    ("path_length_ratio", "path est/true", "{:.2f}"),
    ("cam_rot_err_median_deg", "cam rot med deg", "{:.2f}"),
    ("cam_rot_err_max_deg", "cam rot max deg", "{:.2f}"),
    ("foot_skating", "foot skating", "{:.3f}"),
    ("jerk", "jerk m/s^3", "{:.0f}"),
    ("camera_model", "camera model", "{}"),
    ("calibrate_s", "calibrate s", "{:.1f}"),
)


# ------------------------------------------------------------------------------ clips
def candidate_clips(truth: Path) -> dict[str, Path]:
    """{name: video} for the sample videos that have a truth camera."""
    out: dict[str, Path] = {}
    for pattern in CLIP_GLOBS:
        for p in sorted(REPO.glob(pattern)):
            if p.suffix.lower() in VIDEO_EXT and (truth / f"{p.stem}.camera.json").is_file():
                out.setdefault(p.stem, p)
    return out


def select_clips(tokens: list[str] | None, truth: Path) -> dict[str, Path]:
    cands = candidate_clips(truth)
    if not tokens:
        return cands
    out: dict[str, Path] = {}
    for tok in tokens:
        p = Path(tok)
        if p.is_file():
            out[p.stem] = p
            continue
        hits = {n: v for n, v in cands.items()
                if fnmatch.fnmatch(n, tok) or fnmatch.fnmatch(str(v.relative_to(REPO)), tok)}
        if not hits:
            raise SystemExit(f"world.py: error: no clip matches {tok!r} "
                             f"(clips with a truth: {', '.join(cands) or 'none'})")
        out.update(hits)
    return out


# ------------------------------------------------------------------------------ workflow
def true_statures(clips: dict[str, Path], truth: Path) -> dict[str, float]:
    """{clip: stature (m)} of the true motions' skeletons (Skeleton.height), for the clips that
    have one."""
    from scenemi.core.motion import load_motion

    return {name: round(float(load_motion(truth / f"{name}.motion.npz").skeleton.height()), 4)
            for name in clips if (truth / f"{name}.motion.npz").is_file()}


def run_workflow(clips: dict[str, Path], results: Path, cores: int,
                 statures: dict[str, float] | None = None, front_end_only: bool = True) -> dict:
    """One Snakemake call over all clips (--keep-going); a folder of links to the clips is the
    workflow's videos folder. Its output goes to <results>/world_benchmark.snakemake.log.
    ``statures``: the workflow's ``subject_height_m`` (written to <results>/known_stature.yaml).
    ``front_end_only``: build each clip's raw motion only (frames -> raw_motion); False builds the
    workflow's default target, the whole pipeline (benchmarks/end_to_end.py)."""
    videos = results / "_videos"                  # not a valid video name: never a clip's folder
    videos.mkdir(parents=True, exist_ok=True)
    want = {f"{name}{src.suffix.lower()}": os.path.relpath(src.resolve(), videos) for name, src in clips.items()}
    for old in videos.iterdir():                  # links of other runs go; unchanged ones stay
        if old.name not in want or not old.is_symlink() or os.readlink(old) != want[old.name]:
            old.unlink()
    for name, target in want.items():
        if not (videos / name).is_symlink():
            (videos / name).symlink_to(target)
    # the front end only (the workflow's default target is the whole pipeline, scene and refine too)
    targets = [str(Layout(results).motion_raw(name)) for name in clips] if front_end_only else []
    cmd = [sys.executable, "-m", "snakemake", "-s", str(SNAKEFILE), "--cores", str(cores), "--keep-going",
           "--rerun-incomplete", "--directory", str(results), "--config", f"videos={videos}", f"results={results}"]
    if statures:
        import yaml

        extra = results / "known_stature.yaml"
        extra.write_text(yaml.safe_dump({"subject_height_m": statures}))
        cmd[cmd.index("--config"):cmd.index("--config")] = ["--configfile", str(extra)]
    if targets:
        cmd += ["--", *targets]
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t
    (results / "world_benchmark.snakemake.log").write_text(p.stdout + p.stderr)
    tail = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.strip()]
    return {"returncode": p.returncode, "wall_s": round(wall, 1), "last_line": tail[-1] if tail else ""}


def error_line(results: Path, clip: str) -> str:
    """The error of the last stage that left a log for this clip (stages after a failure do not
    run): its last ERROR line, else its last line, without the time stamp."""
    for stage in reversed(STAGES):
        log = Layout(results).log(stage, clip)
        if log.is_file():
            lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            errs = [ln for ln in lines if " ERROR " in ln or "Error" in ln]
            line = re.sub(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\s+", "", (errs or lines or ["(empty log)"])[-1])
            return f"{stage}: {re.sub(r'  +', ' ', line)}"
    return "no results and no stage log (not run?)"


# ------------------------------------------------------------------------------ truth
def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(path, f"not a readable JSON file ({e})") from None


def cam_stack(cam2world) -> np.ndarray:
    """(T, 4, 4) from one 4x4 or a list of them."""
    m = np.asarray(cam2world, dtype=np.float64)
    return m[None] if m.shape == (4, 4) else m


def truth_camera_kind(cam: dict) -> str:
    kind = (cam.get("camera_path") or {}).get("kind")
    if kind:
        return str(kind)
    return "static" if cam_stack(cam["cam2world"]).shape[0] == 1 or cam.get("static") else "moving"


def source_indices(video: dict) -> np.ndarray:
    """Index in the source video of every extracted frame."""
    idx = video.get("source_frame_indices")
    if idx is not None and len(idx) == video["n_frames"]:
        return np.asarray(idx, dtype=np.int64)
    fps = video.get("source_fps") or video["fps"]
    return np.rint(np.asarray(video["frame_times"]) * fps).astype(np.int64)


def grid_source_indices(video: dict, motion) -> np.ndarray:
    """Source video frame of every frame of a raw motion (on the 30 fps grid from the first
    extracted frame; the same frames as the extracted ones when no tick was inserted)."""
    if len(motion) == video["n_frames"] and "source_ticks" not in motion.meta:
        return source_indices(video)
    fps = video.get("source_fps") or video["fps"]
    t = video["frame_times"][0] + np.arange(len(motion)) / motion.fps
    return np.rint(t * fps).astype(np.int64)


def truth_cam_per_frame(truth_cam: dict, video: dict) -> np.ndarray:
    """(n_frames, 4, 4) truth camera->world of every extracted frame (one, repeated, if static)."""
    C = cam_stack(truth_cam["cam2world"])
    if len(C) == 1:
        return np.repeat(C, video["n_frames"], 0)
    idx = source_indices(video)
    if idx.max() >= len(C):
        raise InputError(None, f"the truth camera has {len(C)} frames, the video needs frame {idx.max()}")
    return C[idx]


# ------------------------------------------------------------------------------ evaluation
def _r(x, nd=4):
    return None if x is None else round(float(x), nd)


def calibrate_seconds(results: Path, clip: str):
    return read_rule_seconds(Layout(results).benchmark("calibrate", clip))


def evaluate(clip: str, motion_npz: Path, camera_json: Path, video_json: Path, truth: Path,
             results: Path, camera: str = "estimated") -> dict:
    """One table row: the raw motion and camera of a clip against its truth."""
    from pipeline.formats import read_video_json
    from scenemi.core.motion import load_motion

    row: dict = {"clip": clip, "camera": camera, "status": "ok", "error": None}
    video = read_video_json(video_json)
    est = load_motion(motion_npz)
    cam = read_json(camera_json)
    tcam = read_json(truth / f"{clip}.camera.json")
    J, v = est.joints, np.asarray(est.valid, bool)
    row.update(frames=len(est), valid_frames=int(v.sum()), truth_camera=truth_camera_kind(tcam))

    # camera
    row["camera_model"] = ("ground_truth" if camera == "true" else (cam.get("method") or {}).get("motion"))
    row["calibrate_s"] = None if camera == "true" else _r(calibrate_seconds(results, clip), 2)
    row["camera_height_m"] = _r(cam.get("camera_height"))
    row["camera_height_err_m"] = _r(M.camera_height_error(cam["camera_height"], tcam["camera_height"])) \
        if cam.get("camera_height") is not None else None
    row["cam_rot_err_median_deg"] = row["cam_rot_err_max_deg"] = None
    T_true = truth_cam_per_frame(tcam, video)
    if len(cam_stack(tcam["cam2world"])) > 1:                       # the true camera moves
        E = cam_stack(cam["cam2world"])
        err = M.camera_rotation_error_deg(E if len(E) > 1 else E[0], T_true)
        row["cam_rot_err_median_deg"] = _r(np.median(err), 3)
        row["cam_rot_err_max_deg"] = _r(err.max(), 3)

    # the raw motion on its own
    fs = jk = hat = None
    try:
        fs = M.foot_skating(J, est.fps, valid=v)
        jk = M.jerk(J, est.fps, valid=v)
        hat = M.head_above_toes(J, valid=v)
    except InputError:
        pass
    row.update(foot_skating=_r(fs), jerk=_r(jk, 1), head_above_toes=_r(hat))

    # against the true motion
    keys = ("rte_pct", "w_mpjpe100_m", "wa_mpjpe100_m", "w_mpjpe100_rigid_m", "wa_mpjpe100_rigid_m",
            "path_length_ratio", "true_path_m", "est_path_m")
    row.update({k: None for k in keys})
    row["truth_motion"] = (truth / f"{clip}.motion.npz").is_file()
    if row["truth_motion"]:
        true = load_motion(truth / f"{clip}.motion.npz")
        idx = grid_source_indices(video, est)
        inside = (idx >= 0) & (idx < len(true))
        vv = v & inside
        vv[inside] &= np.asarray(true.valid, bool)[idx[inside]]
        G = np.zeros_like(J)
        G[inside] = true.joints[idx[inside]]
        row["compared_frames"] = int(vv.sum())
        if vv.sum() >= 2:
            w = M.compute_world_metrics(J, G, est.fps, valid=vv)
            row["rte_pct"], row["w_mpjpe100_m"], row["wa_mpjpe100_m"] = w["rte"], w["w_mpjpe100"], w["wa_mpjpe100"]
            row["path_length_ratio"] = w["path_length_ratio"]
            for key, f in (("w_mpjpe100_rigid_m", M.w_mpjpe), ("wa_mpjpe100_rigid_m", M.wa_mpjpe)):
                row[key] = f(J, G, valid=vv, with_scale=False)
            row["true_path_m"] = M.path_length(G[:, 0], est.fps, valid=vv)
            row["est_path_m"] = M.path_length(J[:, 0], est.fps, valid=vv)
            row["true_jerk"] = _r(M.jerk(G, est.fps, valid=vv), 1) if vv.sum() >= 4 else None
            for k in keys:
                row[k] = _r(row[k])
    return row


def clip_paths(results: Path, clip: str, camera: str):
    if camera == "true":  # the benchmark's own folder beside the workflow's artifacts
        base = results / clip / "true_camera"
        return base / "motion_raw.npz", base / "camera.json"
    lay = Layout(results)
    return lay.motion_raw(clip), lay.camera_json(clip)


def evaluate_clip(clip: str, results: Path, truth: Path, camera: str = "estimated") -> dict:
    """A row for one clip; a clip without results is 'failed' with its log's error line."""
    motion_npz, camera_json = clip_paths(results, clip, camera)
    video_json = Layout(results).video_json(clip)
    if not (motion_npz.is_file() and camera_json.is_file() and video_json.is_file()):
        return {"clip": clip, "camera": camera, "status": "failed", "error": error_line(results, clip)}
    try:
        return evaluate(clip, motion_npz, camera_json, video_json, truth, results, camera)
    except Exception as e:  # noqa: BLE001  (one bad clip never stops the others)
        return {"clip": clip, "camera": camera, "status": "failed",
                "error": f"evaluation: {type(e).__name__}: {e}"}


def rerun_with_true_camera(clip: str, results: Path, truth: Path) -> None:
    """<clip>/true_camera/: camera.json with the truth's cam2world, and raw_motion rerun on it."""
    from pipeline.formats import read_video_json
    from pipeline.logging import close_logger, get_logger
    from scenemi.core.io.atomic import write_json
    from stages import raw_motion

    lay = Layout(results)
    video_json, motion_cam, camera_json = lay.video_json(clip), lay.motion_cam(clip), lay.camera_json(clip)
    if not (video_json.is_file() and motion_cam.is_file() and camera_json.is_file()):
        return                                       # the estimated run failed: nothing to redo
    video = read_video_json(video_json)
    tcam = read_json(truth / f"{clip}.camera.json")
    C = truth_cam_per_frame(tcam, video)
    static = bool(np.allclose(C, C[:1]))
    cam = read_json(camera_json)
    cam.update(cam2world=(C[0] if static else C).tolist(), static=static,
               camera_height=float(tcam["camera_height"]),
               method={**(cam.get("method") or {}), "motion": "ground_truth"})
    out = results / clip / "true_camera"
    write_json(out / "camera.json", cam)
    log = get_logger("benchmark.world.true_camera", out / "raw_motion.log")
    try:
        raw_motion.run(motion_cam, out / "camera.json", video_json, out / "motion_raw.npz",
                       out / "motion_raw.bvh", log=log)
    finally:
        close_logger(log)


# ------------------------------------------------------------------------------ output
def _cell(row: dict, key: str, fmt: str) -> str:
    x = row.get(key)
    return "-" if x is None else fmt.format(x)


def markdown_table(rows: list[dict]) -> str:
    head = ["clip", "run", "camera", "truth cam", *[h for _, h, _ in COLUMNS]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["clip"], str(r.get("run") or ""), r.get("camera", "estimated"), str(r.get("truth_camera") or "-")]
        if r.get("status") != "ok":
            err = str(r.get("error") or "").replace("|", "\\|")
            cells += [f"FAILED: {err}"] + [""] * (len(COLUMNS) - 1)
        else:
            cells += [_cell(r, k, f) for k, _, f in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare(files: list[Path]) -> str:
    """One table of several runs' rows, grouped by clip (then camera), runs in the given order."""
    rows, order = [], []
    for i, f in enumerate(files):
        rec = read_json(f)
        label = rec.get("label") or Path(f).stem
        for r in rec.get("rows", []):
            rows.append((i, {**r, "run": label}))
            if r["clip"] not in order:
                order.append(r["clip"])
    rows.sort(key=lambda ir: (order.index(ir[1]["clip"]), ir[1].get("camera") != "estimated", ir[0]))
    return markdown_table([r for _, r in rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", nargs="+",
                    help="clip names, globs over them, or video paths (default: all with a truth)")
    ap.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                    help="results folder of the workflow (default: benchmarks/out/world)")
    ap.add_argument("--truth", type=Path, default=TRUTH, help="ground-truth folder (default: samples/ground_truth)")
    ap.add_argument("--skip-run", action="store_true", help="only evaluate the results already there")
    ap.add_argument("--true-camera", action="store_true",
                    help="also rerun raw_motion with the truth's camera and evaluate that")
    ap.add_argument("--known-stature", action="store_true",
                    help="give the workflow each subject's true stature (subject_height_m, from the true "
                         "motion's skeleton); use another --results folder to keep both runs")
    ap.add_argument("--label", default="current", help="name of this run in the table / JSON (default: current)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--compare", nargs="+", type=Path, metavar="JSON",
                    help="print the rows of these --json files together")
    args = ap.parse_args(argv)

    if args.compare:
        print(compare(args.compare))
        return 0
    truth = args.truth.resolve()
    results = args.results.resolve()
    clips = select_clips(args.clips, truth)
    if not clips:
        raise SystemExit("world.py: error: no clips (no video with a <clip>.camera.json truth)")
    run = None
    statures = true_statures(clips, truth) if args.known_stature else {}
    if not args.skip_run:
        run = run_workflow(clips, results, args.cores, statures)
    rows = []
    for clip in clips:
        rows.append({"run": args.label, **evaluate_clip(clip, results, truth), "subject_height_m": statures.get(clip)})
        if args.true_camera:
            try:
                rerun_with_true_camera(clip, results, truth)
                rows.append({"run": args.label, **evaluate_clip(clip, results, truth, "true")})
            except Exception as e:  # noqa: BLE001
                rows.append({"run": args.label, "clip": clip, "camera": "true", "status": "failed",
                             "error": f"true camera: {type(e).__name__}: {e}"})
    print(markdown_table(rows))
    if run is not None:
        print(f"\nworkflow: {run['wall_s']} s wall, return code {run['returncode']}"
              + ("" if run["returncode"] == 0 else f" ({run['last_line']})"))
    if args.json:
        from scenemi.core.io.atomic import write_json
        write_json(args.json, {"label": args.label, "rows": rows, "workflow": run, "constants": M.CONSTANTS,
                               "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                               "clips": {n: os.path.relpath(p, REPO) for n, p in clips.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
