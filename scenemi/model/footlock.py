"""Foot-contact clean-up of a generated motion: planted feet stay put (after Kovar et al. 2002,
"Footskate cleanup for motion capture editing", reduced to its classical core: plants, targets,
two-bone leg IK, eased in and out).

A diffusion in-betweener predicts the root translation and the leg rotations separately; their
small disagreement makes a foot that should stand still slide (in our model: about 0.2 m/s in
stance). This pass removes the slide and touches the legs only:

1. Plants: a toe joint (``FOOT_JOINTS``) is planted at frame t when it is below ``height``
   (m) and its horizontal speed (central differences) below ``speed`` (m/s). Gaps of at most
   ``close_gap`` frames inside a plant are closed; plants shorter than ``min_frames`` dropped.
2. Paths: each plant gets one horizontal toe position, the mean over its frames; a plant whose
   toe would have to move more than ``max_correction`` for that is travelling (a lunge, lying
   down) and gets the least-squares constant-velocity path instead, and is left alone if that
   is as far (a foot moving on a curve), or if the leg could not follow (``reach_tolerance``).
   ``exact`` frames (keys the result meets exactly) on the plant, and those just outside it that
   the easing could only reach steeply (``MAX_EASE``), are met: the point or line passes
   through them, and several that disagree give the piecewise-linear path through them. The
   wanted toe displacement d(t) is path - toe on a plant and 0 at exact frames; in between it
   eases to 0 over ``blend`` frames (smoothstep), or is interpolated across a gap shorter than
   two blends.
3. Two-bone IK: the ankle goes to ankle + d(t). The knee opens or closes about the leg plane's
   normal until hip-ankle has the wanted length, then the hip swings the leg onto the target by
   the smallest rotation; the ankle keeps its global orientation, so the toe moves by d(t).
   Near a straight knee (flexion under ``STRAIGHT``, faded) the knee angle is kept and only
   the hip swings: there a mm of reach costs degrees of knee. A target beyond the leg's reach
   is pulled back to 99.9% of it.

The root, the upper body and the vertical motion are unchanged. All frames of a foot are solved
in one batch. :data:`DEFAULT` holds the thresholds measured on held-out mocap (docs/evaluation.md).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from scenemi.core import rotations as rot
from scenemi.core.metrics import _runs  # [start, stop) of each run of True
from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS, JOINT_INDEX, PARENTS, Skeleton, forward_kinematics

# knee flexion (radians) below which the IK keeps the knee angle, above which it sets it fully
STRAIGHT = (math.radians(5.0), math.radians(25.0))
# fastest easing (m per frame) between a plant's correction and an exact frame just outside it
MAX_EASE = 0.02
# (hip, knee, ankle, toe) per side, left then right
LEGS = tuple((JOINT_INDEX[f"{s}_hip"], JOINT_INDEX[f"{s}_knee"], a, f)
             for s, a, f in zip("lr", ANKLE_JOINTS, FOOT_JOINTS))


@dataclass(frozen=True)
class FootLockConfig:
    """Thresholds of the foot-contact clean-up."""

    height: float = 0.06
    """a toe below this height (m, floor z = 0) may be planted"""
    speed: float = 1.5
    """... when its horizontal speed (m/s) is below this"""
    close_gap: int = 2
    """gaps of at most this many frames inside a plant are closed"""
    min_frames: int = 3
    """plants shorter than this many frames (after closing gaps) are left alone"""
    blend: int = 8
    """frames over which the correction eases in before and out after a plant"""
    max_correction: float = 0.5
    """a plant whose toe would have to move further than this (m) to stand still is travelling:
    it follows a constant-velocity path instead of a point (and is left alone if that is as far)"""
    reach_tolerance: float = 0.05
    """a plant is left alone if one of its ankle targets lies further than this (m) beyond the
    leg's reach (the IK would swing the foot up towards it)"""

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULT = FootLockConfig()


