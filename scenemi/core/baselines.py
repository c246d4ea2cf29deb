"""Non-learned in-betweening baselines and key-pose noise, for benchmarks and as fallbacks.

- :func:`interpolate`: spherical-linear interpolation (slerp) of every joint's local rotation and
  linear interpolation of the root translation between consecutive keys; constant before the
  first and after the last key.
- :func:`smooth`: a plain temporal smoothing of a whole motion (running median, then Gaussian, on
  every local rotation in 6D and on the root translation): the baseline that shows what the model
  adds over filtering, and the robust pre-filter of video key poses.
- :func:`noisy_keys`: the SceneMI noise model on key poses (paper Sec. 3.2.1): Gaussian noise of
  ``level`` degrees (per axis, axis-angle) on every joint rotation and ``level`` cm on the root
  translation; the first and last frames stay clean.
"""
from __future__ import annotations

import math

import numpy as np

from scenemi.core import rotations as rot
from scenemi.errors import InputError
from scenemi.core.motion import Motion, nearest_valid


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Batched quaternion slerp, (..., 4) with weights (...,); takes the short way round."""
    dot = (q0 * q1).sum(-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    s = np.sin(theta)
    small = s < 1e-6
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / np.where(small, 1.0, s))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1.0, s))
    q = a[..., None] * q0 + b[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate(motion: Motion, key_indices) -> Motion:
    """Slerp/lerp in-betweening of ``motion``'s poses at ``key_indices`` over its whole length."""
    keys = np.unique(np.asarray(key_indices, dtype=int))
    T = len(motion)
    if len(keys) < 2 or keys[0] < 0 or keys[-1] >= T:
        raise InputError(None, f"interpolation needs at least two keys inside 0..{T - 1}, got {keys.tolist()}")
    t = np.arange(T)
    hi = np.clip(np.searchsorted(keys, t, side="right"), 1, len(keys) - 1)
    lo = hi - 1
    w = ((t - keys[lo]) / (keys[hi] - keys[lo])).clip(0.0, 1.0)
    q = rot.matrix_to_quaternion(motion.local_rotmats[keys])  # (K, 22, 4)
    qi = slerp(q[lo], q[hi], np.broadcast_to(w[:, None], (T, q.shape[1])))
    tr = motion.transl[keys]
    transl = tr[lo] * (1 - w[:, None]) + tr[hi] * w[:, None]
    return Motion(rot.quaternion_to_matrix(qi), transl, motion.skeleton, motion.fps,
                  meta={**motion.meta, "producer": "scenemi.core.baselines.interpolate"})


def noisy_keys(motion: Motion, key_indices, level: float, seed: int = 0) -> Motion:
    """A copy of ``motion`` whose poses at ``key_indices`` carry the SceneMI key noise of ``level``."""
    rng = np.random.default_rng(seed)
    keys = np.asarray(key_indices, dtype=int)
    keys = keys[(keys != 0) & (keys != len(motion) - 1)]
    L = motion.local_rotmats.copy()
    tr = motion.transl.copy()
    aa = rng.normal(scale=np.deg2rad(level), size=(len(keys),) + L.shape[1:3])
    L[keys] = L[keys] @ rot.axis_angle_to_matrix(aa)
    tr[keys] = tr[keys] + rng.normal(scale=level / 100.0, size=(len(keys), 3))
    return Motion(L, tr, motion.skeleton, motion.fps, motion.valid.copy(),
                  meta={**motion.meta, "key_noise_level": level})


def gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing over axis 0, truncated at 3 sigma; the ends are padded by odd
    reflection (2 x[0] - x[i]), which keeps a linear trend through the ends unchanged."""
    x = np.asarray(x, np.float64)
    T = len(x)
    h = min(int(math.ceil(3.0 * sigma)), T - 1)
    if sigma <= 0 or h < 1:
        return x.copy()
    k = np.exp(-0.5 * (np.arange(-h, h + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([2.0 * x[:1] - x[1:h + 1][::-1], x, 2.0 * x[-1:] - x[-h - 1:-1][::-1]])
    return sum(k[i] * pad[i:i + T] for i in range(2 * h + 1))


def smooth(motion: Motion, sigma: float = 2.0, median: int = 5) -> Motion:
    """A temporal smoothing of ``motion``: every local rotation (as its 6D rotation feature) and the
    root translation go through a running median of ``median`` frames (robust: one wild frame
    does not drag its neighbours, as it would with a mean) and then a Gaussian of ``sigma`` frames
    (:func:`gaussian_smooth`, odd-reflected ends); the 6D rotations are re-orthonormalised.
    Frames not ``valid`` are first filled from the nearest valid one and stay not valid.
    ``sigma=0`` and ``median<=1`` switch the two filters off."""
    from scipy.ndimage import median_filter

    valid = np.asarray(motion.valid, bool)
    if not valid.any():
        raise InputError(None, "smoothing needs at least one valid frame")
    if median < 0 or sigma < 0:
        raise InputError(None, f"smoothing widths must be >= 0, got median {median}, sigma {sigma}")
    T = len(motion)
    d6 = np.asarray(rot.matrix_to_rot6d(motion.local_rotmats)).reshape(T, -1)
    x = np.concatenate([d6, motion.transl], axis=1)
    if not valid.all():
        x = x[nearest_valid(valid)]     # so the filters see no gap
    if median > 1 and T > 2:
        x = median_filter(x, size=(min(int(median), T), 1), mode="nearest")
    x = gaussian_smooth(x, float(sigma))
    L = np.asarray(rot.rot6d_to_matrix(x[:, :-3].reshape(T, -1, 6)))
    return Motion(L, x[:, -3:], motion.skeleton, motion.fps, valid.copy(),
                  meta={**motion.meta, "producer": "scenemi.core.baselines.smooth",
                        "smoothing": {"median_frames": int(median), "sigma_frames": float(sigma)}})


def white_noise_gain(sigma: float, median: int = 5, n: int = 4096, seed: int = 0) -> float:
    """How much :func:`smooth`'s filters shrink the standard deviation of white Gaussian noise,
    measured on a seeded noise sequence (the median and the Gaussian do not compose in closed form)."""
    from scipy.ndimage import median_filter

    x = np.random.default_rng(seed).standard_normal((n, 1))
    y = median_filter(x, size=(int(median), 1), mode="nearest") if median > 1 else x
    y = gaussian_smooth(y, float(sigma))
    return float(y[64:-64].std() / x.std())
