"""Speed of the motion core: FK + skinning, IK, and mocap import.

    python benchmarks/core.py [--bandai DIR] [--frames 10000] [--ik-frames 1000] [--threads N]

``--bandai`` is a folder of BVH files (e.g. the Bandai Namco Research Motion Dataset's
``dataset-1``); without it the import benchmark is skipped. Prints one JSON object.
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

from scenemi.core import rotations as rot
from scenemi.core.body import BodyModel
from scenemi.core.ik import inverse_kinematics
from scenemi.core.skeleton import NUM_JOINTS, Skeleton, forward_kinematics


def timed(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bandai", type=Path)
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--ik-frames", type=int, default=1_000)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    sk = Skeleton.default()
    body = BodyModel.load()
    res = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
                      f"{torch.get_num_threads()} threads"}

    T = args.frames
    R = torch.from_numpy(rot.axis_angle_to_matrix(rng.normal(scale=0.3, size=(T, NUM_JOINTS, 3)))).float()
    tr = torch.from_numpy(rng.normal(size=(T, 3))).float()
    off = torch.from_numpy(sk.offsets).float()
    res["fk_s"], _ = timed(lambda: forward_kinematics(R, tr, off))
    res["fk_skinning_s"], V = timed(lambda: body.pose(R, tr, sk), repeat=2)
    res["fk_skinning_frames"] = T
    res["vertices"] = int(V.shape[1])

    n = args.ik_frames
    J = forward_kinematics(R[:n].double(), tr[:n].double(), torch.from_numpy(sk.offsets))[0].numpy()
    res["ik_s"], _ = timed(lambda: inverse_kinematics(J, sk))
    res["ik_frames"] = n
    res["ik_frames_per_s"] = round(n / res["ik_s"])

    if args.bandai:
        from scenemi.core.io.bvh import bvh_global, read_bvh
        from scenemi.core.retarget import import_bvh

        files = sorted(args.bandai.glob("*.bvh"))
        t = time.perf_counter()
        frames = sum(len(bvh_global(read_bvh(f))[0]) for f in files)
        res["bvh_parse_fk_s"] = time.perf_counter() - t
        t = time.perf_counter()
        for f in files:
            import_bvh(f)
        res["bvh_import_smpl22_s"] = time.perf_counter() - t
        res["bvh_files"], res["bvh_frames"] = len(files), frames
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in res.items()}, indent=2))


if __name__ == "__main__":
    main()
