"""Stage ``evaluate``: raw against refined -> ``eval/metrics.json`` + ``metrics.png``, the 3D viewer
(``eval/viewer.html``) and the scene with the animated body for Blender (``eval/scene_motion.glb``).

Three motions on the same frames (the refined motion's valid span):

- ``raw``: the front end's world-frame estimate (``hmr/motion_raw.npz``);
- ``smoothed``: a plain temporal smoothing of the raw motion (:func:`scenemi.core.baselines.smooth`
  with the key pre-filter's widths): the baseline that shows what the model adds;
- ``refined``: SceneMI's result (``refine/motion.npz``).

Each gets DESIGN's metrics (:func:`scenemi.core.metrics.compute_metrics`: foot skating, accel,
jerk, collision frame ratio, penetration, contact with the reconstructed scene). The refined and
the smoothed motions also get their distance to the raw motion: at the key frames (``key_dist_*``,
the median and mean joint distance to the raw key poses) and over all frames (``raw_dist_mean_m``).
``change`` gives refined against raw in per cent.
"""
from __future__ import annotations

import logging
import os

import numpy as np

from pipeline.config import load_config
from scenemi.core.baselines import smooth
from scenemi.core.io.atomic import atomic_path, write_json
from scenemi.core.metrics import compute_metrics
from scenemi.core.motion import Motion, load_motion
from scenemi.errors import InputError

log = logging.getLogger("stages.evaluate")

HEADLINE = ("foot_skating", "jerk", "accel", "collision_frame_ratio", "penetration_max")


def _sub(m: Motion, frames: np.ndarray) -> Motion:
    return Motion(m.local_rotmats[frames], m.transl[frames], m.skeleton, m.fps, m.valid[frames], m.meta)


def distances(motion: Motion, raw: Motion, key_frames: np.ndarray) -> dict:
    """Joint distances to the raw motion: at the key frames (median, mean) and over all frames."""
    d = np.linalg.norm(motion.joints - raw.joints, axis=-1)        # (T, 22)
    ok = raw.valid & motion.valid
    kf = key_frames[ok[key_frames]]
    return {"key_dist_median_m": float(np.median(d[kf])), "key_dist_mean_m": float(d[kf].mean()),
            "raw_dist_mean_m": float(d[ok].mean())}


def motion_metrics(motions: dict[str, Motion], scene, key_frames: np.ndarray, body=None) -> dict:
    """{name: metrics} on each motion's valid frames; collision against ``scene`` when given."""
    out = {}
    if scene is not None and body is None:
        from scenemi.core.body import BodyModel

        body = BodyModel.load()
    for name, m in motions.items():
        vertices = None
        if scene is not None:
            vertices = np.asarray(body.pose(m.local_rotmats, m.transl, m.skeleton))
        out[name] = compute_metrics(m.joints, m.fps, vertices=vertices, scene=scene, valid=m.valid)
        if name != "raw":
            out[name].update(distances(m, motions["raw"], key_frames))
    return out


def change(raw: dict, refined: dict) -> dict:
    """Refined against raw, per cent (negative: lower)."""
    return {k: (100.0 * (refined[k] - raw[k]) / raw[k]) if raw.get(k) else None
            for k in HEADLINE if k in raw and k in refined}


