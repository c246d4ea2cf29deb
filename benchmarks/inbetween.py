"""In-betweening benchmark: ground truth, slerp interpolation of the keys, SceneMI without scene
features, SceneMI full; clean and noisy keys at several intervals; the paper's metrics.

    python benchmarks/inbetween.py --corpus CORPUS_DIR --model CKPT [--furniture FURNITURE_DIR]
        [--split test] [--windows 24] [--steps 100] [--full-steps-windows 4] [--out results.json]

Windows of 121 frames are cut from the split's clips (non-overlapping, at most ``--windows``,
spread over the clips). With ``--furniture`` each window gets a held-out synthetic room (seeds
disjoint from training's) and the collision metrics. Settings (paper Table 3 and ours):

    clean_60   clean keys every 60 frames        clean_15   clean keys every 15 frames
    noisy_3    noisy keys (l = 1) every 3 frames  noisy_15   noisy keys (l = 1) every 15 frames

MPJE is against the clean ground truth. ``--full-steps-windows`` windows are also sampled with
the full 1000-step sampler, to compare it with the respaced one. Prints a Markdown table and
writes the numbers to ``--out`` (JSON).
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from scenemi import metrics as M
from scenemi.baselines import interpolate, noisy_keys
from scenemi.body import BodyModel
from scenemi.motion import Motion

WINDOW = 121
SETTINGS = {  # name: (key interval, noise level)
    "clean_60": (60, 0.0),
    "clean_15": (15, 0.0),
    "noisy_3": (3, 1.0),
    "noisy_15": (15, 1.0),
}
HELD_OUT_SEED = 10_000_019  # rooms for evaluation: seeds training never draws
KEYS_REPORTED = ("foot_skating", "accel", "jerk", "mpje_key", "mpje_all", "collision_frame_ratio", "penetration_max")


def key_frames(interval: int, n: int = WINDOW) -> np.ndarray:
    return np.unique(np.r_[np.arange(0, n, interval), n - 1])


def cut_windows(motions: list[Motion], max_windows: int) -> list[tuple[str, Motion]]:
    cands = []
    for m in motions:
        for s in range(0, len(m) - WINDOW + 1, WINDOW):
            cands.append((f"{m.meta.get('clip_id', m.meta.get('source', '?'))}@{s}", m.slice(s, s + WINDOW)))
    if len(cands) > max_windows:  # spread over the clips, deterministically
        idx = np.linspace(0, len(cands) - 1, max_windows).astype(int)
        cands = [cands[i] for i in idx]
    return cands


def evaluate(motion: Motion, gt: Motion, keys: np.ndarray, body: BodyModel, scene) -> dict:
    verts = None
    if scene is not None:
        verts = np.asarray(body.pose(motion.local_rotmats, motion.transl, motion.skeleton))
    return M.compute_metrics(motion.joints, motion.fps, reference=gt.joints, key_frames=keys,
                             vertices=verts, scene=scene)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", type=Path, required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--furniture", type=Path)
    ap.add_argument("--split", default="test")
    ap.add_argument("--windows", type=int, default=24)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--full-steps-windows", type=int, default=4)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    from scenemi.checkpoint import load_model
    from scenemi.corpus import load_corpus
    from scenemi.sampler import inbetween

    torch.manual_seed(0)
    bundle = load_model(args.model)
    body = BodyModel.load()
    windows = cut_windows(load_corpus(args.corpus, args.split), args.windows)
    rooms = None
    if args.furniture:
        from scenemi.rooms import FurnitureLibrary, synthesize_room

        lib = FurnitureLibrary.load(args.furniture)
        rooms = [synthesize_room(w, lib, HELD_OUT_SEED + i, body=body).scene(lib) for i, (_, w) in enumerate(windows)]

    results: dict[str, dict[str, list[dict]]] = {}
    t_all = time.perf_counter()
    for name in args.settings.split(","):
        interval, level = SETTINGS[name]
        keys = key_frames(interval)
        res = results.setdefault(name, {})
        for i, (wid, gt) in enumerate(windows):
            scene = rooms[i] if rooms else None
            kin = noisy_keys(gt, keys, level, seed=i) if level > 0 else gt
            runs = {"ground_truth": gt, "interpolation": interpolate(kin, keys)}
            runs["scenemi_no_scene"] = inbetween(kin, keys, scene=None, model=bundle, steps=args.steps, seed=i)
            if scene is not None:
                runs["scenemi"] = inbetween(kin, keys, scene=scene, model=bundle, steps=args.steps, seed=i)
            if i < args.full_steps_windows:
                runs["scenemi_1000_steps"] = inbetween(kin, keys, scene=scene, model=bundle, steps=1000, seed=i)
                runs[f"scenemi_{args.steps}_steps_same_windows"] = runs["scenemi" if scene is not None else "scenemi_no_scene"]
            for method, mo in runs.items():
                res.setdefault(method, []).append({"window": wid, **evaluate(mo, gt, keys, body, scene)})
            print(f"{name} {i + 1}/{len(windows)} {wid}", flush=True)

    summary = {name: {method: M.aggregate([{k: v for k, v in r.items() if k != "window"} for r in rows])
                      for method, rows in res.items()} for name, res in results.items()}
    report = {"machine": f"{platform.machine()}, torch {torch.__version__}", "model": str(args.model),
              "split": args.split, "windows": len(windows), "steps": args.steps, "rooms": bool(rooms),
              "constants": M.CONSTANTS, "seconds": round(time.perf_counter() - t_all, 1), "summary": summary,
              "per_window": results}
    if args.out:
        args.out.write_text(json.dumps(report, indent=1))
    print(f"\n{len(windows)} windows of {WINDOW} frames, split '{args.split}', {args.steps} respaced steps\n")
    print("| setting | method | " + " | ".join(KEYS_REPORTED) + " |")
    print("|---|---|" + "---|" * len(KEYS_REPORTED))
    for name, s in summary.items():
        for method, vals in s.items():
            cells = [f"{vals[k]:.4g}" if k in vals else "" for k in KEYS_REPORTED]
            print(f"| {name} | {method} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
