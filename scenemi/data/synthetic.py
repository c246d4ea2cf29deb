"""Smooth synthetic motions for tests, benchmarks and smoke runs (not for training a real model).

Every joint rotation is a sum of a few random sinusoids (0.2 to 1.2 Hz) of an axis-angle vector;
the body stays upright (pelvis about 0.95 m above the floor) and walks along a smooth curve at
about 0.8 m/s, facing where it goes. Deterministic for a seed.
"""
from __future__ import annotations

import numpy as np

from scenemi.core import rotations as rot
from scenemi.core.motion import Motion
from scenemi.core.skeleton import NUM_JOINTS, Skeleton


def _rz(theta):
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(np.shape(theta) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


UPRIGHT_FACING_Y = _rz(np.pi) @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])   # Rz(180) Rx(90)


def synthetic_motion(n_frames: int = 240, seed: int = 0, skeleton: Skeleton | None = None, fps: float = 30.0,
                     amplitude: float = 0.35, speed: float = 0.8, start=(0.0, 0.0), heading: float = 0.0) -> Motion:
    rng = np.random.default_rng(seed)
    sk = skeleton or Skeleton.default()
    t = np.arange(n_frames) / fps
    aa = np.zeros((n_frames, NUM_JOINTS, 3))
    for _ in range(3):
        f = rng.uniform(0.2, 1.2, (1, NUM_JOINTS, 3))
        ph = rng.uniform(0, 2 * np.pi, (1, NUM_JOINTS, 3))
        a = rng.uniform(0.2, 1.0, (1, NUM_JOINTS, 3)) * amplitude / 3
        aa += a * np.sin(2 * np.pi * f * t[:, None, None] + ph)
    aa[:, 0] *= 0.3                                                   # small root wobble
    # heading: a smooth random turn rate
    turn = 0.6 * np.sin(2 * np.pi * rng.uniform(0.05, 0.2) * t + rng.uniform(0, 2 * np.pi))
    yaw = heading + np.cumsum(turn) / fps
    local = rot.axis_angle_to_matrix(aa)
    local[:, 0] = _rz(yaw) @ UPRIGHT_FACING_Y @ local[:, 0]
    fwd = np.stack([-np.sin(yaw), np.cos(yaw)], -1)                   # facing +y at yaw = 0
    xy = np.asarray(start, float) + np.cumsum(fwd * speed / fps, 0) - fwd[0] * speed / fps
    z = 0.95 + 0.02 * np.sin(2 * np.pi * 1.8 * t)
    transl = np.concatenate([xy, z[:, None]], 1)
    return Motion(local, transl, sk, fps, meta={"source": f"synthetic(seed={seed})"})
