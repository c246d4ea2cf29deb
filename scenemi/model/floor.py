"""Floor contact: the body on the floor, neither under it nor floating above it; the last
post-processes of an in-between.

The world's floor is z = 0. Nothing in the sampler keeps the body on it: the collision guidance
(the sampler's step 2b) leaves the floor out, because the feet stand on it, and the foot-contact
clean-up moves feet only horizontally. Key poses from a video sink into the floor by a few
centimetres, or float above it, and the model follows them. A sunken body is a collision with
the scene in every frame it sinks. A floating one has no contact with the floor, and its feet,
above the foot-skating metric's 5 cm contact height, hide their sliding from it.

:func:`ground_motion` (before the foot-contact clean-up, so that it plants feet at their true
height) moves the body down or up onto the floor where a foot supports it:

1. The body surface of every frame (:class:`scenemi.core.body.BodyModel`) gives its lowest point
   s(t) = min z.
2. Support: a toe slower than ``support_speed`` (horizontally), with s(t) under ``max_float``.
   A body standing on a box or a sofa, far above the floor, is not supported by it.
3. The offset is -m(t), m the lowest s over the support frames within ``ground_spread`` frames
   either side (so no frame goes under the floor and one in each stretch touches it),
   interpolated across frames without support (a jump's flight), then a Gaussian of
   ``ground_sigma`` frames. Without any support frame nothing moves.
4. The root moves by the offset; keys the result meets exactly stay, as in the lift below.

:func:`floor_contact_motion` then lifts the whole body by the depth of its lowest surface point
under the floor, and by nothing where no point is under it:

1. The penetration p(t) = max(0, -min z).
2. The lift is a smooth envelope of p: a running maximum over ``spread`` frames either side, a
   Gaussian of ``sigma`` frames, and at least p(t) in every frame. A sudden lift would be jerk.
3. The root moves up by the lift. Rotations and the horizontal path are unchanged, so the
   foot plants stay where the clean-up put them. Keys the result meets exactly
   (``meta["exact_frames"]``: an animator's keys with T* = 0) are the user's and stay: the lift
   is 0 there and eases in over ``2 * spread`` frames. Noisy keys (``scenemi refine``, the
   workflow) are never held exact, so the lift applies everywhere.

``meta["ground"]`` records the support frames and the largest offsets, ``meta["floor_contact"]``
the frames lifted and the largest lift.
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
    ground: bool = True
    """also put a floating or sunken body onto the floor where a foot supports it (:func:`ground_motion`)"""
    support_speed: float = 1.0
    """a toe slower than this (m/s, horizontal) may support the body ..."""
    max_float: float = 0.10
    """... when the body's lowest point is under this height (m): higher, it stands on something else"""
    ground_spread: int = 2
    """the offset follows the lowest supported point within this many frames either side"""
    ground_sigma: float = 2.0
    """... smoothed by a Gaussian of this many frames"""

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


def _lowest_points(motion, body) -> np.ndarray:
    """(T,) the lowest body-surface point's height of every frame (step 1 of both passes)."""
    V = np.asarray(body.pose(motion.local_rotmats.astype(np.float32), motion.transl.astype(np.float32),
                             motion.skeleton))
    return V[..., 2].min(axis=1).astype(np.float64)


def _exact_frames(motion) -> np.ndarray:
    """The frames the result meets exactly (``meta["exact_frames"]``, a list or an array), as ints."""
    exact = motion.meta.get("exact_frames")
    return np.asarray([] if exact is None else exact, int).reshape(-1)


def _ease_from_exact(offset: np.ndarray, exact: np.ndarray, spread: int) -> np.ndarray:
    """The offset at 0 on frames held exact, eased back in over ``2 * spread`` frames (smoothstep)."""
    if not len(exact) or not offset.any():
        return offset
    d = np.abs(np.arange(len(offset))[:, None] - exact[None, :]).min(axis=1) / max(1.0, 2.0 * spread)
    x = np.clip(d, 0.0, 1.0)
    return offset * x * x * (3.0 - 2.0 * x)


