"""Leave-keys-out validation: how far to trust the network between keys, measured on the keys.

A learned in-between is only as good as its prior on the motion at hand. On the actors and studio
it was trained on, the shipped model is 40% closer to the truth than interpolating the keys; on
HDM05's held-out actors it is 35-80% further (docs/evaluation.md). The keys themselves tell which
case a sequence is, with no ground truth, so :func:`scenemi.inbetween` checks every sequence
(on by default; after sampling, before the post-processes):

1. :func:`thin_keys`: every other key is held out (the first and last are always kept).
2. The network in-betweens the thinned keys, in the same batch as the real run, and so does slerp
   interpolation (:func:`scenemi.core.baselines.interpolate`).
3. :func:`blend_weight`: at each held-out key j, with the joints' offsets d_j = network - interpolation
   and e_j = key - interpolation, the weight a(t) of ``interpolation + a (network - interpolation)``
   is the least-squares fit ``sum_j g_j(t) <d_j, e_j> / sum_j g_j(t) |d_j|^2``, ``g_j`` a Gaussian of
   ``sigma`` frames around key j (a long sequence can be unlike the training data in one part
   only), clipped to [0, 1]. a = 1 keeps the network's output; a = 0 is the interpolation.
4. :func:`blend`: the real run (all keys) and the interpolation of all keys, blended by a(t):
   each rotation along the geodesic from the interpolation's towards the network's, the root
   translation linearly. Keys the network met exactly stay exact (interpolation meets them too).

This is shrinkage towards a safe estimate with the amount chosen by held-out error (cross-
validation on the sequence's own keys), not a change to the network. One weight for the whole
body: a weight per limb, fitted on the same few keys, overfits them (measured: worse on every set).
A held-out key whose thinned gap exceeds ``max_gap`` frames is not used (how well a 120-frame gap
is bridged says little about a 60-frame one: measured, it halved the network's gains in
distribution); with no held-out key left, a = 1 and the result is the network's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenemi.core import rotations as rot
from scenemi.core.baselines import slerp
from scenemi.core.motion import Motion


@dataclass(frozen=True)
class KeyValidationConfig:
    max_gap: int = 60
    """The longest gap (frames) between thinned keys whose held-out key is used."""
    sigma: float = 60.0
    """Width (frames) of the Gaussian over the held-out keys that gives the weight at each frame."""


DEFAULT = KeyValidationConfig()


def thin_keys(key_frames: np.ndarray, max_gap: int = DEFAULT.max_gap) -> tuple[np.ndarray, np.ndarray]:
    """(kept, held): every other key kept (first and last always); the others held out, those
    whose gap between the kept keys around them exceeds ``max_gap`` left out. ``held`` is empty
    when nothing can be validated (fewer than three keys, or only long gaps)."""
    k = np.unique(np.asarray(key_frames, int))
    if k.size < 3:
        return k, np.zeros(0, int)
    keep = np.zeros(k.size, bool)
    keep[::2] = True
    keep[-1] = True
    kept, held = k[keep], k[~keep]
    hi = np.searchsorted(kept, held)
    gap = kept[hi] - kept[hi - 1]
    return kept, held[gap <= max_gap]


def blend_weight(j_interp: np.ndarray, j_net: np.ndarray, j_key: np.ndarray, held: np.ndarray, length: int,
                 sigma: float = DEFAULT.sigma) -> tuple[np.ndarray, dict]:
    """a(t), (length,) in [0, 1], step 3 of the module doc, and a summary for the result's meta.

    ``j_interp``, ``j_net``: (length, J, 3) joints of the thinned keys' interpolation and network
    in-between; ``j_key``: (H, J, 3) the held-out keys' joints at frames ``held``."""
    d = (j_net[held] - j_interp[held]).reshape(len(held), -1)
    e = (j_key - j_interp[held]).reshape(len(held), -1)
    num, den = (d * e).sum(1), (d * d).sum(1)
    t = np.arange(length, dtype=np.float64)
    g = np.exp(-0.5 * ((t[:, None] - held[None, :]) / sigma) ** 2)             # (length, H)
    a = np.clip(g @ num / np.maximum(g @ den, 1e-12), 0.0, 1.0)
    err = lambda j: float(np.linalg.norm(j[held] - j_key, axis=-1).mean())   # noqa: E731
    info = {"held_keys": held.tolist(), "error_network_m": err(j_net), "error_interpolation_m": err(j_interp),
            "weight_mean": float(a.mean()), "weight_min": float(a.min()), "weight_max": float(a.max())}
    return a, info


def blend(interp: Motion, net: Motion, a: np.ndarray, keep=()) -> Motion:
    """``interp + a (net - interp)`` frame by frame (step 4); the network's meta and validity. On the
    frames ``keep`` (keys met exactly) the network's pose is kept bit for bit: the interpolation
    meets them too, but through quaternions, to within 1e-15."""
    w = np.asarray(a, np.float64)[:, None]
    q = slerp(rot.matrix_to_quaternion(interp.local_rotmats), rot.matrix_to_quaternion(net.local_rotmats),
              np.broadcast_to(w, net.local_rotmats.shape[:2]))
    R = np.asarray(rot.quaternion_to_matrix(q))
    tr = interp.transl + w * (net.transl - interp.transl)
    keep = np.asarray(keep, int)
    R[keep], tr[keep] = net.local_rotmats[keep], net.transl[keep]
    return Motion(R, tr, net.skeleton, net.fps, net.valid, dict(net.meta))
