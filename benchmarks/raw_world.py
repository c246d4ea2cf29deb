"""The raw world motion's two corrections, ``lean_correction`` and ``feet_on_floor``, against the truth.

    python benchmarks/raw_world.py [--results DIR] [--clips NAME|GLOB ...] [--truth DIR] [--json OUT]
                                   [--picture PNG --picture-clip NAME]

Reads what a workflow run left in ``--results`` (``hmr/motion_cam.npz``, ``camera/camera.json``,
``frames/video.json``; the end-to-end benchmark's folder by default) for every clip with a true
motion, and builds the raw world motion three times, as the ``raw_motion`` stage does: ``plain``
(neither correction), ``lean`` (:func:`stages.raw_motion.correct_lean`) and ``both`` (then
:func:`stages.raw_motion.put_feet_on_floor`, the default). Per clip and per version, on the frames
the truth covers:

* ``roll_deg``: the torso's median sideways roll (:func:`stages.raw_motion.torso_roll`); the
  truth's beside it;
* ``lean_error_deg``: the median angle, about the camera's horizontal axis, between the torso
  (pelvis to neck) and the truth's: the error the correction is after;
* ``pose_m``: pelvis-relative MPJPE in world axes (no rotation alignment: the body's pose and its
  orientation in the world);
* ``w_mpjpe100_m``, ``wa_mpjpe100_m``, ``rte_pct``: as ``benchmarks/end_to_end.py`` and
  ``benchmarks/world.py``;
* ``feet_gap_m``: left minus right toe stance height (:func:`stages.raw_motion.stance_heights`);
* ``toe_p90_m``: the 90th percentile of the lower toe's height (a body that floats).

``--picture`` draws one clip's skeletons, pelvis-centred, as seen along the camera's horizontal
axis (where the lean shows) at a few frames: plain, lean corrected, and the truth.

Takes a few seconds; it runs no stage.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import world  # noqa: E402  (grid_source_indices)
from end_to_end import TRUTH, clips_with_truth  # noqa: E402
from pipeline.formats import read_video_json  # noqa: E402
from pipeline.paths import Layout  # noqa: E402
from scenemi.core import metrics as M  # noqa: E402
from scenemi.core.motion import load_motion  # noqa: E402
from scenemi.core.skeleton import FOOT_JOINTS, JOINT_INDEX  # noqa: E402
from stages import raw_motion as rm  # noqa: E402

NECK = JOINT_INDEX["neck"]


def _angle_about(u: np.ndarray, w: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(T,) degrees from ``u`` to ``w`` (T, 3) about ``axes`` (T, 3, unit), both projected on its plane."""
    u = u - (u * axes).sum(-1, keepdims=True) * axes
    w = w - (w * axes).sum(-1, keepdims=True) * axes
    return np.degrees(np.arctan2((np.cross(u, w) * axes).sum(-1), (u * w).sum(-1)))


VERSIONS = ("plain", "lean", "both")


def _versions(clip: str, results: Path):
    """(video, cam2world, {version: motion}, records): the clip's raw world motion, per source frame."""
    lay = Layout(results)
    cam = load_motion(lay.motion_cam(clip))
    cam2world = rm.load_cam2world(lay.camera_json(clip), len(cam))
    plain = rm.to_world(cam, cam2world)
    lean, lean_rec = rm.correct_lean(plain, cam2world)
    both, floor_rec = rm.put_feet_on_floor(lean, cam2world)
    return (read_video_json(lay.video_json(clip)), cam2world, {"plain": plain, "lean": lean, "both": both},
            {"lean": lean_rec, "feet_on_floor": floor_rec})