def plot(path, metrics: dict, motions: dict[str, Motion], title: str) -> None:
    """Bars of the headline metrics per motion, and per-frame joint speed and pelvis height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(metrics)
    colours = {"raw": "tab:red", "smoothed": "tab:gray", "refined": "tab:blue"}
    keys = [k for k in ("foot_skating", "jerk", "collision_frame_ratio", "penetration_max") if k in metrics[names[0]]]
    fig = plt.figure(figsize=(12, 6.5))
    for i, k in enumerate(keys):
        ax = fig.add_subplot(2, len(keys), i + 1)
        vals = [metrics[n][k] for n in names]
        ax.bar(names, vals, color=[colours.get(n, "k") for n in names])
        for x, v in enumerate(vals):
            ax.text(x, v, f"{v:.3g}", ha="center", va="bottom", fontsize=8)
        ax.set_title(k + (" (m/s³)" if k == "jerk" else " (m)" if k == "penetration_max" else ""), fontsize=9)
        ax.tick_params(labelsize=8)
    ax = fig.add_subplot(2, 2, 3)
    for n, m in motions.items():
        v = np.linalg.norm(np.diff(m.joints, axis=0), axis=-1).mean(1) * m.fps
        t = np.arange(1, len(m)) / m.fps
        ax.plot(t, np.where(m.valid[1:] & m.valid[:-1], v, np.nan), color=colours.get(n, "k"), lw=1, label=n)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean joint speed (m/s)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 2, 4)
    for n, m in motions.items():
        t = np.arange(len(m)) / m.fps
        ax.plot(t, np.where(m.valid, m.joints[:, 0, 2], np.nan), color=colours.get(n, "k"), lw=1, label=n)
        toe = m.joints[:, [10, 11], 2].min(1)
        ax.plot(t, np.where(m.valid, toe, np.nan), color=colours.get(n, "k"), lw=0.8, ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pelvis (solid) and lower toe (dotted) height (m)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def run(motion_raw, motion_refined, keyframes_npz, scene_sdf, out_json, out_png, out_html=None, out_glb=None,
        scene_glb=None, cfg: dict | None = None, log: logging.Logger = log) -> dict:
    """Metrics of raw, smoothed and refined motion; the plot; the viewer and the glTF when asked."""
    cfg = load_config(cfg or {}, require_videos=False)
    raw_full = load_motion(motion_raw)
    ref_full = load_motion(motion_refined)
    keys_full = load_motion(keyframes_npz)
    if not len(raw_full) == len(ref_full) == len(keys_full):
        raise InputError(motion_refined, f"has {len(ref_full)} frames; the raw motion {len(raw_full)}, the key "
                                         f"file {len(keys_full)}: they must share one timeline")
    span = np.flatnonzero(ref_full.valid)
    if span.size < 4:
        raise InputError(motion_refined, f"has {span.size} valid frame(s); the metrics need at least 4")
    frames = np.arange(span[0], span[-1] + 1)
    sm_full = smooth(raw_full, sigma=float(cfg["keyframe_prefilter_sigma"]), median=int(cfg["keyframe_prefilter_median"]))
    motions = {"raw": _sub(raw_full, frames), "smoothed": _sub(sm_full, frames), "refined": _sub(ref_full, frames)}
    key_frames = np.flatnonzero(keys_full.valid[frames])
    scene = None
    if scene_sdf is not None:
        from scenemi.core.scene import load_scene

        scene = load_scene(scene_sdf)
    metrics = motion_metrics(motions, scene, key_frames)
    rec = {"raw": metrics["raw"], "smoothed": metrics["smoothed"], "refined": metrics["refined"],
           "change_refined_vs_raw_pct": change(metrics["raw"], metrics["refined"]),
           "frames": [int(frames[0]), int(frames[-1]) + 1], "fps": float(raw_full.fps),
           "key_frames": (key_frames + frames[0]).tolist(),
           "sampler": ref_full.meta.get("sampler"), "model": ref_full.meta.get("model"),
           "scene": os.fspath(scene_sdf) if scene is not None else None,
           "smoothing_baseline": {"median_frames": int(cfg["keyframe_prefilter_median"]),
                                  "sigma_frames": float(cfg["keyframe_prefilter_sigma"])},
           "definitions": "docs/motion-core.md, metrics (scenemi.core.metrics); key_dist_*: joint distance to the raw "
                          "motion at the key frames; raw_dist_mean_m: over all frames"}
    write_json(out_json, rec)
    r, f = metrics["raw"], metrics["refined"]
    log.info("raw -> refined: foot skating %.3f -> %.3f, jerk %.0f -> %.0f m/s^3, collision %s -> %s; refined joints "
             "%.1f cm (median) from the raw key poses", r["foot_skating"], f["foot_skating"], r["jerk"], f["jerk"],
             r.get("collision_frame_ratio"), f.get("collision_frame_ratio"), 100 * f["key_dist_median_m"])
    name = os.path.basename(os.path.dirname(os.path.dirname(os.path.abspath(out_json))))
    plot(out_png, metrics, motions, f"{name}: raw, smoothed (baseline) and SceneMI-refined motion, frames "
                                    f"{frames[0]}-{frames[-1]}  [{rec['sampler']}]")
    if out_html is not None:
        from stages.viewer import write_viewer

        write_viewer(out_html, scene_glb, {"refined": motions["refined"], "raw": motions["raw"]}, title=name)
    if out_glb is not None:
        from stages.gltf_export import write_scene_motion_glb

        write_scene_motion_glb(out_glb, scene_glb, motions["refined"], name="refined")
    return rec
