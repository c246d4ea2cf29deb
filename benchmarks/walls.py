"""The walls of the objects stage (:mod:`stages.objects.walls`) against the rendered clips' true wall.

    python benchmarks/walls.py --results RESULTS [--truth samples/ground_truth] [--json OUT]

For every clip of a workflow results folder whose truth (``<clip>.camera.json``) has a wall, the
floor's far-edge lines of its ``detect/objects.json`` go through the wall steps with the clip's
``camera/camera.json`` and raw motion, as the objects stage runs them with ``objects_walls: true``
(detect results written before ``work_scale`` was recorded get it from the image size). Each
wall kept is mapped into the true world by the camera (``benchmarks/scene.py``'s alignment) and
compared with the true back wall (the plane y = ``wall.y``):

* ``tilt_deg``: the angle between the two walls' normals;
* ``dist_err_m``: the distance from the true pelvis (mean over the frames) to our wall minus that
  to the true wall (> 0: ours stands too far; < 0: too near, where it can meet the body);
* ``pushed_m``: how far the raw body moved it back.

A line that no wall comes of says why (the floor's reach, too far, given way to the body).
Prints a Markdown table; ``--json`` writes the rows.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]

from pipeline.paths import Layout  # noqa: E402
from scenemi.core.motion import load_motion  # noqa: E402
from scene import alignment, apply  # noqa: E402
from stages.detect.regions import working_scale  # noqa: E402
from stages.objects import walls  # noqa: E402
from stages.objects.stage import read_camera  # noqa: E402

TRUTH = REPO / "samples" / "ground_truth"


def clip_walls(clip: str, results: Path, truth_dir: Path = TRUTH) -> list[dict]:
    lay = Layout(results)
    det = json.loads(lay.detect_json(clip).read_text())
    W, H = int(det["width"]), int(det["height"])
    floor = dict(det.get("floor") or {})
    floor["far_edge"] = {"work_scale": working_scale(W, H), **(floor.get("far_edge") or {})}
    cam = read_camera(lay.camera_json(clip), W, H, logging.getLogger("benchmarks.walls"))   # frame 0's pose
    raw = load_motion(lay.motion_raw(clip))
    J = np.asarray(raw.joints)[np.asarray(raw.valid, bool)]
    tcam = json.loads((truth_dir / f"{clip}.camera.json").read_text())
    A = alignment(tcam["cam2world"], cam.cam2world)
    true_n, true_y = np.asarray(tcam["wall"]["normal"], float), float(tcam["wall"]["y"])
    pelvis = load_motion(truth_dir / f"{clip}.motion.npz").joints[:, 0].mean(0)
    rows = []
    feet = walls.walls_of_floor(floor, cam, J)
    for k, foot in enumerate(feet):
        row = {"clip": clip, "line": k, "columns": foot["columns"]}
        if "dropped" in foot:
            rows.append({**row, "dropped": foot["dropped"]})
            continue
        p0, p1 = apply(A, [[*foot["p0"], 0.0], [*foot["p1"], 0.0]])
        n = A[:3, :3] @ np.r_[foot["normal"], 0.0]
        tilt = float(np.degrees(np.arccos(np.clip(abs(n @ true_n), 0.0, 1.0))))
        d_ours = abs(float((pelvis - p0) @ n))
        d_true = abs(true_y - float(pelvis[1]))
        rows.append({**row, "length_m": float(np.linalg.norm(p1 - p0)), "tilt_deg": tilt,
                     "dist_err_m": d_ours - d_true, "true_dist_m": d_true, "pushed_m": foot["pushed_m"]})
    if not feet:
        rows.append({"clip": clip, "line": None, "dropped": "no far-edge line"})
    return rows


def markdown(rows: list[dict]) -> str:
    out = ["| clip | line | columns | wall | length (m) | tilt (deg) | distance error (m) | true distance (m) | pushed (m) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "dropped" in r:
            out.append(f"| {r['clip']} | {r['line']} | {r.get('columns', '')} | dropped: {r['dropped']} | | | | | |")
        else:
            out.append(f"| {r['clip']} | {r['line']} | {r['columns']} | kept | {r['length_m']:.2f} | {r['tilt_deg']:.1f} "
                       f"| {r['dist_err_m']:+.2f} | {r['true_dist_m']:.2f} | {r['pushed_m']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, required=True)
    ap.add_argument("--truth", type=Path, default=TRUTH)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rows = []
    for tc in sorted(args.truth.glob("*.camera.json")):
        clip = tc.name[: -len(".camera.json")]
        if "wall" not in json.loads(tc.read_text()) or not Layout(args.results).detect_json(clip).is_file():
            continue
        rows += clip_walls(clip, args.results, args.truth)
    if not rows:
        print(f"walls.py: no clip of {args.results} has detect results and a true wall", file=sys.stderr)
        return 1
    print(markdown(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
