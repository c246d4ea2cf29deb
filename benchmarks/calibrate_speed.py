"""How long ``calibrate`` takes on a long, large moving-camera clip (the issue's bound: a 180-frame
1080p clip in under 2 minutes on the project's 2-core machine).

    python benchmarks/calibrate_speed.py CLIP.mp4 [--size 1920x1080] [--frames 180] [--out DIR]

The clip is scaled to ``--size`` (lanczos) and, when it has fewer than ``--frames`` frames,
slowed by motion-compensated interpolation (ffmpeg ``minterpolate``, so no frame is a copy
of another: a held frame would be a zero-motion pair that flatters the trackers) to exactly
``--frames`` frames at 30 fps. Then the workflow runs up to ``camera/camera.json`` (frames,
segment, intrinsics, hmr, calibrate), and the calibrate rule's own benchmark file gives its
time. Prints one JSON line: the clip, its size and frames, calibrate's seconds, the camera model
chosen, and the hmr rule's seconds for reference.
"""
from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SNAKEFILE = REPO / "workflows" / "Snakefile"

from pipeline.formats import read_rule_seconds  # noqa: E402
from pipeline.paths import Layout  # noqa: E402


def n_frames(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


def make_clip(src: Path, dst: Path, size: str, frames: int) -> None:
    w, h = size.split("x")
    n = n_frames(src)
    if n == 0:
        raise SystemExit(f"{src}: no frames")
    vf = f"scale={w}:{h}:flags=lanczos"
    if n < frames:  # n frames -> `frames`: interpolate a little faster than 30*frames/n fps (the last
        # interval yields fewer frames), keep the first `frames`, stamp them at 30 fps
        vf = f"minterpolate=fps={30.0 * (frames + 4) / n:.6f}:mi_mode=mci,setpts=N/30/TB," + vf
    subprocess.run(["ffmpeg", "-y", "-loglevel", "error", "-i", str(src), "-vf", vf, "-frames:v", str(frames),
                    "-r", "30", "-c:v", "libx264", "-crf", "18", "-pix_fmt", "yuv420p", "-threads", "2", str(dst)],
                   check=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("clip", type=Path)
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--frames", type=int, default=180)
    ap.add_argument("--out", type=Path, default=None, help="results folder (default: a temporary one)")
    ap.add_argument("--cores", type=int, default=2)
    args = ap.parse_args(argv)
    if shutil.which("ffmpeg") is None:
        raise SystemExit("ffmpeg is needed to build the clip")
    work = Path(tempfile.mkdtemp(prefix="calib_speed_")) if args.out is None else args.out
    videos = work / "videos"
    videos.mkdir(parents=True, exist_ok=True)
    name = f"{args.clip.stem}_{args.size}_{args.frames}"
    clip = videos / f"{name}.mp4"
    if not clip.is_file():
        make_clip(args.clip, clip, args.size, args.frames)
    results = work / "results"
    lay = Layout(results)
    target = lay.camera_json(name)
    cmd = [sys.executable, "-m", "snakemake", "-s", str(SNAKEFILE), "--cores", str(args.cores),
           "--config", f"videos={videos}", f"results={results}", "--", str(target)]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if p.returncode != 0 or not target.is_file():
        sys.stderr.write(p.stdout[-3000:] + p.stderr[-3000:])
        return 1
    cam = json.loads(target.read_text())
    print(json.dumps({"clip": str(args.clip), "size": args.size, "frames": n_frames(clip),
                      "calibrate_s": read_rule_seconds(lay.benchmark("calibrate", name)),
                      "hmr_s": read_rule_seconds(lay.benchmark("hmr", name)),
                      "camera_model": cam["method"]["motion"], "reason": cam["camera_motion"]["reason"],
                      "machine": f"{platform.machine()}, {len(__import__('os').sched_getaffinity(0))} cores"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