def support_frames(toes: np.ndarray, lowest: np.ndarray, fps: float, cfg: FloorContactConfig = DEFAULT) -> np.ndarray:
    """Step 2 of :func:`ground_motion`: (T,) bool, a toe (``toes`` (T, 2, 3)) slower than
    ``support_speed`` and the lowest point (m above the floor) under ``max_float``."""
    toes = np.asarray(toes, np.float64)
    speed = np.zeros(toes.shape[:2])
    if len(toes) >= 2:       # central differences, one-sided at the ends (as footlock.detect_plants)
        speed = np.linalg.norm(np.gradient(toes[..., :2], axis=0), axis=-1) * fps
    return (speed.min(axis=1) < cfg.support_speed) & (np.asarray(lowest) < cfg.max_float)


def ground_profile(lowest: np.ndarray, support: np.ndarray, cfg: FloorContactConfig = DEFAULT) -> np.ndarray:
    """Step 3 of :func:`ground_motion`: (T,) lowest points (m above the floor) and support -> (T,)
    vertical offset (m) that puts the supported body on the floor; zeros without support."""
    from scipy.ndimage import gaussian_filter1d, minimum_filter1d

    lowest = np.asarray(lowest, np.float64)
    support = np.asarray(support, bool)
    if not support.any():
        return np.zeros_like(lowest)
    m = minimum_filter1d(np.where(support, lowest, np.inf), 2 * int(cfg.ground_spread) + 1, mode="nearest")
    t = np.arange(len(lowest))
    ok = np.isfinite(m)
    offset = -np.interp(t, t[ok], m[ok])            # flat beyond the first and last support
    if cfg.ground_sigma > 0:
        offset = gaussian_filter1d(offset, float(cfg.ground_sigma), mode="nearest")
    return offset


def ground_motion(motion, cfg: FloorContactConfig = DEFAULT, body=None):
    """The motion moved onto the floor where a foot supports it (see the module doc); a new
    Motion, meta copied, ``meta["ground"]`` added. Run it before the foot-contact clean-up."""
    from scenemi.core.body import BodyModel
    from scenemi.core.motion import Motion
    from scenemi.core.skeleton import FOOT_JOINTS

    body = body or BodyModel.load()
    lowest = _lowest_points(motion, body) - cfg.floor_z                          # 1.
    support = support_frames(motion.joints[:, list(FOOT_JOINTS)], lowest, motion.fps, cfg)   # 2.
    offset = _ease_from_exact(ground_profile(lowest, support, cfg), _exact_frames(motion),
                              cfg.ground_spread)                                 # 3.
    tr = np.array(motion.transl, dtype=np.float64, copy=True)
    tr[:, 2] += offset                                                           # 4.
    meta = dict(motion.meta)
    on = support.any()
    meta["ground"] = {"support_fraction": round(float(support.mean()), 4) if len(support) else 0.0,
                      "lowest_before_m": round(float(np.median(lowest[support])), 4) if on else None,
                      "max_down_m": round(float(max(0.0, -offset.min())), 4) if len(offset) else 0.0,
                      "max_up_m": round(float(max(0.0, offset.max())), 4) if len(offset) else 0.0}
    return Motion(motion.local_rotmats, tr.astype(np.asarray(motion.transl).dtype), motion.skeleton, motion.fps,
                  motion.valid, meta)


def floor_contact_motion(motion, cfg: FloorContactConfig = DEFAULT, body=None):
    """The motion lifted out of the floor (see the module doc); a new Motion, meta copied."""
    from scenemi.core.body import BodyModel
    from scenemi.core.motion import Motion

    body = body or BodyModel.load()
    pen = np.clip(cfg.floor_z - _lowest_points(motion, body), 0.0, None)        # 1.
    lift = lift_profile(pen, cfg)                                                # 2.
    exact = _exact_frames(motion)
    lift = _ease_from_exact(lift, exact, cfg.spread)                             # smoothstep from the key
    tr = np.array(motion.transl, dtype=np.float64, copy=True)
    tr[:, 2] += lift                                                             # 3.
    meta = dict(motion.meta)
    meta["floor_contact"] = {**cfg.to_dict(), "frames_under_floor": int((pen > 0).sum()),
                             "exact_frames_kept": int(len(exact)),
                             "frames_lifted": int((lift > 0).sum()), "max_lift_m": round(float(lift.max()), 4)
                             if len(lift) else 0.0}
    return Motion(motion.local_rotmats, tr.astype(np.asarray(motion.transl).dtype), motion.skeleton, motion.fps,
                  motion.valid, meta)
