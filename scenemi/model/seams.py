"""Key-seam smoothing of a generated motion: no kink where the network meets a key.

The network's frames next to an imputed key do not quite meet it: the key frame stands a few
millimetres out of its neighbours, and so does the last frame a window inherits from the one
before. Jerk is a third difference, so that one frame makes the jerk over the spans that hold a
key about four times real motion's (docs/evaluation.md shows it per distance to the key); with keys every
15 frames it is most of why the raw jerk is 50-57% above real motion's. This pass smooths only
there, in four steps:

1. The pose of every frame as one vector: the 6D rotation (Zhou et al. 2019) of each joint and
   the root translation; a Gaussian of ``sigma`` frames smooths it over time (the ends are
   reflected oddly, so a motion that starts or ends moving is not pulled towards rest, and the
   first and last frame keep their pose).
2. Exact frames (keys the result meets exactly) keep their pose: the smoothed curve is bent to
   pass through each of them, by its offset there eased out (smoothstep) over ``half_width``
   frames or up to the next exact frame, whichever is nearer.
3. Weights: 1 at each seam (key frames and window seams), easing to 0 (smoothstep)
   ``half_width`` frames away.
4. Each frame moves from its pose towards the smoothed one by its weight; the rotations are
   made orthonormal again (Gram-Schmidt of the 6D form).

Further than ``half_width`` from a seam the motion is unchanged, so the network's own dynamics
(steps, a punch) are kept. With keys every 3 frames every frame is near a key and the pass
smooths the whole motion, which also averages the keys' noise out.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from scenemi.core.baselines import gaussian_smooth  # noqa: F401  (re-exported: the seams use it)

from scenemi.core import rotations as rot
from scenemi.model.footlock import _smoothstep  # 3x^2 - 2x^3 on [0, 1]


@dataclass(frozen=True)
class SeamConfig:
    """Width of the key-seam smoothing."""

    sigma: float = 1.5
    """standard deviation (frames) of the Gaussian that smooths the poses"""
    half_width: int = 8
    """frames from a key at which the smoothing has eased out to nothing"""

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULT = SeamConfig()


def _bumps(length: int, centres: np.ndarray, half_widths: np.ndarray) -> np.ndarray:
    """(T, K): smoothstep bumps, 1 at each centre and 0 from its half width on."""
    d = np.abs(np.arange(length)[:, None] - centres[None]) / np.maximum(half_widths, 1e-9)[None]
    return _smoothstep(1.0 - d)


def seam_weights(length: int, seam_frames, half_width: int = DEFAULT.half_width) -> np.ndarray:
    """(T,) weights in [0, 1]: 1 on seam frames, smoothstep to 0 ``half_width`` frames away."""
    c = np.unique(np.asarray(seam_frames, int).reshape(-1))
    c = c[(c >= 0) & (c < length)]
    if not c.size or half_width <= 0:
        return np.zeros(length)
    return _bumps(length, c, np.full(c.size, float(half_width))).max(1)


def through_exact(smoothed: np.ndarray, poses: np.ndarray, exact: np.ndarray, half_width: int) -> np.ndarray:
    """Step 2: ``smoothed`` plus each exact frame's offset (pose - smoothed), eased out over
    ``half_width`` frames or to the next exact frame, so it passes through every exact pose."""
    k = np.flatnonzero(exact)
    if not k.size:
        return smoothed
    gap = np.diff(k).astype(float)
    reach = np.minimum(float(half_width), np.minimum(np.r_[np.inf, gap], np.r_[gap, np.inf]))
    return smoothed + _bumps(len(smoothed), k, reach) @ (poses[k] - smoothed[k])


def smooth_seams(local_rotmats: np.ndarray, transl: np.ndarray, seam_frames, exact=None,
                 cfg: SeamConfig = DEFAULT):
    """Smooth one motion around its seams (steps 1-4 of the module docstring).

    Args:
        local_rotmats: (T, J, 3, 3); transl: (T, 3); seam_frames: frame indices of the keys and
            the window seams.
        exact: (T,) bool, frames whose pose must not change.
    Returns:
        (local_rotmats, transl, info): info holds the number of frames changed and the largest
        root move (m).
    """
    R = np.asarray(local_rotmats, np.float64)
    tr = np.asarray(transl, np.float64)
    T, J = R.shape[:2]
    ex = np.zeros(T, bool) if exact is None else np.asarray(exact, bool)
    w = seam_weights(T, seam_frames, cfg.half_width)                                   # 3.
    w[ex] = 0.0
    if T < 3 or not w.any():
        return R.copy(), tr.copy(), {"frames_changed": 0, "max_root_move_m": 0.0}
    f = np.concatenate([rot.matrix_to_rot6d(R).reshape(T, J * 6), tr], 1)
    target = through_exact(gaussian_smooth(f, cfg.sigma), f, ex, cfg.half_width)       # 1. 2.
    f = f + w[:, None] * (target - f)                                                  # 4.
    keep = w == 0                                # bit-exact where nothing was to change
    R2 = rot.rot6d_to_matrix(f[:, :J * 6].reshape(T, J, 6))
    R2[keep] = R[keep]
    tr2 = np.where(keep[:, None], tr, f[:, J * 6:])
    info = {"frames_changed": int((~keep).sum()),
            "max_root_move_m": round(float(np.linalg.norm(tr2 - tr, axis=-1).max()), 4)}
    return R2, tr2, info


def smooth_seams_motion(motion, cfg: SeamConfig = DEFAULT):
    """:func:`smooth_seams` on a :class:`scenemi.core.motion.Motion`, around ``meta['key_frames']`` and
    ``meta['window_seams']``, keeping ``meta['exact_frames']`` (as :func:`scenemi.model.sampler.inbetween`
    writes them). Returns a new Motion whose ``meta['seam_smoothing']`` holds the settings and what
    was done."""
    from scenemi.core.motion import Motion

    exact = np.zeros(len(motion), bool)
    exact[np.asarray(motion.meta.get("exact_frames", []), int)] = True
    seams = list(motion.meta.get("key_frames", [])) + list(motion.meta.get("window_seams", []))
    R, tr, info = smooth_seams(motion.local_rotmats, motion.transl, seams, exact, cfg)
    meta = {**motion.meta, "seam_smoothing": {**cfg.to_dict(), **info}}
    return Motion(R, tr, motion.skeleton, motion.fps, motion.valid, meta)
