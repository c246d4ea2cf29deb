"""The ``scenemi`` command line. Subcommands arrive with the stages that implement them.

    scenemi convert IN OUT [--asf SKELETON.asf] [--fps 30]
    scenemi metrics MOTION [--scene MESH] [--reference MOTION] [--keyframes N]

Bad input ends with one line naming the file and the problem, and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import sys

from scenemi.errors import InputError


def _convert(args) -> dict:
    from scenemi.retarget import export_motion, import_motion

    motion = import_motion(args.input, asf=args.asf, fps=args.fps)
    export_motion(args.output, motion)
    return {"output": args.output, "frames": len(motion), "fps": motion.fps,
            "height_m": round(motion.skeleton.height(), 3), "source_skeleton": motion.meta.get("source_skeleton")}


def _metrics(args) -> dict:
    import numpy as np

    from scenemi.metrics import compute_metrics
    from scenemi.retarget import import_motion

    motion = import_motion(args.motion, asf=args.asf)
    reference = key_frames = None
    if args.reference:
        ref = import_motion(args.reference, asf=args.asf)
        if len(ref) != len(motion):
            raise InputError(args.reference, f"has {len(ref)} frames, the motion has {len(motion)}")
        reference = ref.joints
    if args.keyframes:
        if args.keyframes < 1:
            raise InputError(None, f"--keyframes must be a positive interval, got {args.keyframes}")
        key_frames = np.unique(np.r_[np.arange(0, len(motion), args.keyframes), len(motion) - 1])
    vertices = scene = None
    if args.scene:
        from scenemi.body import BodyModel
        from scenemi.scene import load_scene

        scene = load_scene(args.scene)
        vertices = BodyModel.load().pose(motion.local_rotmats, motion.transl, motion.skeleton)
        vertices = vertices.numpy() if hasattr(vertices, "numpy") else vertices
    return compute_metrics(motion.joints, motion.fps, reference=reference, key_frames=key_frames,
                           vertices=vertices, scene=scene, valid=motion.valid)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scenemi", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("convert", help="convert motion formats by extension (.bvh, .amc with --asf, .npz)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--asf", help="ASF skeleton for an .amc input")
    c.add_argument("--fps", type=float, default=30.0, help="output frame rate for mocap imports (default 30)")
    c.set_defaults(func=_convert)

    m = sub.add_parser("metrics", help="print a motion's metrics as JSON")
    m.add_argument("motion")
    m.add_argument("--scene", help="scene mesh (.ply/.obj/.glb) or SDF (.npz, PROX .json) for collision metrics")
    m.add_argument("--reference", help="ground-truth motion of the same length, for MPJE")
    m.add_argument("--keyframes", type=int, help="keyframe interval N (frames 0, N, 2N, ... and the last) for mpje_key")
    m.add_argument("--asf", help="ASF skeleton when the inputs are .amc")
    m.set_defaults(func=_metrics)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        out = args.func(args)
    except InputError as e:
        print(f"scenemi {args.command}: error: {e}", file=sys.stderr)
        return 2
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