def picture(path: Path, clip: str, results: Path, truth: Path, n: int = 5) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenemi.core.skeleton import PARENTS

    video, cam2world, motions, recs = _versions(clip, results)
    plain, corrected, rec = motions["plain"], motions["lean"], recs["lean"]
    true = load_motion(truth / f"{clip}.motion.npz")
    frames = np.linspace(0, min(len(plain), len(true)) - 1, n + 2).astype(int)[1:-1]
    fig, axs = plt.subplots(1, n, figsize=(2.2 * n, 3.6), sharey=True)
    for ax, t in zip(axs, frames):
        a = cam2world[t, :3, 0] / np.linalg.norm(cam2world[t, :3, 0])
        side = np.cross([0.0, 0.0, 1.0], a)
        side /= np.linalg.norm(side)
        for m, colour, label in ((plain, "tab:red", "raw, as estimated"), (corrected, "tab:blue", "raw, lean corrected"),
                                 (true, "0.35", "truth")):
            J = m.joints[t] - m.joints[t, 0]
            x, z = J @ side, J[:, 2]
            for j, p in enumerate(PARENTS):
                if p >= 0:
                    ax.plot([x[p], x[j]], [z[p], z[j]], color=colour, lw=2 if colour != "0.35" else 1.5,
                            ls="-" if colour != "0.35" else "--", label=label if j == 1 else None)
        ax.set_aspect("equal")
        ax.set_xlim(-0.6, 0.6)
        ax.set_title(f"frame {t}", fontsize=9)
        ax.axhline(-0.9, color="0.8", lw=1)
    axs[0].legend(loc="upper left", fontsize=7, frameon=False)
    fig.suptitle(f"{clip}: seen along the camera's horizontal axis, pelvis-centred; turned {rec['angle_deg']:+.1f} deg",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def evaluate_clip(clip: str, results: Path, truth: Path) -> dict:
    video, cam2world, motions, recs = _versions(clip, results)
    true = load_motion(truth / f"{clip}.motion.npz")
    row: dict = {"clip": clip, "records": recs}
    for name, m in motions.items():
        g = rm.to_grid(m, video["frame_times"])
        idx = world.grid_source_indices(video, g)
        inside = (idx >= 0) & (idx < len(true))
        v = np.asarray(g.valid, bool) & inside
        v[inside] &= np.asarray(true.valid, bool)[idx[inside]]
        G = np.zeros_like(g.joints)
        G[inside] = true.joints[idx[inside]]
        J, Gv = g.joints[v], G[v]
        # the camera's x axis on the grid frames: the source frame nearest each tick
        ticks = rm.grid_ticks(video["frame_times"])
        src = np.clip(np.searchsorted(ticks, np.arange(len(g))), 0, len(ticks) - 1)
        axes = cam2world[src, :3, 0][v]
        axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        gap = rm.stance_heights(g, v)
        w = M.compute_world_metrics(g.joints, G, g.fps, valid=v)
        row[name] = {
            "roll_deg": float(np.median(rm.torso_roll(J))),
            "lean_error_deg": float(np.median(np.abs(_angle_about(J[:, NECK] - J[:, 0], Gv[:, NECK] - Gv[:, 0], axes)))),
            "pose_m": float(np.linalg.norm((J - J[:, :1]) - (Gv - Gv[:, :1]), axis=-1).mean()),
            "w_mpjpe100_m": w["w_mpjpe100"], "wa_mpjpe100_m": w["wa_mpjpe100"], "rte_pct": w["rte"],
            "feet_gap_m": float(gap[0] - gap[1]),
            "toe_p90_m": float(np.percentile(J[:, list(FOOT_JOINTS), 2].min(axis=1), 90)),
        }
        if name == "plain":
            row["truth_roll_deg"] = float(np.median(rm.torso_roll(Gv)))
    return row


def markdown(rows: list[dict]) -> str:
    lines = ["| clip | lean turned (deg) | torso roll plain / lean (truth), deg | lean error plain / lean, deg "
             "| pose error plain / lean, m | feet slid (median, cm) | W-MPJPE100 plain / lean / both, m "
             "| WA-MPJPE100 plain / lean / both, m | RTE plain / lean / both, % | lower toe p90 plain / both, cm |",
             "|" + "---|" * 10]
    for r in rows:
        a, b, c = r["plain"], r["lean"], r["both"]
        lean, floor = r["records"]["lean"], r["records"]["feet_on_floor"]
        turned = f"{lean['angle_deg']:+.1f}" if lean["applied"] else "no (" + lean["reason"].split(":")[0] + ")"
        slid = f"{100 * floor['slide_median_m']:.1f}" if floor["applied"] else "no"
        three = lambda k, f="{:.3f}": " / ".join(f.format(x[k]) for x in (a, b, c))  # noqa: E731
        lines.append(f"| {r['clip']} | {turned} | {a['roll_deg']:.1f} / {b['roll_deg']:.1f} ({r['truth_roll_deg']:.1f}) "
                     f"| {a['lean_error_deg']:.1f} / {b['lean_error_deg']:.1f} | {a['pose_m']:.3f} / {b['pose_m']:.3f} "
                     f"| {slid} | {three('w_mpjpe100_m')} | {three('wa_mpjpe100_m')} | {three('rte_pct', '{:.1f}')} "
                     f"| {100 * a['toe_p90_m']:.0f} / {100 * c['toe_p90_m']:.0f} |")
    mean = {k: [np.mean([r[v][k] for r in rows]) for v in VERSIONS]
            for k in ("lean_error_deg", "pose_m", "w_mpjpe100_m", "wa_mpjpe100_m", "rte_pct")}
    lines.append("")
    lines.append(f"mean over {len(rows)} clips, plain / lean / both: lean error " + " / ".join(f"{x:.1f}" for x in mean["lean_error_deg"])
                 + " deg, pose error " + " / ".join(f"{x:.3f}" for x in mean["pose_m"])
                 + " m, W-MPJPE100 " + " / ".join(f"{x:.3f}" for x in mean["w_mpjpe100_m"])
                 + " m, WA-MPJPE100 " + " / ".join(f"{x:.3f}" for x in mean["wa_mpjpe100_m"])
                 + " m, RTE " + " / ".join(f"{x:.1f}" for x in mean["rte_pct"]) + " %")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=REPO / "results_end_to_end")
    ap.add_argument("--clips", nargs="*", help="clip names or globs (default: every clip with a true motion)")
    ap.add_argument("--truth", type=Path, default=TRUTH)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--picture", type=Path, help="PNG of one clip's skeletons, plain / lean corrected / truth")
    ap.add_argument("--picture-clip", default="track_walk")
    args = ap.parse_args(argv)
    rows = [evaluate_clip(c, args.results, args.truth) for c in clips_with_truth(args.truth, args.clips)
            if Layout(args.results).motion_cam(c).is_file()]
    if not rows:
        raise SystemExit(f"raw_world.py: no clip with hmr/motion_cam.npz in {args.results}")
    print(markdown(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.picture:
        picture(args.picture, args.picture_clip, args.results, args.truth)
        print(f"picture: {args.picture}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
