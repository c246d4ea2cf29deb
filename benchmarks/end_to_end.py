"""The whole pipeline on rendered clips with ground truth: is the refined motion better than the raw?

    python benchmarks/end_to_end.py [--clips NAME|GLOB ...] [--results DIR] [--skip-run] [--cores 2]
                                    [--truth DIR] [--label L] [--json OUT]

Runs the workflow (every stage, one Snakemake call with --keep-going; as benchmarks/world.py) on
the clips that have a true motion in ``--truth`` (default ``samples/ground_truth/``: static,
panning, tracking and handheld cameras, the furnished rooms), then compares three motions of
each clip with the truth on the refined motion's frames:

* ``raw``: ``hmr/motion_raw.npz``; ``smoothed``: a plain temporal smoothing of it
  (:func:`scenemi.core.baselines.smooth` with the key pre-filter's default widths), the baseline
  that shows what the model adds; ``refined``: ``refine/motion.npz``.
* per motion: ``w_mpjpe100_m`` / ``wa_mpjpe100_m`` (WHAM / GVHMR world-frame MPJPE over 100-frame
  segments, similarity-aligned; :func:`scenemi.core.metrics.compute_world_metrics`), ``jerk``
  (m/s^3) and ``foot_skating``; the truth's jerk and skating beside them, and
  ``jerk_vs_truth`` = jerk / the truth's.
* ``floor_contact``: :func:`scenemi.core.metrics.floor_contact_ratio` of each motion's body surface
  and of the truth's (a floating body does not touch the floor, and its feet hide their
  sliding from the foot-skating metric, whose contact is a toe under 5 cm).
* ``collision_frame_ratio`` of raw and refined against the reconstructed scene (eval/metrics.json).
* ``keys``: W-MPJPE100 on the key frames alone of the raw poses there and of the pre-filtered key
  poses SceneMI got (``keyframes/keyframes.npz``): what the keyframes stage's pre-filter buys.

Prints a Markdown table and writes JSON (``--json``).
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import world  # noqa: E402  (run_workflow, grid_source_indices: one copy of each)
from pipeline.formats import read_video_json  # noqa: E402
from pipeline.paths import Layout  # noqa: E402
from scenemi.core import metrics as M  # noqa: E402
from scenemi.core.body import BodyModel  # noqa: E402
from scenemi.core.baselines import smooth  # noqa: E402
from scenemi.core.motion import load_motion  # noqa: E402
from scenemi.errors import InputError  # noqa: E402
from scenemi.model.refine import DEFAULT_MEDIAN, DEFAULT_SIGMA  # noqa: E402

TRUTH = REPO / "samples" / "ground_truth"
METHODS = ("raw", "smoothed", "refined")


def clips_with_truth(truth: Path, tokens: list[str] | None) -> dict[str, Path]:
    """{clip: video} for every sample video whose true motion exists (filtered by ``tokens``)."""
    videos = {**world.candidate_clips(truth),
              **{p.stem: p for p in sorted((REPO / "samples" / "scene").glob("*.mp4"))}}   # the furnished rooms
    cand = {n: p for n, p in sorted(videos.items()) if (truth / f"{n}.motion.npz").is_file()}
    if not tokens:
        return cand
    out = {n: p for n, p in cand.items() if any(fnmatch.fnmatch(n, t) for t in tokens)}
    if not out:
        raise SystemExit(f"end_to_end.py: no clip matches {tokens} (clips with truth: {', '.join(cand)})")
    return out


def camera_kind(clip: str, truth: Path) -> str:
    cam = json.loads((truth / f"{clip}.camera.json").read_text())
    return (cam.get("camera_path") or {}).get("kind") or world.truth_camera_kind(cam)


def evaluate_clip(clip: str, results: Path, truth: Path) -> dict:
    """One row per clip: raw, smoothed and refined against the truth."""
    lay = Layout(results)
    row: dict = {"clip": clip, "camera": camera_kind(clip, truth), "status": "ok"}
    if not lay.motion_refined(clip).is_file():
        row.update(status="failed", error=world.error_line(results, clip))
        return row
    video = read_video_json(lay.video_json(clip))
    raw = load_motion(lay.motion_raw(clip))
    refined = load_motion(lay.motion_refined(clip))
    true = load_motion(truth / f"{clip}.motion.npz")
    motions = {"raw": raw, "smoothed": smooth(raw, sigma=DEFAULT_SIGMA, median=DEFAULT_MEDIAN), "refined": refined}
    idx = world.grid_source_indices(video, raw)
    inside = (idx >= 0) & (idx < len(true))
    v = np.asarray(refined.valid, bool) & np.asarray(raw.valid, bool) & inside
    v[inside] &= np.asarray(true.valid, bool)[idx[inside]]
    G = np.zeros_like(raw.joints)
    G[inside] = true.joints[idx[inside]]
    row["frames"] = int(v.sum())
    if v.sum() < 4:
        row.update(status="failed", error=f"{int(v.sum())} comparable frames")
        return row
    body = BodyModel.load()

    def surface(m):
        return np.asarray(body.pose(m.local_rotmats.astype(np.float32), m.transl.astype(np.float32), m.skeleton))
    tv = surface(true)
    true_surface = np.zeros((len(raw),) + tv.shape[1:], tv.dtype)
    true_surface[inside] = tv[idx[inside]]
    row["truth"] = {"jerk": M.jerk(G, raw.fps, valid=v), "foot_skating": M.foot_skating(G, raw.fps, valid=v),
                    "floor_contact": M.floor_contact_ratio(true_surface, valid=v)}
    for name, m in motions.items():
        w = M.compute_world_metrics(m.joints, G, raw.fps, valid=v)
        jk = M.jerk(m.joints, raw.fps, valid=v)
        row[name] = {"w_mpjpe100_m": w["w_mpjpe100"], "wa_mpjpe100_m": w["wa_mpjpe100"], "jerk": jk,
                     "jerk_vs_truth": jk / row["truth"]["jerk"], "foot_skating": M.foot_skating(m.joints, raw.fps, valid=v),
                     "floor_contact": M.floor_contact_ratio(surface(m), valid=v)}
    # the key poses SceneMI got: the raw frames at the keys against their pre-filtered version
    if lay.keyframes(clip).is_file():
        keys = load_motion(lay.keyframes(clip))
        kv = v & np.asarray(keys.valid, bool)
        if kv.sum() >= 2:
            row["keys"] = {name: M.compute_world_metrics(m.joints, G, raw.fps, valid=kv)["w_mpjpe100"]
                           for name, m in (("raw", raw), ("prefiltered", keys))}
    ev = lay.metrics_json(clip)
    if ev.is_file():
        rec = json.loads(ev.read_text())
        for name in ("raw", "refined"):
            row[name]["collision_frame_ratio"] = rec[name].get("collision_frame_ratio")
        row["sampler"] = rec.get("sampler")
    return row


def _f(x, fmt="{:.3f}"):
    return "-" if x is None else fmt.format(x)


def markdown(rows: list[dict]) -> str:
    head = ("| clip | camera | W-MPJPE100 raw / smoothed / refined (m) | WA-MPJPE100 raw / smoothed / refined (m) "
            "| jerk raw / smoothed / refined (truth) | foot skating raw / smoothed / refined (truth) "
            "| floor contact raw / smoothed / refined (truth) "
            "| collision raw / refined | key poses raw / pre-filtered (W-MPJPE100, m) |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['clip']} | {r['camera']} | failed: {r.get('error')} | | | | | | |")
            continue
        c = [r[m] for m in METHODS]
        lines.append(
            f"| {r['clip']} | {r['camera']} | " + " / ".join(_f(x["w_mpjpe100_m"]) for x in c)
            + " | " + " / ".join(_f(x["wa_mpjpe100_m"]) for x in c)
            + " | " + " / ".join(_f(x["jerk"], "{:.0f}") for x in c) + f" ({r['truth']['jerk']:.0f})"
            + " | " + " / ".join(_f(x["foot_skating"], "{:.2f}") for x in c) + f" ({r['truth']['foot_skating']:.2f})"
            + " | " + " / ".join(_f(x.get("floor_contact"), "{:.2f}") for x in c)
            + f" ({_f(r['truth'].get('floor_contact'), '{:.2f}')})"
            + " | " + " / ".join(_f(r[m].get("collision_frame_ratio"), "{:.2f}") for m in ("raw", "refined"))
            + " | " + " / ".join(_f((r.get("keys") or {}).get(k)) for k in ("raw", "prefiltered")) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", nargs="*", help="clip names or globs (default: every clip with a true motion)")
    ap.add_argument("--results", type=Path, default=REPO / "results_end_to_end")
    ap.add_argument("--truth", type=Path, default=TRUTH)
    ap.add_argument("--skip-run", action="store_true", help="evaluate what --results holds")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--label", default="")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    clips = clips_with_truth(args.truth, args.clips)
    run = None
    if not args.skip_run:
        t = time.perf_counter()
        run = world.run_workflow(clips, args.results, args.cores, front_end_only=False)
        print(f"workflow: {len(clips)} clips in {time.perf_counter() - t:.0f} s ({run['last_line']})", flush=True)
    rows = []
    for clip in clips:
        try:
            rows.append(evaluate_clip(clip, args.results, args.truth))
        except InputError as e:
            rows.append({"clip": clip, "camera": camera_kind(clip, args.truth), "status": "failed", "error": str(e)})
    print(markdown(rows))
    ok = [r for r in rows if r["status"] == "ok"]
    summary = {}
    if ok:
        for m in METHODS:
            summary[m] = {k: float(np.mean([r[m][k] for r in ok])) for k in ("w_mpjpe100_m", "wa_mpjpe100_m",
                                                                             "jerk_vs_truth", "foot_skating",
                                                                             "floor_contact")}
        summary["refined_not_worse_w_mpjpe"] = sum(r["refined"]["w_mpjpe100_m"] <= r["raw"]["w_mpjpe100_m"] + 1e-9
                                                   for r in ok)
        # WA-MPJPE100 aligns each segment as a whole, not on its first two frames: a steadier verdict
        summary["refined_not_worse_wa_mpjpe"] = sum(r["refined"]["wa_mpjpe100_m"] <= r["raw"]["wa_mpjpe100_m"] + 1e-9
                                                    for r in ok)
        summary["refined_jerk_within_50pct"] = sum(abs(r["refined"]["jerk_vs_truth"] - 1) <= 0.5 for r in ok)
        summary["clips"] = len(ok)
        print(f"\nmean over {len(ok)} clips: " + "; ".join(
            f"{m}: W-MPJPE100 {summary[m]['w_mpjpe100_m']:.3f} m, WA-MPJPE100 {summary[m]['wa_mpjpe100_m']:.3f} m, jerk x{summary[m]['jerk_vs_truth']:.2f} of the "
            f"truth's, skating {summary[m]['foot_skating']:.3f}, floor contact {summary[m]['floor_contact']:.2f}"
            for m in METHODS))
        print(f"refined W-MPJPE100 no worse than raw on {summary['refined_not_worse_w_mpjpe']} of {len(ok)} clips "
              f"(WA-MPJPE100: {summary['refined_not_worse_wa_mpjpe']}); "
              f"refined jerk within 50% of the truth's on {summary['refined_jerk_within_50pct']} of {len(ok)}")
    if args.json:
        import platform

        import torch

        args.json.write_text(json.dumps({"label": args.label, "machine": f"{platform.machine()}, torch "
                                         f"{torch.__version__}", "run": run, "rows": rows, "summary": summary},
                                        indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
