"""Floor contact: no body point below the floor, the last post-process of an in-between.

The world's floor is z = 0. Nothing in the sampler keeps the body above it: the collision
guidance (the sampler's step 2b) leaves the floor out, because the feet stand on it, and the
foot-contact clean-up moves feet only horizontally. Key poses from a video sink into the floor by
a few centimetres, and the model follows them. A sunken body is a collision with the scene in
every frame it sinks. Its swing feet, a few centimetres too low, also count as feet in contact
that slide (the foot-skating metric's contact is a toe under 5 cm).

:func:`floor_contact_motion` lifts the whole body by the depth of its lowest surface point under
the floor, and by nothing where no point is under it:

1. The body surface of every frame (:class:`scenemi.core.body.BodyModel`) gives the
   penetration p(t) = max(0, -min z).
2. The lift is a smooth envelope of p: a running maximum over ``spread`` frames either side, a
   Gaussian of ``sigma`` frames, and at least p(t) in every frame. A sudden lift would be jerk.
3. The root moves up by the lift. Rotations and the horizontal path are unchanged, so the
   foot plants stay where the clean-up put them. Keys the result meets exactly
   (``meta["exact_frames"]``: an animator's keys with T* = 0) are the user's and stay: the lift
   is 0 there and eases in over ``2 * spread`` frames. Noisy keys (``scenemi refine``, the
   workflow) are never held exact, so the lift applies everywhere.

``meta["floor_contact"]`` records the frames lifted and the largest lift.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class FloorContactConfig:
    """Settings of the floor-contact lift."""

    spread: int = 4
    """the lift holds this many frames either side of a penetration (running maximum)"""
    sigma: float = 2.0
    """... and is smoothed by a Gaussian of this many frames"""
    floor_z: float = 0.0
    """the floor's height in the world frame (m)"""

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULT = FloorContactConfig()


def lift_profile(penetration: np.ndarray, cfg: FloorContactConfig = DEFAULT) -> np.ndarray:
    """Step 2: (T,) penetration depths (m, >= 0) -> (T,) lift, smooth and >= the penetration."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    p = np.clip(np.asarray(penetration, np.float64), 0.0, None)
    if not p.any():
        return np.zeros_like(p)
    env = maximum_filter1d(p, 2 * int(cfg.spread) + 1, mode="nearest")
    if cfg.sigma > 0:
        env = gaussian_filter1d(env, float(cfg.sigma), mode="nearest")
    return np.maximum(env, p)


def floor_contact_motion(motion, cfg: FloorContactConfig = DEFAULT, body=None):
    """The motion lifted out of the floor (see the module doc); a new Motion, meta copied."""
    from scenemi.core.body import BodyModel
    from scenemi.core.motion import Motion

    body = body or BodyModel.load()
    V = np.asarray(body.pose(motion.local_rotmats.astype(np.float32), motion.transl.astype(np.float32),
                             motion.skeleton))
    pen = np.clip(cfg.floor_z - V[..., 2].min(axis=1), 0.0, None)               # 1.
    lift = lift_profile(pen, cfg)                                                # 2.
    exact = np.asarray(motion.meta.get("exact_frames") or [], int)
    if len(exact) and lift.any():
        d = np.abs(np.arange(len(lift))[:, None] - exact[None, :]).min(axis=1) / max(1.0, 2.0 * cfg.spread)
        x = np.clip(d, 0.0, 1.0)
        lift = lift * x * x * (3.0 - 2.0 * x)                                    # smoothstep from the key
    tr = np.array(motion.transl, dtype=np.float64, copy=True)
    tr[:, 2] += lift                                                             # 3.
    meta = dict(motion.meta)
    meta["floor_contact"] = {**cfg.to_dict(), "frames_under_floor": int((pen > 0).sum()),
                             "exact_frames_kept": int(len(exact)),
                             "frames_lifted": int((lift > 0).sum()), "max_lift_m": round(float(lift.max()), 4)
                             if len(lift) else 0.0}
    return Motion(motion.local_rotmats, tr.astype(np.asarray(motion.transl).dtype), motion.skeleton, motion.fps,
                  motion.valid, meta)