def detect_plants(toe: np.ndarray, fps: float, cfg: FootLockConfig = DEFAULT) -> np.ndarray:
    """Step 1: (T, 3) toe positions -> (T,) bool, planted."""
    T = len(toe)
    if T < 2:
        return np.zeros(T, bool)
    speed = np.linalg.norm(np.gradient(toe[:, :2], axis=0), axis=-1) * fps
    planted = (toe[:, 2] < cfg.height) & (speed < cfg.speed)
    for a, b in _runs(~planted):
        if a > 0 and b < T and b - a <= cfg.close_gap:
            planted[a:b] = True
    for a, b in _runs(planted):
        if b - a < cfg.min_frames:
            planted[a:b] = False
    return planted


def _smoothstep(x):
    """3x^2 - 2x^3 on x clipped to [0, 1]; numpy arrays or torch tensors."""
    x = x.clip(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def plant_path(toe: np.ndarray, a: int, b: int, anchors=(),
               max_correction: float = DEFAULT.max_correction) -> np.ndarray | None:
    """Step 2: where the toe of plant [a, b) should be, (b - a, 2) horizontal.

    One point, the plant's mean toe position (a foot standing still); if that would move the toe
    further than ``max_correction`` the foot is really travelling (a lunge, lying down) and the
    path is the least-squares constant-velocity line instead, which keeps the travel and removes
    the wobble. ``anchors`` (exact frames in or near the plant) are met: one (or several that
    agree within 1 cm) fixes the point or a point of the line; several that disagree give the
    piecewise-linear path through them. None when even that path is more than
    ``max_correction`` from the toe somewhere (a foot moving on a curve: not ours to straighten)."""
    xy = toe[a:b, :2]
    t = np.arange(a, b, dtype=np.float64)
    ex = np.asarray(anchors, int)

    def ok(path):
        return path if np.linalg.norm(path - xy, axis=-1).max() <= max_correction else None

    if ex.size > 1 and np.ptp(toe[ex, :2], axis=0).max() > 0.01:
        return ok(np.stack([np.interp(t, ex, toe[ex, c]) for c in range(2)], -1))
    anchor = toe[ex, :2].mean(0) if ex.size else xy.mean(0)
    path = ok(np.array(np.broadcast_to(anchor, xy.shape)))
    if path is not None:
        return path
    t0 = ex.mean() if ex.size else t.mean()
    tc = t - t.mean()
    v = (tc[:, None] * (xy - xy.mean(0))).sum(0) / (tc ** 2).sum()       # LS slope, m per frame
    return ok(anchor + (t - t0)[:, None] * v)


def displacement(toe: np.ndarray, planted: np.ndarray, exact: np.ndarray | None = None,
                 blend: int = DEFAULT.blend, max_correction: float = DEFAULT.max_correction,
                 reachable=None, held: np.ndarray | None = None) -> np.ndarray:
    """Step 2: the wanted horizontal toe displacement (T, 2) of one foot: path - toe on each
    plant (:func:`plant_path`), 0 at exact frames; in a gap between such frames the values at
    its two ends ease to 0 over ``blend`` frames (smoothstep), or are interpolated across a gap
    shorter than two blends. ``reachable(a, b, d)``, when given, vetoes a plant whose
    correction d (b - a, 2) the leg cannot follow. ``held`` (T,) bool, when given, is set to the
    plants kept."""
    T = len(toe)
    d = np.zeros((T, 2))
    planted = planted.copy()
    for a, b in _runs(planted):
        ex = np.flatnonzero(exact[a:b]) + a if exact is not None else np.zeros(0, int)
        path = plant_path(toe, a, b, ex, max_correction)
        if path is not None and exact is not None:
            # an exact frame just outside the plant that the easing could only reach at more than
            # MAX_EASE m a frame becomes one of the plant's anchors (the path meets it instead)
            lo, hi = max(0, a - blend), min(T, b + blend)
            near = [e for e in np.flatnonzero(exact[lo:hi]) + lo if e < a or e >= b]
            steep = [e for e in near if np.linalg.norm((path - toe[a:b, :2])[0 if e < a else -1])
                     > MAX_EASE * (a - e if e < a else e - (b - 1))]
            if steep:
                path = plant_path(toe, a, b, np.sort(np.r_[ex, steep]), max_correction)
        if path is not None and reachable is not None and not reachable(a, b, path - toe[a:b, :2]):
            path = None
        if path is None:
            planted[a:b] = False
        else:
            d[a:b] = path - toe[a:b, :2]
    if held is not None:
        held[:] = planted
    # the frames in between: eased from the neighbouring plants' values (0 at exact frames)
    known = planted.copy()
    if exact is not None:
        known |= exact
        d[exact & ~planted] = 0.0
    for ga, gb in _runs(~known):
        left, right = ga - 1, gb                       # neighbouring known frames (may be outside)
        vl = d[left] if left >= 0 else np.zeros(2)
        vr = d[right] if right < T else np.zeros(2)
        g = np.arange(ga, gb)
        if left >= 0 and right < T and gb - ga < 2 * blend:
            w = _smoothstep((g - left) / (right - left))[:, None]
            d[ga:gb] = (1 - w) * vl + w * vr
        else:
            d[ga:gb] = (_smoothstep(1 - (g - left) / (blend + 1))[:, None] * vl
                        + _smoothstep(1 - (right - g) / (blend + 1))[:, None] * vr)
    return d


def two_bone_ik(G: torch.Tensor, J: torch.Tensor, leg: tuple[int, int, int, int], target: torch.Tensor):
    """Step 3: global rotations of hip and knee (n, 3, 3) that put the ankle at ``target``
    (n, 3), from global rotations G (n, 22, 3, 3) and joints J (n, 22, 3). The knee bends
    about the leg plane's normal (its hinge axis where the leg is straight), so it cannot flip
    sideways; the reach is clamped to 99.9% of the leg."""
    h, k, a, _ = leg
    hip, knee, ankle = J[:, h], J[:, k], J[:, a]
    thigh, shin = knee - hip, ankle - knee
    l1, l2 = thigh.norm(dim=-1), shin.norm(dim=-1)
    to = target - hip
    reach = to.norm(dim=-1).clamp((l1 - l2).abs() * 1.001 + 1e-6, None)
    reach = torch.minimum(reach, (l1 + l2) * 0.999)
    cos_now = ((l1 ** 2 + l2 ** 2 - (ankle - hip).norm(dim=-1) ** 2) / (2 * l1 * l2)).clamp(-1, 1)
    cos_new = ((l1 ** 2 + l2 ** 2 - reach ** 2) / (2 * l1 * l2)).clamp(-1, 1)
    # the knee angle is singular in the hip-ankle distance where the leg is straight (a mm of
    # reach costs degrees of knee): there the knee is left as it is and the hip swing does the rest
    flex = math.pi - torch.arccos(cos_now)
    bend = _smoothstep((flex - STRAIGHT[0]) / (STRAIGHT[1] - STRAIGHT[0]))
    opening = (torch.arccos(cos_new) - torch.arccos(cos_now)) * bend
    n = torch.cross(thigh, shin, dim=-1)
    hinge = G[:, k] @ torch.tensor([1.0, 0.0, 0.0], dtype=G.dtype)
    n = torch.where(n.norm(dim=-1, keepdim=True) > 1e-3 * (l1 * l2)[:, None], n, hinge)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    best = err = None
    for sign in (1.0, -1.0):                              # whichever direction gives the reach
        Rk = rot.axis_angle_to_matrix(n * (sign * opening)[:, None])
        e = ((knee + (Rk @ shin[..., None])[..., 0] - hip).norm(dim=-1) - reach).abs()
        best = Rk if best is None else torch.where((e < err)[:, None, None], Rk, best)
        err = e if err is None else torch.minimum(err, e)
    Rh = rot.rotation_between(knee + (best @ shin[..., None])[..., 0] - hip, to)
    return Rh @ G[:, h], Rh @ best @ G[:, k]


def foot_lock(local_rotmats: np.ndarray, transl: np.ndarray, skeleton: Skeleton, fps: float,
              exact: np.ndarray | None = None, cfg: FootLockConfig = DEFAULT, allowed: np.ndarray | None = None):
    """Clean up the foot sliding of one motion (world frame, z up, floor z = 0).

    Args:
        local_rotmats: (T, 22, 3, 3); transl: (T, 3) (returned unchanged); skeleton: the
            subject's; fps: frame rate.
        exact: (T,) bool, frames whose pose must not change (keys met exactly); a plant on or
            near one passes through the toe position there.
        allowed: (T, 2) bool (left, right toe), frames where other evidence (a video's own feet)
            lets a foot be planted at all; a detected plant is cut to them.
    Returns:
        (local_rotmats, info): the corrected rotations and, per foot (left, right), the fraction
        of frames detected as planted, the fraction held (plants not left alone) and the largest
        toe correction (m).
    """
    L = torch.as_tensor(np.asarray(local_rotmats, np.float64))
    J, G = forward_kinematics(L, torch.as_tensor(np.asarray(transl, np.float64)), torch.as_tensor(skeleton.offsets))
    Jn = J.numpy()
    ex = None if exact is None else np.asarray(exact, bool)
    out = L.clone()
    info = {"planted_fraction": [], "held_fraction": [], "max_correction_m": []}
    for leg in LEGS:
        h, k, a, f = leg
        planted = detect_plants(Jn[:, f], fps, cfg)
        if allowed is not None:
            planted &= np.asarray(allowed, bool)[:, LEGS.index(leg)]
            for s0, s1 in _runs(planted):      # what is left of a plant must still be one
                if s1 - s0 < cfg.min_frames:
                    planted[s0:s1] = False
        leg_len = np.linalg.norm(Jn[:, k] - Jn[:, h], axis=-1) + np.linalg.norm(Jn[:, a] - Jn[:, k], axis=-1)

        def reachable(s0, s1, corr, h=h, a=a, leg_len=leg_len):
            to = Jn[s0:s1, a] - Jn[s0:s1, h]
            to[:, :2] += corr
            return bool((np.linalg.norm(to, axis=-1) - leg_len[s0:s1]).max() <= cfg.reach_tolerance)

        held = np.zeros(len(planted), bool)
        d = displacement(Jn[:, f], planted, ex, cfg.blend, cfg.max_correction, reachable, held)
        size = np.linalg.norm(d, axis=-1)
        info["planted_fraction"].append(round(float(planted.mean()), 4) if len(d) else 0.0)
        info["held_fraction"].append(round(float(held.mean()), 4) if len(d) else 0.0)
        info["max_correction_m"].append(round(float(size.max()), 4) if len(d) else 0.0)
        idx = torch.as_tensor(np.flatnonzero(size > 1e-6))
        if not len(idx):
            continue
        target = J[idx, a] + torch.as_tensor(np.pad(d[idx.numpy()], ((0, 0), (0, 1))))
        Gh, Gk = two_bone_ik(G[idx], J[idx], leg, target)
        out[idx, h] = G[idx, PARENTS[h]].transpose(-1, -2) @ Gh
        out[idx, k] = Gh.transpose(-1, -2) @ Gk
        out[idx, a] = Gk.transpose(-1, -2) @ G[idx, a]
    return out.numpy(), info


def foot_lock_motion(motion, cfg: FootLockConfig = DEFAULT, allowed: np.ndarray | None = None):
    """:func:`foot_lock` on a :class:`scenemi.core.motion.Motion`; the frames listed in
    ``meta['exact_frames']`` (as :func:`scenemi.model.sampler.inbetween` writes them) stay exact. Returns
    a new Motion whose ``meta['foot_lock']`` holds the thresholds and what was done."""
    from scenemi.core.motion import Motion

    exact = np.zeros(len(motion), bool)
    exact[np.asarray(motion.meta.get("exact_frames", []), int)] = True
    L, info = foot_lock(motion.local_rotmats, motion.transl, motion.skeleton, motion.fps, exact, cfg, allowed)
    meta = {**motion.meta, "foot_lock": {**cfg.to_dict(), **info}}
    return Motion(L, np.array(motion.transl, np.float64), motion.skeleton, motion.fps, motion.valid, meta)
