"""Train SceneMI on a corpus built by ``scripts/build_corpus.py``, optionally in synthetic rooms.

    python scripts/train_corpus.py CORPUS_DIR --out runs/cpu [--config cpu] [--steps 20000]
        [--furniture FURNITURE_DIR] [--room-fraction 0.5] [--resume runs/cpu/checkpoint.pt]
        [--threads N] [--init scenemi/assets/scenemi_cpu.safetensors]

With ``--furniture`` a ``--room-fraction`` of the training windows (chosen by their seed, so the
same windows every epoch) get a deterministic synthetic room from ``scenemi.data.rooms``; the others
train without scene, which also teaches the unconditional branch used by guidance.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from scenemi.data.corpus import CorpusWindows, corpus_stats
from scenemi.model.train import TRAIN_PRESETS, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--furniture", type=Path, help="a furniture catalogue folder or its cache (.npz)")
    ap.add_argument("--room-fraction", type=float, default=0.5)
    ap.add_argument("--resume", type=Path, help="continue a run from its checkpoint.pt")
    ap.add_argument("--init", type=Path, help="start from these weights (e.g. scenemi/assets/scenemi_cpu.safetensors) "
                                              "with a fresh optimizer")
    ap.add_argument("--save-every", type=int)
    ap.add_argument("--lambda-foot", type=float, help="weight of MDM's foot-contact loss (preset: cpu 100)")
    ap.add_argument("--lambda-acc", type=float, help="weight of the joint-acceleration loss (preset: cpu 40)")
    ap.add_argument("--warmup-steps", type=int)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--device")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    scene_fn = None
    if args.furniture:
        from scenemi.data.rooms import FurnitureLibrary, room_scene_fn

        rooms = room_scene_fn(FurnitureLibrary.open(args.furniture))
        cut = int(args.room_fraction * 2**32)

        def scene_fn(window, seed):  # noqa: F811  (a fraction of the windows, fixed by their seed)
            return rooms(window, seed) if seed < cut else None

    # items (occupancy, BPS at every frame) are kept: a room costs about 0.3 s to build, and the
    # key masks, noise and diffusion steps are drawn afresh every step anyway
    ds = CorpusWindows(args.corpus, "train", scene_fn=scene_fn, cache=True, scene_cache=1 << 20)
    stats = None if (args.resume or args.init) else corpus_stats(args.corpus)
    tcfg = TRAIN_PRESETS[args.config].replace(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                              save_every=args.save_every, lambda_foot=args.lambda_foot,
                                              lambda_acc=args.lambda_acc, warmup_steps=args.warmup_steps)
    summary = train(ds, None if args.resume else args.config, tcfg, args.out, resume=args.resume, init=args.init,
                    device=args.device, stats=stats)
    summary.pop("bundle", None)
    summary.pop("records", None)
    print(json.dumps({k: v for k, v in summary.items() if isinstance(v, (int, float, str, type(None)))}, indent=2))


if __name__ == "__main__":
    main()
