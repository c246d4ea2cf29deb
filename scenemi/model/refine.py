"""Refinement of imperfect motion (paper Sec. 4.3, "motion clean-up" and the video application):
key poses taken every few frames from a noisy motion are re-generated into a clean, scene-aware
motion by the noisy-keyframe sampler of :func:`scenemi.inbetween`.

1. :func:`select_keys`: keys every ``every`` frames (paper: 15) on the frames that may give one;
   the first and last such frames always; a planned key on an unusable frame moves to the
   nearest usable one within half an interval, or is dropped.
2. :func:`key_poses`: a robust pre-filter (:func:`scenemi.core.baselines.smooth`) before the keys
   are taken, because captured keys carry far more noise than the 1 cm / 1 deg of the noise-aware
   training; it records the motion's jitter and the keys' estimated remaining noise.
3. :func:`inbetween_noisy_keys`: :func:`scenemi.inbetween` with T* = 20 and guidance 2.5 in windows
   of 121 frames that reuse the last 60 (any length; memory per window does not grow with length),
   and its foot-contact clean-up run with no exact frame: a captured key is noisy, so a planted
   foot stands where the plant as a whole puts it, not where one noisy key does (with the first
   frame exact, a plant through it must pass through that key's toe, and a long plant that cannot
   is left sliding: measured on the rendered tracking clip, docs/end-to-end.md).
   With ``follow_sigma`` > 0 the in-between then follows the captured motion between the keys
   (:func:`follow_evidence`): keys every 15 frames sample a walk about once a step, so the network
   cannot know the step's phase between them, while the capture's every frame does.
4. :func:`refine`: :func:`key_poses`, then :func:`inbetween_noisy_keys`.
"""
from __future__ import annotations

import time

import numpy as np

from scenemi.core.baselines import smooth, white_noise_gain
from scenemi.core.motion import Motion
from scenemi.errors import InputError
from scenemi.model.footlock import FootLockConfig

DEFAULT_EVERY = 15
DEFAULT_MEDIAN = 5
DEFAULT_SIGMA = 2.0
#: :func:`follow_evidence`'s Gaussian (frames): the captured motion's part below about 1.5 Hz at
#: 30 fps (gain 0.82 at 1 Hz, 0.007 at 5 Hz) replaces the in-between's. Measured on the 8 rendered
#: clips (docs/end-to-end.md), before the raw motion's lean and depth corrections: world-frame error
#: no worse than the raw's on 8 of 8 (5 of 8 without).
DEFAULT_FOLLOW_SIGMA = 3.0
#: a rotation difference at least this large (radians, 150 deg) is not followed (:func:`follow_evidence`)
HALF_TURN_LIMIT = np.deg2rad(150.0)


# Where the captured toe may support a plant: below 12 cm (a video's floor and feet are a few cm
# off) and slower than 1.5 m/s. Measured on the rendered clips (docs/end-to-end.md): WA-MPJPE as
# good as or better than plants without it, and no false plant held 44 cm from a moving foot.
CAPTURE_PLANT = FootLockConfig(height=0.12, speed=1.5)


def select_keys(confident: np.ndarray, every: int) -> tuple[np.ndarray, list, list]:
    """Key frames every ``every`` frames on the confident frames; first and last always.

    Returns (keys, moved [(planned, chosen)], dropped [planned])."""
    if every < 1:
        raise InputError(None, f"keyframe_every must be >= 1, got {every}")
    ok = np.flatnonzero(confident)
    if ok.size < 2:
        raise InputError(None, f"fewer than two confident frames ({ok.size}) to take key poses from")
    first, last = int(ok[0]), int(ok[-1])
    T = len(confident)
    planned = list(range(0, T, every))
    if planned[-1] != T - 1:
        planned.append(T - 1)
    keys, moved, dropped = [first], [], []
    if first != 0:
        moved.append((0, first))
    half = every // 2
    for i, p in enumerate(planned[1:-1], start=1):
        lo, hi = max(keys[-1] + 1, p - half), min(planned[i + 1] - 1, p + half, last - 1)
        if p <= keys[-1]:
            continue  # the first confident frame already lies past this planned key
        cand = ok[(ok >= lo) & (ok <= hi)]
        if cand.size == 0:
            dropped.append(p)
            continue
        c = int(cand[np.argmin(np.abs(cand - p))])
        if c != p:
            moved.append((p, c))
        keys.append(c)
    if last != keys[-1]:
        keys.append(last)
    if last != T - 1:
        moved.append((T - 1, last))
    return np.asarray(keys), moved, dropped


