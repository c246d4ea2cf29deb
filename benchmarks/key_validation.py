"""Time of one 121-frame in-between with and without the validation on held-out keys.

    python benchmarks/key_validation.py [--off] [--steps 100] [--threads 2]

One Bandai walk from the test fixtures, keys every 15 frames, the shipped checkpoint, no scene; the
validation (scenemi.model.keyval) puts the thinned keys in the same batch, so its cost is that of
a batch of two windows instead of one. Pair the two settings with farm-bench
(``farm-bench --vs 'python benchmarks/key_validation.py --off' -- python benchmarks/key_validation.py``);
prints the sampling seconds and the validation's weight.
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
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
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


if __name__ == "__main__":
    main()
