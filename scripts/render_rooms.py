#!/usr/bin/env python
"""Synthetic rooms around real mocap clips: PNGs for docs/training.md and the room statistics.

    .venv/bin/python scripts/render_rooms.py FURNITURE_DIR [MOCAP_FILES...] --out docs/rooms/

FURNITURE_DIR is a furniture catalogue folder (``INDEX.tsv`` + OBJ files, e.g. the Sweet Home 3D
BlendSwap-CC-0 catalogue) or a cache ``.npz`` written by ``FurnitureLibrary.save``. Each mocap
file (``.bvh``, ``.amc`` with its ASF found beside it or given by ``--asf``, ``.npz``) gives one
``room_<name>.png`` (clips longer than ``--max-frames`` are cut to the 121 frames around their
middle); ``--sit`` adds ``room_synthetic_sit.png`` (no mocap of ours sits on anything). Then
``--stats N`` rooms (the clips in turn, seeds 0, 1, ...) are built and measured: the collision
frame ratio of the posed body surface against the furniture and walls (and, apart, against the
floor slab), the smallest distance from the swept body to the furniture, the gaps of all objects
and the build time per room. The statistics are printed as JSON (and written with ``--json``).

``--kind shortcut`` builds shortcut rooms instead (an object across the interpolation of the key
poses, every ``--key-every`` frames, clear of the true motion): a clip without a shortcut (a
straight walk) is reported and not rendered, and the statistics add the fraction of windows that
get one and the collision frame ratio of the key interpolation beside that of the true motion.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def find_asf(amc: Path, asf: str | None) -> Path | None:
    if asf:
        return Path(asf)
    cands = sorted(amc.parent.glob("*.asf")) + sorted(amc.parent.glob("*.ASF"))
    prefix = "_".join(amc.stem.split("_")[:2])                     # HDM05: HDM_bd_... -> HDM_bd.asf
    for c in cands:
        if c.stem == prefix:
            return c
    return cands[0] if len(cands) == 1 else None


def load_clip(path: Path, asf: str | None, max_frames: int, window: int = 121):
    from scenemi.core.retarget import import_motion

    m = import_motion(path, asf=find_asf(path, asf) if path.suffix.lower() == ".amc" else None)
    if len(m) > max_frames:
        s = (len(m) - window) // 2
        m = m.slice(s, s + window)
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("furniture", help="catalogue folder with INDEX.tsv, or a library cache .npz")
    ap.add_argument("mocap", nargs="*", help="motion files (.bvh, .amc, .npz)")
    ap.add_argument("--out", default="docs/rooms", help="output folder for the PNGs")
    ap.add_argument("--asf", help="skeleton for .amc files (default: the ASF beside each)")
    ap.add_argument("--cache", help="write the loaded library to this .npz (reused when it exists)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first rendered room (then +1 per clip)")
    ap.add_argument("--sit", action="store_true", help="also render a synthetic sitting motion")
    ap.add_argument("--stats", type=int, default=20, help="rooms to measure (0: none)")
    ap.add_argument("--max-frames", type=int, default=180)
    ap.add_argument("--json", help="write the statistics here")
    ap.add_argument("--kind", choices=("around", "shortcut"), default="around",
                    help="furniture around the motion, or across the key interpolation's shortcut")
    ap.add_argument("--key-every", type=int, default=60, help="frames between keys (--kind shortcut)")
    args = ap.parse_args(argv)

    from scenemi.core.body import BodyModel
    from scenemi.core.metrics import collision
    from scenemi.data.rooms import (FurnitureLibrary, NoShortcut, render_room, synthesize_room,
                                    synthetic_sit_motion)
    from scenemi.core.baselines import interpolate

    room_kw = {"kind": args.kind, "key_every": args.key_every}

    src = Path(args.furniture)
    t0 = time.perf_counter()
    if src.suffix == ".npz":
        lib = FurnitureLibrary.from_cache(src)
    elif args.cache and Path(args.cache).is_file():
        lib = FurnitureLibrary.from_cache(args.cache)
    else:
        lib = FurnitureLibrary.load(src)
        if args.cache:
            lib.save(args.cache)
    print(f"{lib} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    for sid, why in lib.skipped:
        print(f"  skipped {sid}: {why}", file=sys.stderr)
    body = BodyModel.load()
    clips = [(Path(p).stem, load_clip(Path(p), args.asf, args.max_frames)) for p in args.mocap]
    if args.sit:
        clips.append(("synthetic_sit", synthetic_sit_motion()))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    synthesize_room(clips[0][1], lib, 0, body) if clips else None       # warm-up (lazy caches)
    for k, (name, m) in enumerate(clips):
        seed = args.seed + k                   # one seed per clip (a seed alone fixes the first draws)
        try:
            spec = synthesize_room(m, lib, seed, body, **room_kw)
        except NoShortcut as exc:
            print(f"{name}: no shortcut room ({exc})", file=sys.stderr)
            continue
        png = out / (f"room_{name}.png" if args.kind == "around" else f"room_{args.kind}_{name}.png")
        title = (f"{name}: {spec.motion['activity']}, {len(m)} frames, path {spec.motion['path_length_m']:.2f} m; "
                 f"support: {spec.motion['support']['type']}"
                 + (f" ({spec.motion['support']['reason']})" if spec.motion['support'].get('reason') else "")
                 + f"; seed {seed}"
                 + (f"; {args.kind} room, keys every {args.key_every}" if args.kind != "around" else ""))
        render_room(spec, lib, m, png, body, title=title)
        print(f"{png}  {png.stat().st_size / 1024:.0f} KB  {[o['name'] for o in spec.objects]}", file=sys.stderr)

    def posed(motion):
        return body.pose(motion.local_rotmats.astype(np.float32), motion.transl.astype(np.float32), motion.skeleton)

    stats = {}
    real = [c for c in clips if c[0] != "synthetic_sit"] or clips
    if args.stats and real:
        rows = []
        for i in range(args.stats):
            name, m = real[i % len(real)]
            seed = i // len(real)
            verts = posed(m)
            t = time.perf_counter()
            try:
                spec = synthesize_room(m, lib, seed, body, vertices=verts, **room_kw)
            except NoShortcut as exc:
                rows.append({"clip": name, "seed": seed, "frames": len(m), "build_s": round(time.perf_counter() - t, 3),
                             "shortcut": False, "reason": str(exc)})
                continue
            dt = time.perf_counter() - t
            furn = spec.scene(lib, floor=False, walls=False)
            col = collision(verts, spec.scene(lib, floor=False, walls=True))
            col_floor = collision(verts, spec.scene(lib, floor=True, walls=False))
            _, dist = furn.nearest(verts.reshape(-1, 3))
            extra = {}
            if args.kind == "shortcut":
                sc = spec.motion["shortcut"]
                icol = collision(posed(interpolate(m, sc["keys"])), spec.scene(lib, floor=False, walls=True))
                extra = {"shortcut": True, "deviation_m": sc["deviation_m"],
                         "interp_collision_frame_ratio": round(icol["collision_frame_ratio"], 4),
                         "interp_penetration_max_m": round(icol["penetration_max"], 4)}
            rows.append({"clip": name, "seed": seed, "frames": len(m), "build_s": round(dt, 3), **extra,
                         "objects": len(spec.objects), "activity": spec.motion["activity"],
                         "support": spec.motion["support"]["type"],
                         "collision_frame_ratio": col["collision_frame_ratio"],
                         "penetration_max_m": round(col["penetration_max"], 4),
                         "floor_collision_frame_ratio": round(col_floor["collision_frame_ratio"], 3),
                         "floor_penetration_max_m": round(col_floor["penetration_max"], 4),
                         "nearest_furniture_m": round(float(dist.min()), 4),
                         "gaps_m": [o["gap"] for o in spec.objects]})
        built = [r for r in rows if "objects" in r]         # all of them but windows without a shortcut
        stats = {"kind": args.kind, "windows": len(rows), "rooms": len(built)}
        if args.kind == "shortcut":
            stats["shortcut_fraction"] = round(len(built) / len(rows), 3)
            no = [r["build_s"] for r in rows if "objects" not in r]
            stats["no_shortcut_s_median"] = round(float(np.median(no)), 3) if no else None
        if built:
            gaps = np.concatenate([r["gaps_m"] for r in built if r["gaps_m"]] or [np.zeros(0)])
            bt = np.array([r["build_s"] for r in built])
            stats.update({
                "collision_frame_ratio_max": max(r["collision_frame_ratio"] for r in built),
                "penetration_max_m": max(r["penetration_max_m"] for r in built),
                "nearest_furniture_m_median": round(float(np.median([r["nearest_furniture_m"] for r in built])), 4),
                "object_gap_m_median": round(float(np.median(gaps)), 4) if len(gaps) else None,
                "object_gap_m_range": [round(float(gaps.min()), 4), round(float(gaps.max()), 4)] if len(gaps) else None,
                "objects_per_room_mean": round(float(np.mean([r["objects"] for r in built])), 2),
                "build_s_median": round(float(np.median(bt)), 3), "build_s_max": round(float(bt.max()), 3),
                "floor_collision_frame_ratio_mean": round(float(np.mean([r["floor_collision_frame_ratio"]
                                                                         for r in built])), 3),
                "floor_penetration_max_m": max(r["floor_penetration_max_m"] for r in built),
            })
            if args.kind == "shortcut":
                icr = np.array([r["interp_collision_frame_ratio"] for r in built])
                stats.update({"interp_collision_frame_ratio_mean": round(float(icr.mean()), 4),
                              "interp_collision_frame_ratio_range": [round(float(icr.min()), 4),
                                                                     round(float(icr.max()), 4)],
                              "interp_penetration_max_m_median": round(float(np.median(
                                  [r["interp_penetration_max_m"] for r in built])), 4)})
        stats["per_room"] = rows
        print(json.dumps({k: v for k, v in stats.items() if k != "per_room"}, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(stats, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
