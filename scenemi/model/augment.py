"""Training-time augmentation that widens the motion prior beyond the bodies and tempi of the
corpus: bone lengths and proportions, and time warping. (Mirroring is done once, on the clips:
:class:`scenemi.data.corpus.CorpusWindows`.)

Both act on a batch of raw (unnormalised) canonical features, in torch, drawn from the training
step's generator so that a resumed run augments exactly as an uninterrupted one:

1. **Time warp** (:func:`time_warp`): the window is re-read at ``speed`` x its tempo, from the
   window's frames and the ``EXTRA_FRAMES`` after it (``x_ext``; a window at the end of its clip
   cannot be sped up beyond what is there). Frame 0 stays frame 0, so the canonical frame and the
   scene grid do not move; windows with a scene keep their tempo (their per-frame BPS would not
   follow; nor do their bones change). Rotations are blended between neighbouring frames in 6D and re-orthonormalised, the
   root is blended linearly, joints come from FK.
2. **Bone lengths** (:func:`scale_bones`): one global factor and one factor per body part
   (spine, neck and head, shoulders, upper arms, forearms, hips, thighs, shins, feet; both sides
   alike), on the rest offsets. The root path scales with the legs (a longer leg takes a longer
   step and carries the pelvis higher), then the window is lifted so its lowest foot point is as
   high as before. Joints by FK of the same rotations; the shape feature b follows the offsets.

Every augmented item stays consistent: its joints are FK of its rotations and root on its
offsets (a test checks it).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from scenemi.core.features import SHAPE_PAIRS, SL_JOINTS, decode_batched, encode
from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS, JOINT_INDEX, NUM_JOINTS, PARENTS, forward_kinematics

#: Frames kept after each window for speeding it up (1.25 x 120 = 150 = 121 + 29).
EXTRA_FRAMES = 30

#: Body parts of the bone-length augmentation: the joints whose offset (bone to the parent) one
#: factor scales. Sides share a factor (adult bodies are near symmetric).
BONE_GROUPS: dict[str, tuple[str, ...]] = {
    "spine": ("spine1", "spine2", "spine3"),
    "neck_head": ("neck", "head"),
    "shoulders": ("l_collar", "r_collar", "l_shoulder", "r_shoulder"),
    "upper_arms": ("l_elbow", "r_elbow"),
    "forearms": ("l_wrist", "r_wrist"),
    "hips": ("l_hip", "r_hip"),
    "thighs": ("l_knee", "r_knee"),
    "shins": ("l_ankle", "r_ankle"),
    "feet": ("l_foot", "r_foot"),
}
_GROUP_INDEX = {g: [JOINT_INDEX[n] for n in names] for g, names in BONE_GROUPS.items()}
_LEG = [JOINT_INDEX["l_knee"], JOINT_INDEX["l_ankle"]]          # thigh + shin of one side
_FEET = list(ANKLE_JOINTS) + list(FOOT_JOINTS)


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations a training run draws, and how wide."""

    bone_global: float = 0.0
    """Half-width of the global size factor: U(1 - a, 1 + a) (0.1: a 1.70 m body becomes 1.53-1.87 m)."""
    bone_part: float = 0.0
    """Half-width of each body part's own factor, on top of the global one (proportions)."""
    p_bones: float = 1.0
    """Fraction of the items whose bones are changed."""
    speed_min: float = 1.0
    """Slowest tempo factor (0.8: 20% slower); the factor is log-uniform in [speed_min, speed_max]."""
    speed_max: float = 1.0
    """Fastest tempo factor (1.25)."""
    p_time_warp: float = 0.5
    """Fraction of the (scene-free) items that are time-warped."""

    @property
    def enabled(self) -> bool:
        return self.bone_global > 0 or self.bone_part > 0 or self.speed_min != 1.0 or self.speed_max != 1.0


NO_AUGMENT = AugmentConfig()


def shape_features(offsets: torch.Tensor) -> torch.Tensor:
    """Shape feature b (B, 7) of rest offsets (B, 22, 3), as :func:`scenemi.core.features.shape_feature`."""
    rest = [offsets[:, 0] * 0]
    for j in range(1, NUM_JOINTS):
        rest.append(rest[PARENTS[j]] + offsets[:, j])
    rest = torch.stack(rest, 1)
    cols = []
    for pairs in SHAPE_PAIRS:
        d = [(rest[:, JOINT_INDEX[a]] - rest[:, JOINT_INDEX[b]]).norm(dim=-1) for a, b in pairs]
        cols.append(torch.stack(d, -1).mean(-1))
    return torch.stack(cols, -1)


