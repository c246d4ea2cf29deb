"""Time of one 121-frame in-between with and without the validation on held-out keys.

    python benchmarks/key_validation.py [--off] [--steps 100] [--threads 2]
    python benchmarks/key_validation.py --corpus CORPUS --set hdm05_test --window 0 --figure OUT.png

One Bandai walk from the test fixtures, keys every 15 frames, the shipped checkpoint, no scene; the
validation (scenemi.model.keyval) puts the thinned keys in the same batch, so its cost is that of
a batch of two windows instead of one. Pair the two settings with farm-bench
(``farm-bench --vs 'python benchmarks/key_validation.py --off' -- python benchmarks/key_validation.py``);
prints the sampling seconds and the validation's weight. With ``--figure``, one window of an
evaluation set (noisy keys every 15 frames) is drawn instead: the pelvis height and each frame's
distance from the truth for the truth, slerp interpolation, the network alone and the validated
result, with the fitted weight.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--off", action="store_true", help="key_validation=False")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--corpus", type=Path, help="with --figure: the corpus folder (scripts/build_corpus.py)")
    ap.add_argument("--set", dest="eval_set", default="hdm05_test")
    ap.add_argument("--window", type=int, default=0)
    ap.add_argument("--figure", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.figure:
        figure(args)
        return
    from scenemi.core.retarget import import_motion
    from scenemi.model.checkpoint import SHIPPED_CHECKPOINT, load_model
    from scenemi.model.sampler import inbetween

    walk = import_motion(REPO / "tests" / "fixtures" / "mocap" / "bandai_walk_normal_125.bvh").slice(0, 121)
    bundle = load_model(SHIPPED_CHECKPOINT)
    keys = np.arange(0, 121, 15)
    t = time.perf_counter()
    out = inbetween(walk, keys, model=bundle, steps=args.steps, key_validation=not args.off)
    secs = time.perf_counter() - t
    kv = out.meta.get("key_validation", {})
    print(json.dumps({"key_validation": not args.off, "seconds": round(secs, 3), "weight_mean": kv.get("weight_mean")}))


def figure(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenemi.core.baselines import interpolate, noisy_keys
    from scenemi.data.corpus import load_eval_set
    from scenemi.model.checkpoint import SHIPPED_CHECKPOINT, load_model
    from scenemi.model.sampler import inbetween
    from scenemi.model.select import cut_windows, key_frames

    name, gt = cut_windows(load_eval_set(args.corpus, args.eval_set), 16)[args.window]
    keys = key_frames(15)
    kin = noisy_keys(gt, keys, 1.0, seed=args.window)       # as benchmarks/inbetween.py draws them
    bundle = load_model(SHIPPED_CHECKPOINT)
    kw = dict(model=bundle, steps=args.steps, seed=args.window)
    runs = {"truth": gt, "interpolation": interpolate(kin, keys),
            "network": inbetween(kin, keys, key_validation=False, **kw)}
    runs["validated"] = out = inbetween(kin, keys, **kw)
    info = out.meta["key_validation"]
    colours = {"truth": "0.3", "interpolation": "tab:orange", "network": "tab:blue", "validated": "tab:green"}
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.2))
    t = np.arange(len(gt))
    for label, m in runs.items():
        err = np.linalg.norm(m.joints - gt.joints, axis=-1).mean(-1)
        tag = "" if label == "truth" else f" ({100 * err.mean():.1f} cm)"
        ax[0].plot(t, m.joints[:, 0, 2], color=colours[label], lw=2.4 if label == "truth" else 1.5, label=label + tag)
        if label != "truth":
            ax[1].plot(t, 100 * err, color=colours[label], lw=1.5, label=label)
    for a in ax:
        for k in keys:
            a.axvline(k, ls=":", color="0.75", lw=0.8)
        for k in info["held_keys"]:
            a.axvline(k, ls="--", color="0.45", lw=0.8)
        a.set_xlabel("frame (30 fps); dotted: keys, dashed: held out")
    ax[0].set_ylabel("pelvis height (m)")
    ax[1].set_ylabel("distance from the truth, mean over joints (cm)")
    ax[0].legend(fontsize=8)
    ax[0].set_title(f"{args.eval_set} window {name}, noisy keys every 15 frames", fontsize=9)
    ax[1].set_title(f"held-out keys: network {100 * info['error_network_m']:.1f} cm, interpolation "
                    f"{100 * info['error_interpolation_m']:.1f} cm -> weight {info['weight_mean']:.2f}", fontsize=9)
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=80)
    print(json.dumps({"figure": str(args.figure), "window": name, "weight_mean": info["weight_mean"]}))


if __name__ == "__main__":
    main()
