"""Non-learned in-betweening baselines and key-pose noise, for benchmarks and as fallbacks.

- :func:`interpolate`: spherical-linear interpolation (slerp) of every joint's local rotation and
  linear interpolation of the root translation between consecutive keys; constant before the
  first and after the last key.
- :func:`noisy_keys`: the SceneMI noise model on key poses (paper Sec. 3.2.1): Gaussian noise of
  ``level`` degrees (per axis, axis-angle) on every joint rotation and ``level`` cm on the root
  translation; the first and last frames stay clean.
"""
from __future__ import annotations

import numpy as np

from scenemi.core import rotations as rot
from scenemi.errors import InputError
from scenemi.core.motion import Motion


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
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
    qi = _slerp(q[lo], q[hi], np.broadcast_to(w[:, None], (T, q.shape[1])))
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
