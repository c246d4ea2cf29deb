"""Stage ``keyframes``: the raw motion's key poses for SceneMI -> ``keyframes/keyframes.npz`` + .png.

1. **Confidence per frame.** A frame can give a key when the pose estimate saw the person
   (``valid``), its joints were visible (mean BlazePose visibility of the 22 joints at least
   ``keyframe_min_visibility``) and the fitted skeleton reprojects well (error at most
   ``keyframe_max_reproj_factor`` times the clip's median), and no joint is deeper than
   ``keyframe_max_under_floor`` under the floor (a failed fit: the pre-filter fills the frames it
   does not trust from their nearest trusted one, so one such frame at the edge of a gap would
   become several). The landmarks file is optional: without it only ``valid`` and the floor count.
2. **Selection** (:func:`scenemi.model.refine.select_keys`). Keys every ``keyframe_every`` frames (paper: 15), the first and the last
   confident frame always. A planned key on a frame that is not confident moves to the nearest
   confident frame within half an interval (not past its neighbours); where there is none, it is
   dropped. The stage logs and records both (``moved``, ``dropped``).
3. **Noise.** Video keys are far noisier than the 1 cm / 1 deg keys of SceneMI's noise-aware
   training. A robust pre-filter (:func:`scenemi.model.refine.key_poses`, with
   :func:`scenemi.core.baselines.smooth`: running median of
   ``keyframe_prefilter_median`` frames, then a Gaussian of ``keyframe_prefilter_sigma`` frames)
   makes each key a local average of the raw poses around it instead of one jittery frame. The
   raw motion's jitter (its joints' distance from the filtered motion) and the filter's
   white-noise gain give the keys' estimated remaining noise (``meta.noise``).

The file is a motion ``.npz`` (:func:`scenemi.core.motion.save_motion`) on the raw motion's whole
timeline whose ``valid`` marks the key frames, so ``scenemi inbetween --keyframes`` reads it as is.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from pipeline.config import load_config
from scenemi.core.io.atomic import atomic_path
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.model.refine import key_poses
from scenemi.errors import InputError

log = logging.getLogger("stages.keyframes")



def frame_confidence(motion: Motion, landmarks: dict | None, min_visibility: float,
                     max_reproj_factor: float, max_under_floor: float) -> tuple[np.ndarray, dict]:
    """(T,) bool: frames that may give a key, and how many each test removed."""
    ok = np.asarray(motion.valid, bool).copy()
    why = {"not_valid": int((~ok).sum()), "low_visibility": 0, "high_reprojection_error": 0, "under_floor": 0}
    deep = motion.joints[..., 2].min(axis=1) < -float(max_under_floor)
    why["under_floor"] = int((deep & ok).sum())
    ok &= ~deep
    if landmarks is not None:
        T = len(motion)
        vis = landmarks.get("joints_visibility")
        if vis is not None and len(vis) == T:
            low = np.nanmean(np.asarray(vis, np.float64), axis=1) < min_visibility
            why["low_visibility"] = int((low & ok).sum())
            ok &= ~low
        err = landmarks.get("reproj_err_px")
        if err is not None and len(err) == T and ok.any():
            err = np.asarray(err, np.float64)
            limit = max_reproj_factor * np.nanmedian(err[ok])
            high = ~(err <= limit)
            why["high_reprojection_error"] = int((high & ok).sum())
            ok &= ~high
    return ok, why


def _read_landmarks(path) -> dict | None:
    if path is None or not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in ("joints_visibility", "reproj_err_px") if k in z.files}
    except Exception as e:
        raise InputError(path, f"not a readable landmarks file ({e.__class__.__name__}: {e})") from None


def plot(path, raw: Motion, filtered: Motion, keys: np.ndarray, confident: np.ndarray, moved, dropped,
         title: str) -> None:
    """The pelvis height and the left ankle's path over time, raw and pre-filtered, with the keys."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(raw)) / raw.fps
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for ax, (j, c, name) in zip(axes, ((0, 2, "pelvis height (m)"), (7, 0, "left ankle x (m)"),
                                       (21, 1, "right wrist y (m)"))):
        ax.plot(t, raw.joints[:, j, c], color="0.6", lw=1, label="raw")
        ax.plot(t, filtered.joints[:, j, c], color="tab:blue", lw=1.5, label="pre-filtered")
        ax.plot(t[keys], filtered.joints[keys, j, c], "o", color="tab:red", ms=5, label="key poses")
        for p, _ in moved:
            ax.axvline(p / raw.fps, color="tab:orange", lw=0.8, ls=":")
        for p in dropped:
            ax.axvline(p / raw.fps, color="k", lw=0.8, ls="--")
        bad = ~confident
        if bad.any():
            ax.fill_between(t, 0, 1, where=bad, transform=ax.get_xaxis_transform(), color="tab:red", alpha=0.1,
                            lw=0)
        ax.set_ylabel(name)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("time (s)   [shaded: not confident; dotted: planned key moved; dashed: dropped]")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def run(motion_raw: str | os.PathLike, landmarks: str | os.PathLike | None, out_npz: str | os.PathLike,
        out_png: str | os.PathLike, cfg: dict | None = None, log: logging.Logger = log) -> dict:
    """Choose and pre-filter the key poses of ``motion_raw``; write ``out_npz`` and ``out_png``."""
    cfg = load_config(cfg or {}, require_videos=False)
    every = int(cfg["keyframe_every"])
    raw = load_motion(motion_raw)
    if raw.meta.get("frame", "world") != "world":
        raise InputError(motion_raw, f"the key poses must come from a world-frame motion, this one is in the "
                                     f"{raw.meta.get('frame')!r} frame")
    if len(raw) < 2:
        raise InputError(motion_raw, f"has {len(raw)} frame(s); key poses need at least two")
    confident, why = frame_confidence(raw, _read_landmarks(landmarks), float(cfg["keyframe_min_visibility"]),
                                      float(cfg["keyframe_max_reproj_factor"]), float(cfg["keyframe_max_under_floor"]))
    try:
        keys_motion, rec = key_poses(raw, every, confident, int(cfg["keyframe_prefilter_median"]),
                                     float(cfg["keyframe_prefilter_sigma"]))
    except InputError as e:
        raise InputError(motion_raw, f"{e.problem} (of {len(raw)}: {why})") from None
    keys, moved, dropped, noise = np.asarray(rec["key_frames"]), rec["moved"], rec["dropped"], rec["noise"]
    if not confident.all():
        log.info("%d of %d frames not confident (%s)", int((~confident).sum()), len(raw),
                 ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in why.items() if v))
    for p, c in moved:
        log.info("planned key %d moved to frame %d (not confident)", p, c)
    if dropped:
        log.warning("%d planned key(s) dropped, no confident frame within %d frames: %s", len(dropped), every // 2,
                    dropped)
    log.info("%d key poses of %d frames (every %d); raw jitter %.1f cm, keys' estimated noise %.1f cm after the "
             "pre-filter (median %d, sigma %.1f frames)", len(keys), len(raw), every, 100 * noise["jitter_rms_m"],
             100 * noise["key_noise_estimate_m"], rec["prefilter"]["median_frames"], rec["prefilter"]["sigma_frames"])
    # the frames refine must not follow either (``refine_follow_sigma``): the same test as the keys'
    record = {**rec, "not_confident": why, "not_confident_frames": np.flatnonzero(~confident).tolist(),
              "source": os.fspath(motion_raw), "n_frames": len(raw)}
    save_motion(out_npz, keys_motion, producer="stages.keyframes", **record)
    filtered = Motion(keys_motion.local_rotmats, keys_motion.transl, raw.skeleton, raw.fps)
    plot(out_png, raw, filtered, keys, confident, moved, dropped,
         f"{Path(motion_raw).parent.parent.name}: {len(keys)} keys every {every} frames; "
         f"raw jitter {100 * noise['jitter_rms_m']:.1f} cm -> keys ~{100 * noise['key_noise_estimate_m']:.1f} cm")
    return record