def key_poses(motion: Motion, every: int = DEFAULT_EVERY, usable: np.ndarray | None = None,
              median: int = DEFAULT_MEDIAN, sigma: float = DEFAULT_SIGMA) -> tuple[Motion, dict]:
    """The pre-filtered motion with ``valid`` marking the chosen key frames, and a record
    (``key_frames``, ``moved``, ``dropped``, ``noise``, ``prefilter``).

    ``usable`` (T,) bool: frames that may give a key (default: the motion's ``valid`` frames).
    Only usable frames feed the pre-filter (the others are filled from their neighbours)."""
    usable = np.asarray(motion.valid if usable is None else usable, bool)
    if usable.shape != (len(motion),):
        raise InputError(None, f"usable must be ({len(motion)},) bool, got shape {usable.shape}")
    keys, moved, dropped = select_keys(usable, int(every))
    src = Motion(motion.local_rotmats, motion.transl, motion.skeleton, motion.fps, usable, motion.meta)
    filtered = smooth(src, sigma=float(sigma), median=int(median))
    jitter = np.linalg.norm(motion.joints - filtered.joints, axis=-1).mean(axis=1)[usable]
    rms = float(np.sqrt((jitter ** 2).mean()))
    gain = white_noise_gain(float(sigma), int(median))
    noise = {"jitter_median_m": float(np.median(jitter)), "jitter_rms_m": rms, "filter_white_noise_gain": gain,
             "key_noise_estimate_m": rms * gain,
             "note": "jitter: mean joint distance of the motion from its pre-filtered self; the keys' remaining "
                     "noise assumes that jitter is white noise, shrunk by the filter's measured gain"}
    mask = np.zeros(len(motion), bool)
    mask[keys] = True
    record = {"key_frames": keys.tolist(), "every": int(every), "moved": [list(m) for m in moved],
              "dropped": dropped, "usable_frames": int(usable.sum()), "noise": noise,
              "prefilter": {"median_frames": int(median), "sigma_frames": float(sigma)}}
    meta = {k: v for k, v in motion.meta.items() if k not in ("producer",)}
    return Motion(filtered.local_rotmats, filtered.transl, motion.skeleton, motion.fps, mask, meta), record


def capture_plants(evidence: Motion, cfg=None) -> np.ndarray:
    """(T, 2) bool, left and right: frames where the captured motion's own (pre-filtered) toe is
    low and slow enough (:data:`CAPTURE_PLANT`) that the video supports a planted foot there."""
    from scenemi.model.footlock import LEGS, detect_plants

    cfg = CAPTURE_PLANT if cfg is None else cfg
    J = evidence.joints
    return np.stack([detect_plants(J[:, leg[3]], evidence.fps, cfg) for leg in LEGS], axis=1)


def _check_follow_sigma(sigma: float) -> None:
    if not (np.isfinite(sigma) and sigma > 0):
        raise InputError(None, f"follow_sigma must be a number > 0, got {sigma:g}")


