"""A long motion through :func:`scenemi.refine`: no seam between windows, memory that does not grow.

    python benchmarks/refine_long.py [--bvh CLIP.bvh] [--frames 1000 300] [--steps 100] [--follow-sigma 3] [--json OUT]

Takes a real mocap clip (default: Bandai Namco dataset 1, ``dance-short_normal_001``, 1,901 frames
at 30 fps, under ``../shared/data/mocap``), cuts it to each ``--frames`` length, gives every frame
video-like jitter (2 cm on the root, 3 deg on every joint, seeded) and refines it with the
defaults (keys every 15 frames, pre-filter, 121-frame windows reusing 60, 100 respaced steps).
Each length runs in its own process so that its peak memory (``ru_maxrss``) is its own.

Per length: seconds (and the follow's, :func:`scenemi.model.refine.follow_evidence`), windows,
peak RSS; the error to the clean clip (mean joint distance) of the jittered input, its plain
smoothing, the slerp interpolation of the pre-filtered keys and the refined motion (and the
refined motion's error in each half); and the seam check: the per-frame
jerk (m/s^3, mean over joints) within 5 frames of each window seam against the rest of the motion
(a visible seam shows as a spike there: the ratio of the seams' 95th percentile to the rest's),
beside the same ratio for the clean clip on the same frames (the motion's own fast moves).
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT_BVH = REPO.parent / "shared" / "data" / "mocap" / "bandai-namco" / "dataset-1" / \
    "dataset-1_dance-short_normal_001.bvh"


def one(bvh: Path, frames: int, steps: int, follow_sigma: float | None) -> dict:
    """Refine the first ``frames`` frames of ``bvh`` with jitter; the row of this benchmark."""
    import torch

    from scenemi.core import rotations as rot
    from scenemi.core.baselines import smooth
    from scenemi.core.metrics import jerk_per_span
    from scenemi.core.motion import Motion
    from scenemi.core.retarget import import_motion
    from scenemi.model.refine import DEFAULT_FOLLOW_SIGMA, refine

    follow_sigma = DEFAULT_FOLLOW_SIGMA if follow_sigma is None else follow_sigma
    torch.set_num_threads(2)
    clip = import_motion(bvh)
    if len(clip) < frames:
        raise SystemExit(f"{bvh}: {len(clip)} frames, fewer than {frames}")
    clean = Motion(clip.local_rotmats[:frames], clip.transl[:frames], clip.skeleton, clip.fps)
    rng = np.random.default_rng(0)
    noise = rot.axis_angle_to_matrix(rng.normal(scale=np.deg2rad(3.0), size=(frames, 22, 3)))
    noisy = Motion(clean.local_rotmats @ noise, clean.transl + rng.normal(scale=0.02, size=(frames, 3)),
                   clean.skeleton, clean.fps)
    t0 = time.perf_counter()
    out = refine(noisy, None, steps=steps, follow_sigma=follow_sigma)
    secs = time.perf_counter() - t0
    from scenemi.core.baselines import interpolate
    from scenemi.model.refine import key_poses

    keys, rec = key_poses(noisy)
    err = {name: float(np.linalg.norm(m.joints - clean.joints, axis=-1).mean())
           for name, m in (("noisy", noisy), ("smoothed", smooth(noisy)),
                           ("keys_interpolated", interpolate(keys, rec["key_frames"])), ("refined", out))}
    half = len(clean) // 2
    err_halves = [float(np.linalg.norm(out.joints[a:b] - clean.joints[a:b], axis=-1).mean())
                  for a, b in ((0, half), (half, len(clean)))]
    j = jerk_per_span(out.joints, out.fps)
    seams = np.asarray(out.meta["window_seams"], int)
    near = np.zeros(len(j), bool)
    for s in seams:
        near[max(0, s - 5):s + 3] = True                # span t covers frames t..t+3
    ratio = float(np.percentile(j[near], 95) / np.percentile(j[~near], 95)) if seams.size else None
    jc = jerk_per_span(clean.joints, clean.fps)      # the same frames of the clean clip: its own jerk there
    ratio_clean = float(np.percentile(jc[near], 95) / np.percentile(jc[~near], 95)) if seams.size else None
    return {"frames": frames, "seconds": round(secs, 1), "windows": out.meta["windows"], "steps": steps,
            "follow_sigma": follow_sigma, "follow_seconds": (out.meta.get("follow") or {}).get("seconds"),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "error_m": {k: round(v, 4) for k, v in err.items()},
            "seam_jerk_p95": float(np.percentile(j[near], 95)) if seams.size else None,
            "rest_jerk_p95": float(np.percentile(j[~near], 95)), "seam_to_rest_p95": ratio,
            "clean_seam_to_rest_p95": ratio_clean, "error_halves_m": [round(e, 4) for e in err_halves],
            "clean_jerk_mean": float(jerk_per_span(clean.joints, clean.fps).mean()),
            "refined_jerk_mean": float(j.mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bvh", type=Path, default=DEFAULT_BVH)
    ap.add_argument("--frames", type=int, nargs="+", default=[1000, 300])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--follow-sigma", type=float,
                    help="scenemi refine's --follow-sigma (default: refine's own; 0: keys only, the paper's sampler)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)     # the child process
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(one(args.bvh, args.one, args.steps, args.follow_sigma)))
        return 0
    rows = []
    for n in args.frames:
        p = subprocess.run([sys.executable, __file__, "--bvh", str(args.bvh), "--steps", str(args.steps),
                            *([] if args.follow_sigma is None else ["--follow-sigma", str(args.follow_sigma)]),
                            "--one", str(n)], capture_output=True, text=True, cwd=REPO)
        if p.returncode:
            raise SystemExit(p.stderr[-2000:])
        rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{n} frames: {r['seconds']} s (the follow {r['follow_seconds']} s), {r['windows']} windows, peak RSS {r['peak_rss_mb']} MB; error to the "
              f"clean clip: noisy {r['error_m']['noisy']:.3f}, smoothed {r['error_m']['smoothed']:.3f}, refined "
              f"{r['error_m']['refined']:.3f} m (keys interpolated {r['error_m']['keys_interpolated']:.3f}; refined, first "
              f"/ second half {r['error_halves_m']}); jerk p95 near seams / elsewhere: refined "
              f"{r['seam_to_rest_p95']}, the clean clip {r['clean_seam_to_rest_p95']}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