def time_warp(x_ext: torch.Tensor, n_avail: torch.Tensor, speed: torch.Tensor, offsets: torch.Tensor,
              n: int) -> torch.Tensor:
    """Raw features (B, n, 201) of each window read at ``speed`` (B,) x its tempo.

    ``x_ext`` (B, n + EXTRA_FRAMES, 201) holds the window and the frames after it, ``n_avail``
    (B,) how many of them are real; a speed that would need more is lowered to what is there.
    """
    B = x_ext.shape[0]
    top = (n_avail.to(x_ext.dtype) - 1) / (n - 1)
    s = torch.minimum(speed.to(x_ext.dtype), top)
    u = torch.arange(n, dtype=x_ext.dtype, device=x_ext.device)[None] * s[:, None]      # (B, n)
    i0 = u.floor().long().clamp(max=x_ext.shape[1] - 1)
    i1 = (i0 + 1).clamp(max=x_ext.shape[1] - 1)
    w = (u - i0.to(u.dtype))[..., None]
    take = lambda idx: torch.gather(x_ext, 1, idx[..., None].expand(B, n, x_ext.shape[-1]))  # noqa: E731
    blend = (1 - w) * take(i0) + w * take(i1)
    R, tr = decode_batched(blend)                          # 6D blend -> Gram-Schmidt: a rotation again
    J = forward_kinematics(R, tr, offsets[:, None])[0]
    return encode(R, tr, J)


def scale_bones(x: torch.Tensor, offsets: torch.Tensor, factors: torch.Tensor):
    """(B, N, 201) raw features on offsets (B, 22, 3) with per-joint bone factors (B, 22) ->
    (features, offsets) of the rescaled bodies (the module doc, step 2)."""
    new_off = offsets * factors[..., None]
    leg_ratio = new_off[:, _LEG].norm(dim=-1).sum(-1) / offsets[:, _LEG].norm(dim=-1).sum(-1).clamp_min(1e-6)
    R, tr = decode_batched(x)
    J_old = x[..., SL_JOINTS].reshape(x.shape[:-1] + (NUM_JOINTS, 3))
    tr = tr * leg_ratio[:, None, None]
    J = forward_kinematics(R, tr, new_off[:, None])[0]
    lift = J_old[:, :, _FEET, 2].amin((1, 2)) - J[:, :, _FEET, 2].amin((1, 2))          # (B,)
    up = torch.stack([torch.zeros_like(lift), torch.zeros_like(lift), lift], -1)          # (B, 3)
    tr = tr + up[:, None]
    J = J + up[:, None, None]
    return encode(R, tr, J), new_off


def bone_factors(B: int, g: torch.Generator, cfg: AugmentConfig) -> torch.Tensor:
    """(B, 22) per-joint bone factors: global x part, 1 where the item is left as it is."""
    glob = 1 + (2 * torch.rand(B, generator=g) - 1) * cfg.bone_global
    f = torch.ones(B, NUM_JOINTS)
    for idx in _GROUP_INDEX.values():
        part = 1 + (2 * torch.rand(B, generator=g) - 1) * cfg.bone_part
        f[:, idx] = part[:, None]
    f = f * glob[:, None]
    keep = torch.rand(B, generator=g) >= cfg.p_bones
    f[keep] = 1.0
    return f


def augment_batch(batch: dict, g: torch.Generator, cfg: AugmentConfig) -> dict:
    """A new batch (``x``, ``offsets``, ``shape`` replaced) with the augmentations of ``cfg``
    drawn from ``g``; the batch itself is not changed. Always draws the same numbers for a
    batch size, whether or not an item is changed, so runs stay comparable."""
    if not cfg.enabled:
        return batch
    x, off = batch["x"].float(), batch["offsets"].float()
    B, N, _ = x.shape
    dev = x.device
    log_lo, log_hi = torch.log(torch.tensor(cfg.speed_min)), torch.log(torch.tensor(cfg.speed_max))
    speed = torch.exp(log_lo + (log_hi - log_lo) * torch.rand(B, generator=g))
    no_scene = ~batch["has_scene"].cpu().bool()     # a scene's grid and BPS fit the body as it is
    warp = (torch.rand(B, generator=g) < cfg.p_time_warp) & no_scene
    if "n_valid" in batch:                          # a held short clip would be stretched, not warped
        warp &= batch["n_valid"].cpu() >= N
    factors = bone_factors(B, g, cfg)
    factors[~no_scene] = 1.0
    out = dict(batch)
    if "x_ext" in batch and cfg.speed_min != cfg.speed_max and bool(warp.any()):
        idx = torch.nonzero(warp).flatten().to(dev)
        xw = time_warp(batch["x_ext"][idx].float(), batch["n_ext"][idx], speed.to(dev)[idx], off[idx], N)
        x = x.clone()
        x[idx] = xw
    change = (factors != 1).any(-1)
    if bool(change.any()):
        idx = torch.nonzero(change).flatten().to(dev)
        xs, offs = scale_bones(x[idx], off[idx], factors.to(dev)[idx])
        x, off, shape = x.clone(), off.clone(), batch["shape"].float().clone()
        x[idx], off[idx], shape[idx] = xs, offs, shape_features(offs)
        out["shape"] = shape
    out["x"], out["offsets"] = x, off
    return out