def follow_evidence(motion: Motion, evidence: Motion, sigma: float, span: slice | None = None,
                    observed: np.ndarray | None = None) -> tuple[Motion, dict]:
    """A complementary filter: ``motion``'s fast part over ``evidence``'s slow part.

    On the frames of ``span`` (default all), per frame t:

    1. the differences d_t = gamma_e - gamma (root path) and r_t,j = log(R_e R^T) (axis-angle, each
       of the 22 local rotations, the root's orientation included), weighted by ``observed``
       (1 where the evidence was seen, 0 elsewhere, so that a gap in it pulls nothing) and, per
       joint, by 0 where r is near a half turn (:data:`HALF_TURN_LIMIT`: its axis flips there);
    2. smoothed by a Gaussian of ``sigma`` frames (:func:`scenemi.core.baselines.gaussian_smooth`);
    3. added back: gamma + G(w d), exp(G(w r)) R.

    The result keeps what the network made above about fps / (2 pi sigma) Hz (the feet, the
    absence of jitter) and takes the slow course of the captured motion below it. Returns the
    motion and a record of how far it moved."""
    from scipy.spatial.transform import Rotation

    from scenemi.core.baselines import gaussian_smooth

    t0 = time.perf_counter()
    _check_follow_sigma(sigma)
    if len(evidence) != len(motion):
        raise InputError(None, f"the evidence has {len(evidence)} frames, the motion {len(motion)}")
    span = slice(0, len(motion)) if span is None else span
    lo, hi, _ = span.indices(len(motion))
    L = np.array(motion.local_rotmats, np.float64)
    tr = np.array(motion.transl, np.float64)
    n, J = hi - lo, L.shape[1]
    if n < 2:
        return Motion(L, tr, motion.skeleton, motion.fps, motion.valid, dict(motion.meta)), {"frames": 0}
    w = np.ones(n) if observed is None else np.asarray(observed, np.float64)[lo:hi]
    d = gaussian_smooth(w[:, None] * (np.asarray(evidence.transl, np.float64)[lo:hi] - tr[lo:hi]), sigma)
    rel = np.asarray(evidence.local_rotmats, np.float64)[lo:hi] @ np.swapaxes(L[lo:hi], -1, -2)
    r = Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec().reshape(n, J, 3)
    # near a half turn the axis-angle flips from frame to frame (+pi about a, -pi about -a): an
    # average across that is no rotation between the two, so such a joint-frame pulls nothing
    wr = w[:, None] * (np.linalg.norm(r, axis=-1) < HALF_TURN_LIMIT)
    r = gaussian_smooth((wr[..., None] * r).reshape(n, J * 3), sigma).reshape(-1, 3)
    L[lo:hi] = Rotation.from_rotvec(r).as_matrix().reshape(n, J, 3, 3) @ L[lo:hi]
    tr[lo:hi] += d
    rec = {"sigma_frames": float(sigma), "frames": int(n), "observed_fraction": round(float(w.mean()), 4),
           "root_shift_m_mean": round(float(np.linalg.norm(d, axis=1).mean()), 4),
           "rotation_deg_mean": round(float(np.degrees(np.linalg.norm(r, axis=1)).mean()), 3),
           "seconds": round(time.perf_counter() - t0, 4)}
    return Motion(L, tr, motion.skeleton, motion.fps, motion.valid, dict(motion.meta)), rec


