"""The ``scenemi`` command line. Subcommands arrive with the stages that implement them.

    scenemi convert IN OUT [--asf SKELETON.asf] [--fps 30]
    scenemi metrics MOTION [--scene MESH] [--reference MOTION] [--keyframes N]
    scenemi run VIDEOS [--results DIR] [--cores N] [--target RULE] [--stature-from-furniture] [-- SNAKEMAKE ARGS...]
    scenemi refine --motion M [--scene S]      (clean up captured motion in a known scene)
    scenemi inbetween --keyframes K [--scene S] (key poses -> a full motion; alias `sample`)
    scenemi train ...                           (the SceneMI model: scenemi/model/cli_model.py)

Bad input ends with one line naming the file and the problem, and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import sys

from scenemi.errors import InputError


def _convert(args) -> dict:
    from scenemi.core.retarget import export_motion, import_motion

    motion = import_motion(args.input, asf=args.asf, fps=args.fps, mapping=args.joint_map)
    export_motion(args.output, motion)
    return {"output": args.output, "frames": len(motion), "fps": motion.fps,
            "height_m": round(motion.skeleton.height(), 3), "source_skeleton": motion.meta.get("source_skeleton")}


def _metrics(args) -> dict:
    import numpy as np

    from scenemi.core.metrics import compute_metrics
    from scenemi.core.retarget import import_motion

    motion = import_motion(args.motion, asf=args.asf)
    reference = key_frames = None
    if args.reference:
        ref = import_motion(args.reference, asf=args.asf)
        if len(ref) != len(motion):
            raise InputError(args.reference, f"has {len(ref)} frames, the motion has {len(motion)}")
        reference = ref.joints
    if args.keyframes:
        if args.keyframes < 1:
            raise InputError(None, f"--keyframes must be a positive interval, got {args.keyframes}")
        key_frames = np.unique(np.r_[np.arange(0, len(motion), args.keyframes), len(motion) - 1])
    vertices = scene = None
    if args.scene:
        from scenemi.core.body import BodyModel
        from scenemi.core.scene import load_scene

        scene = load_scene(args.scene)
        vertices = BodyModel.load().pose(motion.local_rotmats, motion.transl, motion.skeleton)
        vertices = vertices.numpy() if hasattr(vertices, "numpy") else vertices
    return compute_metrics(motion.joints, motion.fps, reference=reference, key_frames=key_frames,
                           vertices=vertices, scene=scene, valid=motion.valid)


def _run(args) -> dict:
    """The workflow on a folder of videos: snakemake with --keep-going (one bad video does not
    stop the others) and --rerun-incomplete (a killed run's half outputs are redone); extra
    arguments after ``--`` go to snakemake as they are. Snakemake's own progress goes to stderr;
    then a summary per video (finished, or the stage it failed at and its log) goes to stderr
    and to <results>/summary.json, and is returned (printed as JSON on stdout)."""
    import os
    import subprocess
    from pathlib import Path

    from pipeline.paths import discover_videos
    from pipeline.run_summary import format_summary, summarize, write_summary

    snakefile = Path(__file__).resolve().parents[1] / "workflows" / "Snakefile"
    if not snakefile.is_file():
        raise InputError(snakefile, "the workflow is not installed next to the package (use a source checkout)")
    if not os.path.isdir(args.videos):
        raise InputError(args.videos, "no such folder of videos")
    videos = list(discover_videos(args.videos))  # a folder holding no videos fails here, in one line
    cores = str(args.cores) if args.cores else "all"
    base = [sys.executable, "-m", "snakemake", "-s", str(snakefile), "--cores", cores,
            "--keep-going", "--rerun-incomplete"]
    conf = ["--config", f"videos={args.videos}", f"results={args.results}"]   # last: --config takes the rest
    try:  # snakemake's stdout joins its stderr, so this command's stdout is the one JSON document
        out_fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # a captured stderr (pytest, io.StringIO)
        out_fd = None
    statures, stature_cfg = None, []
    if args.stature_from_furniture:
        from pipeline.world_scale import furniture_statures, write_stature_config

        if any("subject_height_m" in a for a in args.snakemake_args):
            raise InputError(None, "--stature-from-furniture sets subject_height_m itself: leave yours out")
        # first pass: up to the objects, whose catalogue fits measure the world's scale
        subprocess.call([*base, "all_objects", *args.snakemake_args, *conf], stdout=out_fd)
        statures = furniture_statures(args.results, videos)
        for v, st in statures.items():
            print(f"scenemi run: {v}: the furniture fits at {st['median_scale']:.2f} times its real size "
                  f"({st['objects']} objects): stature {st['subject_height_m']:.2f} m instead of "
                  f"{st['body_height_m']} m", file=sys.stderr)
        if statures:
            stature_cfg = ["--configfile", os.fspath(write_stature_config(
                statures, Path(args.results) / "stature_from_furniture.json"))]
    cmd = [*base, *([args.target] if args.target else []), *args.snakemake_args, *stature_cfg, *conf]
    code = subprocess.call(cmd, stdout=out_fd)
    summary = summarize(args.results, videos, target=args.target, returncode=code)
    path = write_summary(summary, Path(args.results) / "summary.json")
    print(f"\nscenemi run: {format_summary(summary)}\nsummary: {path}", file=sys.stderr)
    return {"returncode": code, "results": args.results, "command": cmd[2:], "summary": os.fspath(path),
            "totals": summary["totals"], "videos": summary["videos"],
            **({} if statures is None else {"statures_from_furniture": statures})}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scenemi", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("convert", help="convert motion formats by extension (.bvh, .amc with --asf, .npz)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--asf", help="ASF skeleton for an .amc input")
    c.add_argument("--fps", type=float, default=30.0, help="output frame rate for mocap imports (default 30)")
    c.add_argument("--joint-map", help="JSON mapping of a BVH's joint names to SMPL-22 names, where the name "
                                       "heuristics fall short (docs/motion-import.md)")
    c.set_defaults(func=_convert)

    m = sub.add_parser("metrics", help="print a motion's metrics as JSON")
    m.add_argument("motion")
    m.add_argument("--scene", help="scene mesh (.ply/.obj/.glb) or SDF (.npz, PROX .json) for collision metrics")
    m.add_argument("--reference", help="ground-truth motion of the same length, for MPJE")
    m.add_argument("--keyframes", type=int, help="keyframe interval N (frames 0, N, 2N, ... and the last) for mpje_key")
    m.add_argument("--asf", help="ASF skeleton when the inputs are .amc")
    m.set_defaults(func=_metrics)

    r = sub.add_parser("run", help="run the workflow on a folder of videos")
    r.add_argument("videos")
    r.add_argument("--results", default="results", help="results folder (default: results)")
    r.add_argument("--cores", type=int, default=None, help="cores snakemake may use (default: all of them)")
    r.add_argument("--target", help="a rule to stop at, e.g. all_frames (default: everything)")
    r.add_argument("--stature-from-furniture", action="store_true",
                   help="run up to the objects first; where the catalogue furniture fits at more than 5%% off "
                        "its real size, rerun from hmr with the stature that agrees with it; only for rooms whose "
                        "furniture is the catalogue's own (docs/scene.md)")
    r.set_defaults(func=_run)

    from scenemi.model.cli_model import add_refine_parser, add_sample_parser, add_train_parser

    add_train_parser(sub)
    add_sample_parser(sub)     # `inbetween` (alias `sample`)
    add_refine_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []  # `scenemi run ... -- <snakemake args>`
    argv = argv[: argv.index("--")] if "--" in argv else argv
    args = build_parser().parse_args(argv)
    args.snakemake_args = extra
    try:
        out = args.func(args)
    except InputError as e:
        print(f"scenemi {args.command}: error: {e}", file=sys.stderr)
        return 2
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return int(out.get("returncode", 0)) if args.command == "run" else 0


if __name__ == "__main__":
    sys.exit(main())
