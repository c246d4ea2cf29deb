"""Train SceneMI on a corpus built by ``scripts/build_corpus.py``, optionally in synthetic rooms.

    python scripts/train_corpus.py CORPUS_DIR --out runs/cpu [--config cpu] [--steps 20000]
        [--furniture FURNITURE_DIR] [--room-fraction 0.5] [--resume runs/cpu/checkpoint.pt]
        [--threads N] [--init scenemi/assets/scenemi_cpu.safetensors] [--max-minutes M]
        [--aug-bones 0.1 0.05] [--aug-speed 0.8 1.25] [--rooms ROOMS.jsonl] [--balance-sources 0.5]
        [--lambda-pen 20] [--shortcut-boost 5] [--short-clips 30] [--grid-centre keys]
        [--select-on cmu --select-every 250]

A chunk: ``--max-minutes`` stops the run with a resumable ``checkpoint.pt`` (and the EMA weights
exported); ``--resume OUT/checkpoint.pt`` continues it with the run's own settings, exactly, given
the same windows: repeat the dataset's options (``--rooms``, ``--furniture``, ``--short-clips``).

``--select-on SET[,SET...]`` scores the EMA weights every ``--select-every`` steps on windows of a held-out
evaluation set (``scenemi.data.corpus.EVAL_SETS``; :class:`scenemi.model.select.HeldOutScore`: the
default output's MPJE-all over slerp interpolation's, noisy keys every 15 and clean keys every
60 frames; several sets: the mean of their scores) and keeps the best in ``OUT/best.safetensors``.
Report on the other sets: a set selected on is no longer held out.

With ``--furniture`` a ``--room-fraction`` of the training windows (chosen by their seed, so the
same windows every epoch) get a deterministic synthetic room from ``scenemi.data.rooms``; the others
train without scene, which also teaches the unconditional branch used by guidance. Placing a
room costs 0.4-3 s here, paid once per window in the first epoch; ``--rooms`` reads rooms placed
beforehand, in parallel, by ``scripts/build_rooms.py`` (shortcut rooms among them) instead.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from scenemi.data.corpus import CorpusWindows, corpus_stats
from scenemi.model.train import TRAIN_PRESETS, TrainConfig, train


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
    ap.add_argument("--rooms", type=Path, help="rooms placed beforehand by scripts/build_rooms.py (with --furniture): "
                                               "the windows it holds get their room, the others none")
    ap.add_argument("--resume", type=Path, help="continue a run from its checkpoint.pt")
    ap.add_argument("--init", type=Path, help="start from these weights (e.g. scenemi/assets/scenemi_cpu.safetensors) "
                                              "with a fresh optimizer")
    ap.add_argument("--save-every", type=int)
    ap.add_argument("--lambda-foot", type=float, help="weight of MDM's foot-contact loss (preset: cpu 100)")
    ap.add_argument("--lambda-acc", type=float, help="weight of the joint-acceleration loss (preset: cpu 40)")
    ap.add_argument("--warmup-steps", type=int)
    ap.add_argument("--max-minutes", type=float,
                    help="train a chunk: stop after this many minutes with a resumable checkpoint.pt "
                         "(continue with --resume; the schedule is that of --steps)")
    ap.add_argument("--aug-bones", type=float, nargs=2, metavar=("GLOBAL", "PART"),
                    help="bone-length augmentation: half-widths of the global and per-part factors (e.g. 0.1 0.05)")
    ap.add_argument("--aug-speed", type=float, nargs=2, metavar=("MIN", "MAX"),
                    help="time-warp augmentation: tempo factors (e.g. 0.8 1.25)")
    ap.add_argument("--balance-sources", type=float, metavar="A",
                    help="draw a window of a source with n windows with weight n^-A (0: all windows alike, "
                         "1: all sources alike; 0.5 gives HDM05 9%% of the 4x corpus's draws instead of 1%%)")
    ap.add_argument("--lambda-pen", type=float,
                    help="weight of the scene-penetration loss (body points reaching into the occupancy grid's "
                         "furniture beyond the truth's; 0: off, as in the presets)")
    ap.add_argument("--shortcut-boost", type=float,
                    help="with --rooms: draw the windows whose room is a shortcut room this many times as often")
    ap.add_argument("--sparse-keys-in-rooms", type=float, metavar="P",
                    help="with this probability a window with a room gets keys every 60 frames (the setting in "
                         "which the straight in-between crosses the furniture) instead of the usual mask")
    ap.add_argument("--short-clips", type=int, metavar="MIN_FRAMES",
                    help="train on clips shorter than a window too, from this many frames: one window each, "
                         "held at its last pose, the losses on its real frames only (HDM05's takes are mostly 1-4 s)")
    ap.add_argument("--grid-centre", choices=("first", "keys"),
                    help="centre the occupancy grid on the window's first pelvis (the paper's, the presets') or "
                         "on the box of its keys' pelvis (a 4 s walk leaves the first); with --init the new "
                         "layer that tells the network where its grid is starts at zero. Default: the "
                         "checkpoint's with --resume / --init, else the preset's")
    ap.add_argument("--select-on", metavar="SET[,SET]", help="keep the weights best on this evaluation set "
                                                            "(e.g. cmu; several joined by commas: the mean of "
                                                            "their scores) in OUT/best.safetensors")
    ap.add_argument("--select-every", type=int, default=250, help="score the weights every this many steps")
    ap.add_argument("--select-windows", type=int, default=8, help="windows of the set scored (at most)")
    ap.add_argument("--select-steps", type=int, default=25, help="respaced sampling steps of a score")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--device")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    scene_fn = None
    if args.rooms:
        from scenemi.data.rooms import FurnitureLibrary, PrecomputedRooms

        if not args.furniture:
            ap.error("--rooms needs --furniture (the geometry of the rooms' items)")
        scene_fn = PrecomputedRooms(args.rooms, FurnitureLibrary.open(args.furniture))
    elif args.furniture:
        from scenemi.data.rooms import FurnitureLibrary, room_scene_fn

        rooms = room_scene_fn(FurnitureLibrary.open(args.furniture))
        cut = int(args.room_fraction * 2**32)

        def scene_fn(window, seed):  # noqa: F811  (a fraction of the windows, fixed by their seed)
            return rooms(window, seed) if seed < cut else None

    # items (occupancy, BPS at every frame) are kept: a room costs about 0.3 s to build, and the
    # key masks, noise and diffusion steps are drawn afresh every step anyway; so the scenes need
    # not be kept: each holds an open3d RaycastingScene, and with every room of 211 steps alive
    # (some 1,700) open3d segfaulted in that constructor
    from scenemi.model.checkpoint import load_checkpoint
    from scenemi.model.nn import get_config

    model_config = get_config(args.config)
    start = load_checkpoint(args.resume or args.init) if (args.resume or args.init) else None
    if start is not None:
        model_config = start["model_config_obj"]
    if args.grid_centre:
        model_config = model_config.replace(grid_centre=args.grid_centre)
    ds = CorpusWindows(args.corpus, "train", scene_fn=scene_fn, cache=True, scene_cache=64,
                       min_frames=args.short_clips, grid_centre=model_config.grid_centre)
    stats = None if (args.resume or args.init) else corpus_stats(args.corpus)
    tcfg = TRAIN_PRESETS[args.config].replace(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                              save_every=args.save_every, lambda_foot=args.lambda_foot,
                                              lambda_acc=args.lambda_acc, warmup_steps=args.warmup_steps,
                                              balance_sources=args.balance_sources, lambda_pen=args.lambda_pen,
                                              shortcut_boost=args.shortcut_boost,
                                              p_sparse_scene=args.sparse_keys_in_rooms)
    if args.aug_bones:
        tcfg = tcfg.replace(aug_bone_global=args.aug_bones[0], aug_bone_part=args.aug_bones[1])
    if args.aug_speed:
        tcfg = tcfg.replace(aug_speed_min=args.aug_speed[0], aug_speed_max=args.aug_speed[1])
    if args.resume:   # a chunk continues with the run's own settings
        tcfg = TrainConfig.of_checkpoint(start, args.resume) or tcfg
        if args.steps:
            tcfg = tcfg.replace(steps=args.steps)
    select = None
    if args.select_on:
        from scenemi.model.select import CombinedScore

        select = CombinedScore.from_corpus(args.corpus, args.select_on, args.select_windows, steps=args.select_steps)
    summary = train(ds, None if args.resume else model_config, tcfg, args.out, resume=args.resume, init=args.init,
                    device=args.device, stats=stats,
                    max_seconds=None if args.max_minutes is None else 60.0 * args.max_minutes,
                    select=select, select_every=args.select_every)
    summary.pop("bundle", None)
    summary.pop("records", None)
    print(json.dumps({k: v for k, v in summary.items() if isinstance(v, (int, float, str, dict, type(None)))},
                     indent=2))


if __name__ == "__main__":
    main()