def inbetween_noisy_keys(keys: Motion, key_frames, scene=None, evidence: Motion | None = None,
                         follow_sigma: float = 0.0, observed: np.ndarray | None = None, **kwargs) -> Motion:
    """:func:`scenemi.inbetween` of noisy captured keys (``keys`` on the whole timeline, its poses at
    ``key_frames``), then the foot-contact clean-up with no frame held exact, its plants cut to the
    frames where ``evidence`` (the pre-filtered captured motion, default ``keys`` itself) has a low,
    slow toe (see the module docstring); with ``floor_contact``, the body is put on the floor
    before that clean-up and lifted out of it after (:mod:`scenemi.model.floor`). With
    ``follow_sigma`` > 0, before those clean-ups, the in-between follows ``evidence`` (default
    ``keys`` on its whole timeline) below that Gaussian's frequencies (:func:`follow_evidence`;
    ``observed``: the frames where it was seen). Frames outside the first and last key are not
    ``valid``.
    ``kwargs`` go to :func:`scenemi.inbetween` (``foot_lock`` a config or False; ``floor_contact``
    True, a config, or False, the default; ``key_validation`` False by default here)."""
    from scenemi.model.floor import DEFAULT as FLOOR_DEFAULT
    from scenemi.model.floor import FloorContactConfig, floor_contact_motion, ground_motion
    from scenemi.model.footlock import DEFAULT as LOCK_DEFAULT
    from scenemi.model.footlock import foot_lock_motion
    from scenemi.model.sampler import _config, inbetween

    if follow_sigma:
        _check_follow_sigma(follow_sigma)       # before the sampling, not after it
    lock = _config(kwargs.pop("foot_lock", True), FootLockConfig, LOCK_DEFAULT)
    floor = _config(kwargs.pop("floor_contact", False), FloorContactConfig, FLOOR_DEFAULT)
    # off for captured keys unless asked: blending towards their interpolation brings back their
    # gliding feet (docs/evaluation.md)
    kwargs.setdefault("key_validation", False)
    out = inbetween(keys, key_frames, scene=scene, foot_lock=False, floor_contact=False, **kwargs)
    k = np.asarray(key_frames)
    out.valid = np.zeros(len(out), bool)
    out.valid[k.min():k.max() + 1] = True   # before the first / after the last key the model only extrapolates
    # noisy keys are not the user's exact poses: no frame is held by the clean-ups
    exact = out.meta.get("exact_frames", [])
    res = Motion(out.local_rotmats, out.transl, out.skeleton, out.fps, out.valid, {**out.meta, "exact_frames": []})
    if follow_sigma:
        res, res.meta["follow"] = follow_evidence(res, keys if evidence is None else evidence, float(follow_sigma),
                                                  slice(int(k.min()), int(k.max()) + 1), observed)
    body = None
    if floor is not None:
        from scenemi.core.body import BodyModel

        body = BodyModel.load()                  # one surface model for both floor passes
    if floor is not None and floor.ground:
        res = ground_motion(res, floor, body)    # before the plants, so that they are at the floor's height
    if lock is not None:
        allowed = capture_plants(keys if evidence is None else evidence)
        res = foot_lock_motion(res, lock, allowed)
        res.meta["foot_lock"]["exact_frames_held"] = False
        res.meta["foot_lock"]["capture_plants"] = {**CAPTURE_PLANT.to_dict(),
                                                   "allowed_fraction": allowed.mean(axis=0).round(4).tolist()}
    if floor is not None:
        res = floor_contact_motion(res, floor, body)
    res.meta["exact_frames"] = exact
    return res


def refine(motion: Motion, scene=None, *, every: int = DEFAULT_EVERY, usable: np.ndarray | None = None,
           median: int = DEFAULT_MEDIAN, sigma: float = DEFAULT_SIGMA, model=None, steps: int = 100,
           guidance: float = 2.5, t_star: int | None = 20, overlap: int = 60, device=None, seed: int = 0,
           progress: bool = False, collision_guidance: float = 0.0, floor_contact: bool = False,
           key_validation: bool = False, follow_sigma: float = DEFAULT_FOLLOW_SIGMA) -> Motion:
    """Clean up ``motion`` (any length) in ``scene`` (a Scene, a scene file or None): key poses every
    ``every`` frames, pre-filtered (:func:`key_poses`), re-generated by :func:`scenemi.inbetween`,
    which then follows the pre-filtered motion below ``follow_sigma``'s frequencies on its
    ``usable`` (default ``valid``) frames (:func:`follow_evidence`; 0: keys only, as the paper).
    ``key_validation`` is off here, unlike :func:`scenemi.inbetween`: blending towards the
    interpolation of captured keys brings back their gliding feet (measured on the rendered clips:
    foot skating 0.071 -> 0.098, docs/evaluation.md).
    The result's meta holds the key record under ``keys``; frames before the first and after the
    last key are model extrapolations and are marked not ``valid``."""
    keys_motion, record = key_poses(motion, every, usable, median, sigma)
    k = np.asarray(record["key_frames"])
    out = inbetween_noisy_keys(keys_motion, k, scene, model=model, length=len(motion), steps=steps,
                               guidance=guidance, t_star=t_star, overlap=overlap, device=device, seed=seed,
                               progress=progress, skeleton=motion.skeleton, collision_guidance=collision_guidance,
                               floor_contact=floor_contact, key_validation=key_validation,
                               follow_sigma=follow_sigma,
                               observed=np.asarray(motion.valid if usable is None else usable, bool))
    out.valid &= np.asarray(motion.valid, bool) | np.isin(np.arange(len(motion)), k)   # and none the input lacked
    out.meta["keys"] = record
    out.meta["producer"] = "scenemi.refine"
    return out
