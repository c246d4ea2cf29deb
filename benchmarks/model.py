"""Speed of the SceneMI model: a training step, and sampling one 121-frame window with guidance.

    python benchmarks/model.py [--config cpu] [--batch 32] [--threads N] [--device cpu|cuda]
                               [--skip-1000] [--train-steps 5]

Prints one JSON object: parameter counts of the ``paper`` and ``cpu`` configurations, seconds per
training step at the given batch (synthetic windows with a box scene, every loss term, AdamW),
and seconds per window for 50, 100 and 1000 sampling steps with classifier-free guidance
(conditional and unconditional passes batched, w = 2.5), plus the whole ``inbetween`` call
(scene features included) at 100 steps, without and with collision guidance (step 3). The network is untrained: speed does not depend on it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from scenemi.model.checkpoint import ModelBundle
from scenemi.model.diffusion import CosineSchedule
from scenemi.model.nn import CONFIGS, SceneMIDenoiser, parameter_counts
from scenemi.model.sampler import WindowBatch, inbetween, sample_windows
from scenemi.core.scene import Scene
from scenemi.data.synthetic import synthetic_motion
from scenemi.model.train import TRAIN_PRESETS, MotionWindowDataset, collate, compute_stats, training_losses


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--train-steps", type=int, default=5)
    ap.add_argument("--skip-1000", action="store_true")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    cfg = CONFIGS[args.config]
    res = {"machine": f"{_cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}, "
                      f"{torch.get_num_threads()} threads" + (f", {torch.cuda.get_device_name(dev)}" if dev.type == "cuda" else ""),
           "config": cfg.name, "device": str(dev),
           "parameters": {k: parameter_counts(k) for k in ("paper", "cpu")}}

    # ---- data: synthetic windows in a room with a box
    box = trimesh.creation.box(bounds=[[0.6, -0.4, 0.0], [1.4, 0.4, 0.8]])
    floor = trimesh.Trimesh(np.array([[-9, -9, 0], [9, -9, 0], [9, 9, 0], [-9, 9, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    scene = Scene.from_mesh(trimesh.util.concatenate([box, floor]))
    motions = [synthetic_motion(241, seed=s) for s in range(4)]
    ds = MotionWindowDataset(motions, scenes=scene, stride=30)
    t = time.perf_counter()
    items = [ds[i] for i in range(len(ds))]
    res["scene_features_s_per_window"] = (time.perf_counter() - t) / len(ds)
    stats = compute_stats(ds)

    # ---- one training step
    torch.manual_seed(0)
    net = SceneMIDenoiser(cfg).to(dev)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    sch = CosineSchedule(cfg.diffusion_steps)
    batch = collate([items[i % len(items)] for i in range(args.batch)])
    batch = {k: v.to(dev) for k, v in batch.items()}
    tc = TRAIN_PRESETS["cpu"]
    times = []
    for s in range(args.train_steps + 1):
        g = torch.Generator().manual_seed(s)
        _sync(dev)
        t = time.perf_counter()
        losses = training_losses(net, sch, batch, stats, tc, g)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        _sync(dev)
        times.append(time.perf_counter() - t)
    res["train_step_s"] = float(np.median(times[1:]))
    res["train_batch"] = args.batch

    # ---- sampling one window with guidance (a scene, so two passes per step, batched)
    net.eval()
    with torch.no_grad():                     # give the zero-initialised layers weights (speed only)
        for p in net.parameters():
            if not p.any():
                p.normal_(0, 0.02)
    bundle = ModelBundle(net, cfg, stats)
    it = items[0]
    mask = torch.zeros(1, cfg.window, dtype=torch.bool)
    mask[0, ::15] = True
    mask[0, -1] = True
    wb = WindowBatch(stats.normalise(torch.from_numpy(it["x"]))[None] * mask[..., None], mask,
                     torch.from_numpy(it["bps"])[None] * mask[..., None, None], torch.from_numpy(it["shape"])[None],
                     torch.from_numpy(it["occupancy"])[None], torch.tensor([True]),
                     grid_centre=torch.from_numpy(it["grid_centre"])[None])
    sample_windows(bundle, wb, steps=5)                                  # warm-up
    for steps in (50, 100) + (() if args.skip_1000 else (1000,)):
        _sync(dev)
        t = time.perf_counter()
        sample_windows(bundle, wb, steps=steps, guidance=2.5)
        _sync(dev)
        res[f"window_{steps}_steps_s"] = time.perf_counter() - t
    res["guided_pass_ms"] = 1000 * res["window_100_steps_s"] / 100
    m = motions[0].slice(0, cfg.window)
    t = time.perf_counter()
    inbetween(m, list(range(0, cfg.window, 15)), scene=scene, model=bundle, steps=100, key_validation=False)
    res["inbetween_100_steps_no_key_validation_s"] = time.perf_counter() - t
    t = time.perf_counter()
    inbetween(m, list(range(0, cfg.window, 15)), scene=scene, model=bundle, steps=100)
    res["inbetween_100_steps_s"] = time.perf_counter() - t   # the default: the thinned keys in the same batch
    t = time.perf_counter()
    inbetween(m, list(range(0, cfg.window, 15)), scene=scene, model=bundle, steps=100, collision_guidance=3.0)
    res["inbetween_100_steps_collision_guidance_s"] = time.perf_counter() - t
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}, indent=2))


if __name__ == "__main__":
    main()
