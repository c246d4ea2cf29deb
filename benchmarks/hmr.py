"""Speed (and the headline quality numbers) of the ``segment`` and ``hmr`` stages on one video.

    python benchmarks/hmr.py VIDEO [--max-frames N] [--fov 60] [--keep DIR]

VIDEO is a video file or an image folder. The frames are extracted first (``stages.frames``,
not timed), the intrinsics come from a horizontal field-of-view prior (``--fov``, degrees), then
``stages.segment`` and ``stages.hmr`` run once each, in this process, after MediaPipe has been
imported (its import, ~1 s with matplotlib, is reported on its own: a Snakemake job pays it once
per process). Prints one JSON object: frames per second of each stage (hmr: the pose loop alone
and the whole stage with PnP, IK and the overlay video), valid fraction, body height, median
reprojection error, the machine's load.

Target (docs/speed.md): hmr >= 20 frames/s at 720p on the 2-core development machine.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("video", type=Path)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--fov", type=float, default=60.0, help="horizontal field of view prior, degrees")
    ap.add_argument("--keep", type=Path, default=None, help="write the artifacts here (default: a temp folder)")
    args = ap.parse_args()

    t = time.perf_counter()
    import mediapipe  # noqa: F401  (timed on its own)
    from mediapipe.python.solutions import pose, selfie_segmentation  # noqa: F401
    t_import = time.perf_counter() - t

    from pipeline.logging import get_logger
    from scenemi.core.io.atomic import write_json
    from stages import frames, hmr, segment

    log = get_logger("benchmark")
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        rec = frames.run(args.video, work / "frames", {"max_frames": args.max_frames}, log=log)
        W, H, n = rec["width"], rec["height"], rec["n_frames"]
        f = (W / 2) / math.tan(math.radians(args.fov) / 2)
        write_json(work / "camera" / "intrinsics.json",
                   {"K": [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], "width": W, "height": H,
                    "fov_deg": args.fov, "method": "fov_prior (benchmark)"})

        t = time.perf_counter()
        seg = segment.run(work / "frames" / "video.json", work / "segment", {}, log=log)
        t_seg = time.perf_counter() - t

        t = time.perf_counter()
        meta = hmr.run(work / "frames" / "video.json", work / "camera" / "intrinsics.json",
                       work / "segment" / "segment.json", work / "hmr" / "landmarks.npz",
                       work / "hmr" / "motion_cam.npz", work / "hmr" / "overlay.mp4", {}, log=log)
        t_hmr = time.perf_counter() - t

    out = {
        "video": os.path.basename(os.fspath(args.video)),
        "frames": n, "size": [W, H],
        "mediapipe_import_s": round(t_import, 3),
        "segment": {"seconds": round(t_seg, 3), "fps": round(n / t_seg, 2), "tracks": len(seg["tracks"]),
                    "n_people": seg["n_people"], "background_coverage": seg["background"]["coverage"]},
        "hmr": {"seconds": round(t_hmr, 3), "fps": round(n / t_hmr, 2),
                "pose_loop_fps": meta["fps_achieved"]["pose"],
                "valid_fraction": round(meta["valid_fraction"], 4),
                "body_height_m": round(meta["body_height_m"], 3),
                "median_reproj_err_px": round(meta["median_reproj_err_px"], 2),
                "median_pnp_err_px": round(meta["median_pnp_err_px"], 2),
                "overlay_codec": meta["overlay_codec"], "crop": meta["crop"]},
        "target": {"hmr_fps": 20, "met": n / t_hmr >= 20},
        "machine": {"cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2),
                    "python": platform.python_version()},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
