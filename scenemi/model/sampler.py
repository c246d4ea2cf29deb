"""SceneMI inference: guided, imputed denoising of windows and autoregressive in-betweening.

**One window** (:func:`sample_windows`, paper Sec. 3.2 "Inference" and 3.2.1), batched over
windows, for each time step t of the (respaced) schedule, descending:

1. Imputation: x_t' = m * s + (1 - m) * x_t while t >= T* (0-indexed; the paper's
   t in [T, T*+1]); below T* the keys are denoised freely with the rest (t in [T*, 1] in the
   paper's numbering). With ``pin_ends`` (as the official training code) keys on the window's
   first / last frame are imputed at every step.
2. Classifier-free guidance on the global scene only:
   x0_hat = w D(x_t', t, m, c_l', b, c_g) + (1 - w) D(x_t', t, m, c_l', b, {}); both passes see
   the keys and the BPS; they run as one batch; the ViT embedding of c_g is computed once per
   window, before the loop (its grid centred where the network expects it,
   ``ModelConfig.grid_centre``: on the reference pelvis, or on the box of the window's keys). Windows
   without scene geometry run the unconditional pass only.
   2b. Collision guidance (``collision_guidance`` eta_c > 0; not in the paper, off by default): one
   gradient step on x0_hat's rotations and root path against the body's reach into the scene,
   x0_hat -= eta_c (1 - m) G_sigma * grad_x E, with E = sum over frames of the mean, over those of
   the 22 joints and 21 bone midpoints that reach in, of P(p)^2; P = max(0, 0.15 m - sdf) the
   clearance grid of :func:`scenemi.model.scene_features.clearance_field` (6.4 m around the
   window's keys, the floor left out); G_sigma a Gaussian of 3 frames along time. Taken in raw
   feature units, so that eta_c = 1 moves a frame whose points reach 10 cm in by about 20 cm of
   root; key frames stay. Spatial guidance as in GMD / OmniControl: it acts where the network
   ignores the scene, and beyond the network's 4.8 m grid.
3. The DDIM-style step of :class:`scenemi.model.diffusion.DDIMSampler` (eta = 0: DDIM; 1000 steps and
   eta = 1: the paper's ancestral DDPM sampler).
4. After the last step the keys that are still imputed at t = 0 (all of them when T* = 0, the
   pinned ends otherwise) are put back, so with T* = 0 the output meets clean keys exactly.

All randomness comes from one ``torch.Generator`` per window (seeded from ``seed``), so a result
does not depend on what else is in the batch.

**Any length** (:func:`inbetween`): windows of N = 121 frames; window k+1 starts N - v = 61
frames after window k and takes the v = 60 frames it shares with the committed result as its
first keys (plus the user's keys inside it); the final window is moved back to end on the last
frame (it then inherits more than 60 frames); a sequence shorter than N is one window whose
frames past the end are free and dropped. Over each overlap the committed and the new frames
are cross-faded (6D rotations and translation, linear weights), so there is no seam. Each window
is canonicalised at its first key (the first frame for k > 0); the result is mapped back to the
world frame and its joints are FK of its rotations on the subject skeleton.

**Validation on the keys** (``key_validation``, on by default): every other key is held out and the
thinned keys are in-betweened too (same batches); where the network misses the held-out keys by
more than interpolating them does, the raw result is blended towards the keys' interpolation
(:mod:`scenemi.model.keyval`); ``meta['key_validation']`` records what was measured.

**Key seams** (``seam_smoothing``, on by default): the whole result then goes once through the
key-seam smoothing of :mod:`scenemi.model.seams` (poses near each key and near the last frame each
window inherited, ``meta['window_seams']``, smoothed over a few frames, so they do not stand out
of the network's frames; exact keys stay exact); ``meta['seam_smoothing']`` records it.

**Feet** (``foot_lock``, on by default): then through the foot-contact clean-up of
:mod:`scenemi.model.footlock` (planted toes held still by two-bone leg IK; keys met exactly stay
exact); ``meta['foot_lock']`` records its thresholds and what it did.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, replace

import numpy as np
import torch

from scenemi.core import rotations as rot
from scenemi.core.baselines import interpolate
from scenemi.model.checkpoint import ModelBundle, checkpoint_or_default, load_model
from scenemi.model.diffusion import DDIMSampler
from scenemi.errors import InputError
from scenemi.model.footlock import DEFAULT as FOOT_LOCK_DEFAULT
from scenemi.model.floor import DEFAULT as FLOOR_DEFAULT
from scenemi.model.floor import FloorContactConfig, floor_contact_motion, ground_motion
from scenemi.model.footlock import FootLockConfig, foot_lock_motion
from scenemi.model.keyval import DEFAULT as KEY_VALIDATION_DEFAULT
from scenemi.model.keyval import KeyValidationConfig, blend, blend_weight, thin_keys
from scenemi.core.features import FEATURE_DIM, apply_transform, canonical_transform, encode, shape_feature
from scenemi.core.motion import Motion
from scenemi.core.scene import Scene, load_scene
from scenemi.model.seams import DEFAULT as SEAM_DEFAULT
from scenemi.model.seams import SeamConfig, smooth_seams_motion
from scenemi.model.scene_features import (NO_SCENE_MESSAGE, bps_features, occupancy_grid, scene_has_geometry,
                                          window_grid_centre)
from scenemi.core.skeleton import NUM_JOINTS, Skeleton, fk_numpy
from scenemi.model.train import decode_batched, imputation_mask

log = logging.getLogger("scenemi")

DEFAULT_OVERLAP = 60          # v: frames each window inherits from the previous result
#: Mean distance (m) of the result's joints from its key poses, at the key frames, above which
#: ``inbetween`` warns that the motion is unlike what the model learnt. Measured (docs/model.md, sets of
#: "Source-held-out evaluation", 100 steps): 0.3-1.4 cm on the test clips of the training
#: sources, clean or noisy keys; 1.9-4.3 cm where it is worse than interpolating the keys (HDM05's
#: test actors, CMU), except with clean keys 60 frames apart (1.1 cm there).
KEY_DEPARTURE_WARN_M = 0.02


# ----------------------------------------------------------------------------------- one window
@dataclass
class WindowBatch:
    """Conditions of B windows (tensors): keys normalised, zero at non-key frames."""

    keys: torch.Tensor        # (B, N, 201)
    mask: torch.Tensor        # (B, N) bool
    bps: torch.Tensor         # (B, N, 64, 3)
    shape: torch.Tensor       # (B, 7)
    occupancy: torch.Tensor   # (B, 24, 48, 48)
    has_scene: torch.Tensor   # (B,) bool
    offsets: torch.Tensor | None = None     # (B, 22, 3) rest offsets   } for collision
    clearance: torch.Tensor | None = None   # (B, 24, 64, 64) penalty    } guidance
    clearance_lo: torch.Tensor | None = None  # (B, 3) its grid's corner }
    grid_centre: torch.Tensor | None = None   # (B, 2) where each occupancy grid is centred (None: origin)

    def to(self, device) -> "WindowBatch":
        opt = lambda v: None if v is None else v.to(device)  # noqa: E731
        return WindowBatch(*(getattr(self, f).to(device) for f in
                             ("keys", "mask", "bps", "shape", "occupancy", "has_scene")),
                           opt(self.offsets), opt(self.clearance), opt(self.clearance_lo), opt(self.grid_centre))


def guided_x0(net, x_in, t, wb: WindowBatch, scene_emb, guidance: float) -> torch.Tensor:
    """x0_hat = w * D(.., c_g) + (1 - w) * D(.., {}), conditional and unconditional in one batch;
    windows without a scene (or w = 1) take a single pass."""
    keep = wb.has_scene.to(x_in.dtype)
    idx = torch.nonzero(wb.has_scene, as_tuple=False).flatten() if guidance != 1.0 else x_in.new_zeros(0, dtype=torch.long)
    if idx.numel() == 0:
        return net(x_in, t, wb.mask, wb.bps, wb.shape, scene_emb, keep)
    cat = lambda a: torch.cat([a, a[idx]], 0)  # noqa: E731
    keep2 = torch.cat([keep, torch.zeros(idx.numel(), dtype=keep.dtype, device=keep.device)])
    out = net(cat(x_in), cat(t), cat(wb.mask), cat(wb.bps), cat(wb.shape), cat(scene_emb), keep2)
    B = x_in.shape[0]
    x0, unc = out[:B], out[B:]
    x0 = x0.clone()
    x0[idx] = guidance * x0[idx] + (1.0 - guidance) * unc
    return x0


def push_out_of_scene(x0: torch.Tensor, stats, offsets: torch.Tensor, field: torch.Tensor, lo: torch.Tensor,
                      free: torch.Tensor, weight: float) -> torch.Tensor:
    """Step 2b: x0 (b, N, 201) normalised, moved by ``weight`` x the gradient of the body's reach
    into ``field`` (b, nz, ny, nx; 0.1 m cells from the corners ``lo`` (b, 3)) in raw feature
    units, on the ``free`` (b, N) frames only."""
    from scenemi.model.scene_features import VOXEL, sample_grid
    from scenemi.model.train import body_points, fk_joints

    with torch.enable_grad():
        raw = stats.denormalise(x0.detach().float()).requires_grad_(True)
        P = body_points(fk_joints(raw, offsets.float()))                              # (b, N, 43, 3)
        b, N = P.shape[:2]
        pen = sample_grid(field, P.reshape(b, -1, 3), lo, VOXEL).reshape(b, N, -1)
        # each frame: the mean over its points that reach in, so one shin in a table is pushed as
        # hard as a whole body in a sofa (a mean over all 43 points left low limbs in place)
        n_in = (pen > 0).sum(-1).clamp_min(1).to(pen.dtype).detach()
        energy = ((pen ** 2).sum(-1) / n_in).sum()
        (grad,) = torch.autograd.grad(energy, raw)
    grad = _smooth_in_time(grad, GUIDANCE_SMOOTH_SIGMA)
    raw = raw.detach() - weight * grad * free[..., None].to(grad.dtype)
    return stats.normalise(raw).to(x0.dtype)


#: frames of the Gaussian that spreads the collision gradient along time: pushed frame by frame,
#: a body leaves the furniture with a jerk of 1,000-2,400 m/s^3 (measured, shortcut rooms)
GUIDANCE_SMOOTH_SIGMA = 3.0


def _smooth_in_time(g: torch.Tensor, sigma: float) -> torch.Tensor:
    """(b, N, D) smoothed along N by a normalised Gaussian of ``sigma`` frames (edges renormalised)."""
    if sigma <= 0:
        return g
    r = int(math.ceil(3 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=g.dtype, device=g.device) / sigma) ** 2)
    k = (k / k.sum())[None, None]
    b, N, D = g.shape
    x = g.permute(0, 2, 1).reshape(b * D, 1, N)
    num = torch.nn.functional.conv1d(x, k, padding=r)
    den = torch.nn.functional.conv1d(torch.ones_like(x[:1]), k, padding=r)
    return (num / den).reshape(b, D, N).permute(0, 2, 1)


def _randn(generators, shape, device):
    return torch.stack([torch.randn(shape, generator=g) for g in generators]).to(device)


@torch.no_grad()
def sample_windows(bundle: ModelBundle, wb: WindowBatch, *, steps: int = 100, guidance: float = 2.5,
                   t_star: int | None = None, eta: float | None = None, generators=None, seed: int = 0,
                   pin_ends: bool | None = None, progress: bool = False,
                   collision_guidance: float = 0.0) -> torch.Tensor:
    """Denoise B windows; returns normalised x0 (B, N, 201) on the model's device."""
    cfg, net = bundle.config, bundle.net
    dev = bundle.device
    T = cfg.diffusion_steps
    t_star = default_t_star(cfg) if t_star is None else int(t_star)
    eta = (1.0 if steps == T else 0.0) if eta is None else float(eta)
    pin_ends = cfg.pin_ends if pin_ends is None else bool(pin_ends)
    sampler = DDIMSampler(bundle.schedule, steps, eta)
    wb = wb.to(dev)
    B, N, _ = wb.keys.shape
    if generators is None:
        generators = [torch.Generator().manual_seed(seed + b) for b in range(B)]
    net.eval()
    x = _randn(generators, (N, FEATURE_DIM), dev)                                 # x_T ~ N(0, I)
    scene_emb = net.encode_scene(wb.occupancy.float(), wb.grid_centre)            # once per window
    push = None
    if collision_guidance > 0 and bool(wb.has_scene.any()):
        if wb.offsets is None or wb.clearance is None or wb.clearance_lo is None:
            raise ValueError("collision guidance needs the windows' offsets and clearance grids (WindowBatch)")
        idx = torch.nonzero(wb.has_scene).flatten()
        push = (idx, wb.clearance[idx].float(), wb.clearance_lo[idx].float(), wb.offsets[idx], ~wb.mask[idx])
    it = sampler.timesteps
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="denoise", unit="step", leave=False)
    for i, t in enumerate(it):
        tt = torch.full((B,), t, dtype=torch.long, device=dev)
        imp = imputation_mask(wb.mask, tt, t_star, pin_ends)[..., None].to(x.dtype)         # 1.
        x_in = imp * wb.keys + (1 - imp) * x
        x0 = guided_x0(net, x_in, tt, wb, scene_emb, guidance)                             # 2.
        if push is not None:                                                                # 2b.
            idx, field, lo, off, free = push
            x0 = x0.clone()
            x0[idx] = push_out_of_scene(x0[idx], bundle.stats, off, field, lo, free, collision_guidance)
        noise = _randn(generators, (N, FEATURE_DIM), dev) if (sampler.eta > 0 and i + 1 < len(sampler)) else None
        x = sampler.step(x0, i, x_in, noise)                                                # 3.
    imp = imputation_mask(wb.mask, torch.zeros(B, dtype=torch.long, device=dev), t_star, pin_ends)[..., None].to(x.dtype)
    return imp * wb.keys + (1 - imp) * x                                                     # 4.


def _with_clearance(wb: WindowBatch, states, ws) -> WindowBatch:
    """The windows' offsets and clearance grids (step 2b), centred on each window's keys."""
    from scenemi.model.scene_features import clearance_field

    grids, los = [], []
    for st, w in zip(states, ws):
        ki = np.flatnonzero(w["mask"].numpy())
        centre = (np.asarray(w["tr"])[ki] @ np.asarray(w["R"]).T + np.asarray(w["t"]))[:, :2].mean(0)
        f, lo = clearance_field(st.seq.scene if st.has_scene else None, w["R"], w["t"], centre)
        grids.append(torch.from_numpy(f))
        los.append(torch.from_numpy(lo).float())
    off = torch.stack([torch.from_numpy(st.seq.skeleton.offsets).float() for st in states])
    return WindowBatch(wb.keys, wb.mask, wb.bps, wb.shape, wb.occupancy, wb.has_scene, off,
                       torch.stack(grids), torch.stack(los), wb.grid_centre)


def default_t_star(cfg) -> int:
    return cfg.t_star if cfg.noise_aware else 0


# ----------------------------------------------------------------------------------- key frames
@dataclass
class KeySequence:
    """World-frame key poses on a timeline of ``length`` frames (only key frames are meaningful)."""

    local_rotmats: np.ndarray   # (L, 22, 3, 3)
    transl: np.ndarray          # (L, 3)
    key_mask: np.ndarray        # (L,) bool
    skeleton: Skeleton
    fps: float
    scene: Scene | None
    seed: int = 0

    @property
    def length(self) -> int:
        return len(self.key_mask)


def _as_pose_arrays(keyframes, skeleton):
    """-> local_rotmats (K, 22, 3, 3), transl (K, 3), skeleton, fps, valid."""
    if isinstance(keyframes, Motion):
        return keyframes.local_rotmats, keyframes.transl, keyframes.skeleton, keyframes.fps, keyframes.valid
    if isinstance(keyframes, dict):
        d = keyframes
        if "local_rotmats" in d:
            L = np.asarray(d["local_rotmats"], np.float64)
        elif "global_orient" in d and "body_pose" in d:
            aa = np.concatenate([np.asarray(d["global_orient"], np.float64)[:, None],
                                 np.asarray(d["body_pose"], np.float64)], 1)
            L = rot.axis_angle_to_matrix(aa)
        else:
            raise InputError(None, "keyframe dict needs 'local_rotmats' or 'global_orient' + 'body_pose', and 'transl'")
        if "transl" not in d:
            raise InputError(None, "keyframe dict needs 'transl'")
        return L, np.asarray(d["transl"], np.float64), skeleton, float(d.get("fps", 30.0)), None
    if isinstance(keyframes, (tuple, list)) and len(keyframes) == 2:
        return np.asarray(keyframes[0], np.float64), np.asarray(keyframes[1], np.float64), skeleton, 30.0, None
    raise InputError(None, f"keyframes must be a Motion, a dict of arrays or (local_rotmats, transl), "
                           f"got {type(keyframes).__name__}")


def prepare_keys(keyframes, key_indices=None, *, length: int | None = None, scene=None,
                 skeleton: Skeleton | None = None, fps: float = 30.0, seed: int = 0) -> KeySequence:
    """Validate key poses and put them on their timeline.

    ``keyframes`` is a :class:`Motion` (or arrays) either on the full timeline (the keys are its
    frames ``key_indices``, default: its ``valid`` frames) or holding exactly the key poses in
    the order of ``key_indices`` (when it has ``len(key_indices)`` frames). ``length`` defaults
    to the motion's length (full timeline) or the last key + 1.
    """
    L, tr, sk, kf_fps, valid = _as_pose_arrays(keyframes, skeleton)
    sk = sk or skeleton or Skeleton.default()
    if L.ndim != 4 or L.shape[1:] != (NUM_JOINTS, 3, 3) or tr.shape != (L.shape[0], 3):
        raise InputError(None, f"key poses must be (K, 22, 3, 3) rotations and (K, 3) translations, got "
                               f"{L.shape} and {tr.shape}")
    if abs(kf_fps - fps) > 1e-3 * fps:
        raise InputError(None, f"key frames are at {kf_fps:g} fps; the model works at {fps:g} fps (resample first)")
    K = L.shape[0]
    if key_indices is None:
        if valid is None:
            raise InputError(None, "key_indices are required for key poses given as arrays")
        idx = np.flatnonzero(np.asarray(valid, bool))
        in_order = False
    else:
        idx = np.asarray(key_indices).reshape(-1)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            if not np.all(np.isfinite(idx)) or not np.all(idx == np.round(idx)):
                raise InputError(None, f"key indices must be integers, got {idx[:8].tolist()}")
            idx = idx.astype(np.int64)
        in_order = K == idx.size
    if idx.size < 2:
        raise InputError(None, f"in-betweening needs at least two key frames, got {idx.size}")
    u, c = np.unique(idx, return_counts=True)
    if (c > 1).any():
        raise InputError(None, f"duplicate key indices {u[c > 1][:8].tolist()}")
    if length is None:
        length = int(idx.max()) + 1 if in_order else K
    length = int(length)
    bad = idx[(idx < 0) | (idx >= length)]
    if bad.size:
        raise InputError(None, f"key indices {bad[:8].tolist()} lie outside the sequence [0, {length})")
    if not in_order and idx.max() >= K:
        raise InputError(None, f"key index {int(idx.max())} is past the {K} frames given")
    src = np.arange(idx.size) if in_order else idx
    kl, kt = L[src], tr[src]
    finite = np.isfinite(kl).all(axis=(1, 2, 3)) & np.isfinite(kt).all(axis=1)
    if not finite.all():
        raise InputError(None, f"key frames {idx[~finite][:8].tolist()} contain NaN or infinite values")
    err = np.abs(kl @ np.swapaxes(kl, -1, -2) - np.eye(3)).max(axis=(1, 2, 3))
    det = np.linalg.det(kl).min(axis=1)
    badr = (err > 1e-3) | (det < 0.5)
    if badr.any():
        raise InputError(None, f"key frames {idx[badr][:8].tolist()} hold matrices that are not rotations")
    full_L = np.tile(np.eye(3), (length, NUM_JOINTS, 1, 1))
    full_t = np.zeros((length, 3))
    full_L[idx], full_t[idx] = kl, kt
    mask = np.zeros(length, bool)
    mask[idx] = True
    if isinstance(scene, (str, os.PathLike)):
        scene = load_scene(scene)
    return KeySequence(full_L, full_t, mask, sk, fps, scene, seed)


def plan_windows(length: int, window: int, overlap: int = DEFAULT_OVERLAP) -> list[int]:
    """Window start frames: 0, then every ``window - overlap``; the last one ends on the last frame."""
    if not 0 <= overlap < window:
        raise ValueError(f"overlap must be in [0, {window}), got {overlap}")
    starts = [0]
    while starts[-1] + window < length:
        starts.append(min(starts[-1] + window - overlap, length - window))
    return starts


# ----------------------------------------------------------------------------------- sequences
class _State:
    def __init__(self, seq: KeySequence, bundle: ModelBundle, overlap: int, body):
        self.seq = seq
        self.N = bundle.config.window
        self.starts = plan_windows(seq.length, self.N, overlap)
        self.rot = np.tile(np.eye(3), (seq.length, NUM_JOINTS, 1, 1))
        self.tr = np.zeros((seq.length, 3))
        self.done = 0                      # frames [0, done) committed
        self.exact = np.zeros(seq.length, bool)
        self.window_seams: list[int] = []  # last frame each window inherited (the previous one's last key)
        self.gen = torch.Generator().manual_seed(int(seq.seed))
        self.shape = shape_feature(seq.skeleton).astype(np.float32)
        self.grid_centre = bundle.config.grid_centre
        self.body = body
        self.has_scene = scene_has_geometry(seq.scene)

    def window(self, k: int, stats):
        """Conditions of window k: normalised keys, mask, bps, occupancy, and the canonical map."""
        s, N, seq = self.starts[k], self.N, self.seq
        frames = np.arange(s, s + N)
        real = frames < seq.length
        fr = frames[real]
        L = np.tile(np.eye(3), (N, NUM_JOINTS, 1, 1))
        tr = np.zeros((N, 3))
        mask = np.zeros(N, bool)
        user = np.zeros(N, bool)
        L[real], tr[real] = seq.local_rotmats[fr], seq.transl[fr]
        mask[real] = seq.key_mask[fr]
        user[real] = seq.key_mask[fr]
        inherited = real & (frames < self.done)                     # committed frames are keys
        L[inherited], tr[inherited] = self.rot[frames[inherited]], self.tr[frames[inherited]]
        mask |= inherited
        ref = int(np.flatnonzero(mask)[0])
        R, t = canonical_transform(L, tr, frame=ref)
        ki = np.flatnonzero(mask)
        Lc, trc = apply_transform(R, t, L[ki], tr[ki])
        J = fk_numpy(Lc, trc, seq.skeleton)
        keys = np.zeros((N, FEATURE_DIM), np.float32)
        keys[ki] = encode(Lc, trc, J)
        keys_n = stats.normalise(torch.from_numpy(keys)) * torch.from_numpy(mask[:, None].astype(np.float32))
        # the grid where the network was trained to expect it: on the reference pelvis, or on the
        # box of the keys' pelvis (J[:, 0], canonical)
        centre = window_grid_centre(self.grid_centre, J[:, 0])
        occ = occupancy_grid(seq.scene, R, t, centre_xy=centre)
        bps = bps_features(L, tr, seq.skeleton, mask, seq.scene, R, self.body if self.has_scene else None)
        return dict(keys=keys_n, mask=torch.from_numpy(mask), bps=torch.from_numpy(bps),
                    shape=torch.from_numpy(self.shape), occ=torch.from_numpy(occ),
                    grid_centre=torch.from_numpy(centre),
                    has=torch.tensor(self.has_scene), R=R, t=t, frames=frames, real=real, user=user, L=L, tr=tr)

    def commit(self, k: int, w: dict, x_raw: np.ndarray, final_imp: np.ndarray) -> None:
        """Map window k's canonical result to the world and merge it (cross-fade over the overlap)."""
        R, t = w["R"], w["t"]
        Rc, trc = decode_batched(torch.from_numpy(x_raw.astype(np.float64)))
        Rw, trw = apply_transform(R.T, -R.T @ t, Rc.numpy(), trc.numpy())
        # exact keys where they were imputed at the end (step 4 of sample_windows)
        Rw[final_imp], trw[final_imp] = w["L"][final_imp], w["tr"][final_imp]
        frames, real = w["frames"], w["real"]
        fr = frames[real]
        Rw, trw = Rw[real], trw[real]
        ov = fr < self.done
        if ov.any():
            self.window_seams.append(self.done - 1)
            n = int(ov.sum())
            # smootherstep, not a linear ramp: where two windows disagree, a ramp's kink at either
            # end of the overlap is a jerk spike (jerk is the third difference); 6x^5-15x^4+10x^3
            # has zero first and second derivatives at both ends
            x = np.arange(1, n + 1) / (n + 1)
            a = (x * x * x * (x * (6.0 * x - 15.0) + 10.0))[:, None]
            f = fr[ov]
            d6 = (1 - a[:, :, None]) * rot.matrix_to_rot6d(self.rot[f]) + a[:, :, None] * rot.matrix_to_rot6d(Rw[ov])
            self.rot[f] = rot.rot6d_to_matrix(d6)
            self.tr[f] = (1 - a) * self.tr[f] + a * trw[ov]
        new = ~ov
        self.rot[fr[new]], self.tr[fr[new]] = Rw[new], trw[new]
        end = int(fr.max()) + 1
        keys_here = fr[w["user"][real]]
        if k + 1 < len(self.starts) and keys_here.size:
            # the frames after this window's last key were extrapolated towards no key: the next
            # window, which sees the keys beyond, makes them anew instead of inheriting them (a
            # fast move right after the window's end would otherwise force a jump at the seam)
            end = min(end, max(int(keys_here.max()) + 1, self.starts[k + 1] + 1))
        self.done = max(self.done, end)
        ex = (final_imp & w["user"])[real]
        self.exact[fr[ex]] = True

    def raw_motion(self, meta: dict) -> Motion:
        """The merged windows, before any post-process (exact keys put back)."""
        seq = self.seq
        ex = self.exact
        self.rot[ex], self.tr[ex] = seq.local_rotmats[ex], seq.transl[ex]
        meta["exact_frames"] = np.flatnonzero(ex).tolist()
        meta["window_seams"] = list(self.window_seams)
        return Motion(self.rot, self.tr, seq.skeleton, seq.fps, None, meta)


def post_process(motion: Motion, seam_smoothing: bool | SeamConfig = True,
                 foot_lock: bool | FootLockConfig = True, floor_contact: bool | FloorContactConfig = False,
                 body=None) -> Motion:
    """The post-processes of :func:`inbetween`, in their order, on a raw result (whose meta holds
    ``key_frames``, ``window_seams`` and ``exact_frames``): key-seam smoothing, the foot-contact
    clean-up, then the floor-contact lift (:mod:`scenemi.model.floor`, off by default; with its
    ``ground``, the body is first put on the floor before the clean-up, so that feet are planted at
    the floor's height); each True (its default config), False or None (off), or a config of its own."""
    seams = _config(seam_smoothing, SeamConfig, SEAM_DEFAULT)
    lock = _config(foot_lock, FootLockConfig, FOOT_LOCK_DEFAULT)
    floor = _config(floor_contact, FloorContactConfig, FLOOR_DEFAULT)
    if seams is not None:
        motion = smooth_seams_motion(motion, seams)
    if floor is not None and floor.ground:
        motion = ground_motion(motion, floor, body)
    if lock is not None:
        motion = foot_lock_motion(motion, lock)
    return floor_contact_motion(motion, floor, body) if floor is not None else motion


def _resolve_model(model, device) -> ModelBundle:
    if isinstance(model, ModelBundle):
        return model.to(device) if device is not None else model
    model = checkpoint_or_default(model)
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    return load_model(model, device=device)


def inbetween_many(sequences: list[KeySequence], model=None, *, steps: int = 100, guidance: float = 2.5,
                   t_star: int | None = None, eta: float | None = None, overlap: int = DEFAULT_OVERLAP,
                   device=None, body=None, progress: bool = False,
                   seam_smoothing: bool | SeamConfig = True,
                   foot_lock: bool | FootLockConfig = True, collision_guidance: float = 0.0,
                   floor_contact: bool | FloorContactConfig = False,
                   key_validation: bool | KeyValidationConfig = True) -> list[Motion]:
    """In-between several key sequences, their k-th windows denoised together in one batch (with
    ``key_validation``, each sequence's thinned keys too: :mod:`scenemi.model.keyval`)."""
    bundle = _resolve_model(model, device)
    cfg = bundle.config
    T = cfg.diffusion_steps
    if not 1 <= int(steps) <= T:
        raise InputError(None, f"steps must be in [1, {T}], got {steps}")
    t_star_eff = default_t_star(cfg) if t_star is None else int(t_star)
    if not 0 <= t_star_eff < T:
        raise InputError(None, f"t_star must be in [0, {T}), got {t_star}")
    if not math.isfinite(guidance) or guidance < 0:
        raise InputError(None, f"guidance must be a finite number >= 0, got {guidance}")
    if not math.isfinite(collision_guidance) or collision_guidance < 0:
        raise InputError(None, f"collision_guidance must be a finite number >= 0, got {collision_guidance}")
    pin_ends = cfg.pin_ends
    seams = _config(seam_smoothing, SeamConfig, SEAM_DEFAULT)
    lock = _config(foot_lock, FootLockConfig, FOOT_LOCK_DEFAULT)
    floor = _config(floor_contact, FloorContactConfig, FLOOR_DEFAULT)
    kv = _config(key_validation, KeyValidationConfig, KEY_VALIDATION_DEFAULT)
    if (floor is not None or any(scene_has_geometry(s.scene) for s in sequences)) and body is None:
        from scenemi.core.body import BodyModel

        body = BodyModel.load()
    states = []
    for s in sequences:
        if abs(s.fps - cfg.fps) > 1e-3 * cfg.fps:
            raise InputError(None, f"key frames are at {s.fps:g} fps; this model works at {cfg.fps:g} fps")
        if s.scene is None:
            log.info("no scene given: the model runs without scene")
        elif s.scene.is_empty:
            log.warning(NO_SCENE_MESSAGE)
        gaps = np.diff(np.flatnonzero(s.key_mask))
        if gaps.size and gaps.max() > cfg.window - overlap:
            log.warning("key frames up to %d frames apart: windows advance %d frames at a time, so a window may "
                        "have to reach a far key from an extrapolated pose", int(gaps.max()), cfg.window - overlap)
        states.append(_State(s, bundle, overlap, body))
    # step 2 of scenemi.model.keyval: the thinned keys of each sequence ride in the same batches
    thinned = {}
    if kv is not None:
        for i, st in enumerate(list(states)):
            kept, held = thin_keys(np.flatnonzero(st.seq.key_mask), kv.max_gap)
            if held.size:
                mask = np.zeros(st.seq.length, bool)
                mask[kept] = True
                thinned[i] = (len(states), kept, held)
                states.append(_State(replace(st.seq, key_mask=mask), bundle, overlap, body))
    n_windows = max(len(st.starts) for st in states)
    for k in range(n_windows):
        active = [st for st in states if k < len(st.starts)]
        ws = [st.window(k, bundle.stats) for st in active]
        wb = WindowBatch(torch.stack([w["keys"] for w in ws]), torch.stack([w["mask"] for w in ws]),
                         torch.stack([w["bps"] for w in ws]), torch.stack([w["shape"] for w in ws]),
                         torch.stack([w["occ"] for w in ws]), torch.stack([w["has"] for w in ws]),
                         grid_centre=torch.stack([w["grid_centre"] for w in ws]))
        if collision_guidance > 0:
            wb = _with_clearance(wb, active, ws)
        x0 = sample_windows(bundle, wb, steps=steps, guidance=guidance, t_star=t_star_eff, eta=eta,
                            generators=[st.gen for st in active], pin_ends=pin_ends, progress=progress,
                            collision_guidance=collision_guidance)
        x_raw = bundle.stats.denormalise(x0.float()).cpu().numpy()
        B, N = wb.mask.shape
        fin = imputation_mask(wb.mask, torch.zeros(B, dtype=torch.long), t_star_eff, pin_ends).numpy()
        for b, (st, w) in enumerate(zip(active, ws)):
            st.commit(k, w, x_raw[b], fin[b])
    out = []
    for i, st in enumerate(states[:len(sequences)]):
        seq = st.seq
        meta = {"frame": "world", "producer": "scenemi.inbetween", "steps": int(steps), "guidance": float(guidance),
                "collision_guidance": float(collision_guidance),
                "t_star": t_star_eff, "eta": (1.0 if steps == T else 0.0) if eta is None else float(eta),
                "seed": int(seq.seed), "windows": len(st.starts), "window_starts": st.starts,
                "key_frames": np.flatnonzero(seq.key_mask).tolist(),
                "scene": "given" if st.has_scene else "none", "model": bundle.source, "model_config": cfg.name}
        if not st.has_scene:
            meta["scene_note"] = NO_SCENE_MESSAGE
        result = st.raw_motion(meta)
        if kv is not None:
            result = _validate_on_keys(result, seq, thinned.get(i), states, kv)
        result = post_process(result, seams, lock, floor, body=st.body)
        _check_key_departure(result, seq)
        out.append(result)
    return out


def _validate_on_keys(result: Motion, seq: KeySequence, plan, states: list, kv: KeyValidationConfig) -> Motion:
    """Steps 3-4 of :mod:`scenemi.model.keyval`: the raw result blended with the keys'
    interpolation by the weight that the held-out keys give; ``meta['key_validation']`` says what
    was measured (or why nothing could be)."""
    if plan is None:
        result.meta["key_validation"] = {"held_keys": [], "note": "too few keys, or only gaps longer than "
                                         f"{kv.max_gap} frames once thinned: the network's output is kept"}
        return result
    j, kept, held = plan
    keys = Motion(seq.local_rotmats, seq.transl, seq.skeleton, seq.fps)
    thin_net = states[j].raw_motion({})
    a, info = blend_weight(interpolate(keys, kept).joints, thin_net.joints, keys.joints[held], held, seq.length,
                           kv.sigma)
    info["kept_keys"] = kept.tolist()
    blended = blend(interpolate(keys, np.flatnonzero(seq.key_mask)), result, a, keep=result.meta["exact_frames"])
    blended.meta["key_validation"] = info
    if info["weight_mean"] < 0.5:
        log.info("held-out keys: the network's in-between is %.1f cm from them, interpolation's %.1f: blended "
                 "towards interpolation (weight %.2f on the network)", 100 * info["error_network_m"],
                 100 * info["error_interpolation_m"], info["weight_mean"])
    return blended


def _check_key_departure(result: Motion, seq: KeySequence) -> None:
    """``meta['key_departure_m']``: the mean distance of the result's joints from the key poses'
    (FK on the same skeleton) at the key frames; a warning when it exceeds
    :data:`KEY_DEPARTURE_WARN_M`, so a result worse than interpolating the keys does not pass
    silently."""
    k = np.flatnonzero(seq.key_mask)
    J_key = fk_numpy(seq.local_rotmats[k], seq.transl[k], seq.skeleton)
    d = float(np.linalg.norm(result.joints[k] - J_key, axis=-1).mean())
    result.meta["key_departure_m"] = d
    if d > KEY_DEPARTURE_WARN_M:
        log.warning("the in-between departs from its key poses by %.1f cm on average at the key frames (more than "
                    "%.0f): the motion is unlike what the model learnt, and may be further from the truth than "
                    "interpolating the keys (scenemi.core.baselines.interpolate)", 100 * d, 100 * KEY_DEPARTURE_WARN_M)


def _config(value, kind, default):
    """A post-process's config from True (its default), False (off) or a config of its own."""
    if isinstance(value, kind):
        return value
    return default if value else None


def inbetween(keyframes, key_indices=None, scene=None, model=None, *, length: int | None = None,
              steps: int = 100, guidance: float = 2.5, t_star: int | None = None, eta: float | None = None,
              seed: int = 0, overlap: int = DEFAULT_OVERLAP, device=None, skeleton: Skeleton | None = None,
              body=None, progress: bool = False, seam_smoothing: bool | SeamConfig = True,
              foot_lock: bool | FootLockConfig = True, collision_guidance: float = 0.0,
              floor_contact: bool | FloorContactConfig = False,
              key_validation: bool | KeyValidationConfig = True) -> Motion:
    """Scene-aware motion in-betweening (SceneMI) of key poses, any length, in the world frame.

    Args:
        keyframes: a :class:`Motion` (or ``(local_rotmats, transl)`` / a dict of arrays with
            ``skeleton=``): on the full timeline (keys at ``key_indices``, default its ``valid``
            frames), or exactly the key poses in the order of ``key_indices``.
        key_indices: frame index of each key (at least two, inside the sequence, no duplicates).
        scene: a :class:`Scene`, a scene file, or None. No geometry: the model runs without scene
            (logged, and ``meta['scene'] == 'none'``).
        model: a :class:`ModelBundle`, a checkpoint path (``.pt`` / ``.safetensors``), or None for
            ``$SCENEMI_CHECKPOINT``, else the checkpoint shipped in the package.
        length: frames of the result (default: the motion's length, or the last key + 1).
        steps: sampling steps (1000 = the full schedule); ``eta`` defaults to 0 (DDIM) for fewer
            steps and 1 (ancestral DDPM, the paper's sampler) for all 1000.
        guidance: classifier-free guidance scale w on the global scene (paper: 2.5).
        collision_guidance: eta_c of the collision guidance (module doc, step 2b; 0: off, the
            paper's sampler): pushes the generated frames out of the scene's furniture.
        t_star: T*, keys imputed while t >= T* (default: the model's, 20 for a noise-aware model).
        seed: the result is a deterministic function of the inputs and the seed.
        seam_smoothing: smooth the poses around each key after sampling (:mod:`scenemi.model.seams`;
            True: its default width, a :class:`SeamConfig`, or False).
        foot_lock: then clean up foot sliding (:mod:`scenemi.model.footlock`; True: its
            default thresholds, a :class:`FootLockConfig`, or False for the raw samples).
        floor_contact: put the body on the floor z = 0 where a foot supports it (before the
            foot clean-up), then lift it out of the floor (:mod:`scenemi.model.floor`;
            True, a :class:`FloorContactConfig`, or False: off, as the paper).
        key_validation: hold every other key out, in-between the rest too, and blend the result
            towards the keys' interpolation as far as the held-out keys say the network is worse
            (:mod:`scenemi.model.keyval`; True, a :class:`KeyValidationConfig`, or False: the
            network's output as sampled, as the paper). Doubles the batch: 1.3-1.6x the time on a CPU.
    Returns:
        a :class:`Motion` of ``length`` frames, world frame; joints are FK of its rotations.
    """
    seq = prepare_keys(keyframes, key_indices, length=length, scene=scene, skeleton=skeleton,
                       fps=30.0 if not isinstance(keyframes, Motion) else keyframes.fps, seed=seed)
    bundle = _resolve_model(model, device)
    if abs(seq.fps - bundle.config.fps) > 1e-3 * bundle.config.fps:
        raise InputError(None, f"key frames are at {seq.fps:g} fps; the model works at {bundle.config.fps:g} fps "
                               "(resample first)")
    return inbetween_many([seq], bundle, steps=steps, guidance=guidance, t_star=t_star, eta=eta, overlap=overlap,
                          body=body, progress=progress, seam_smoothing=seam_smoothing, foot_lock=foot_lock,
                          collision_guidance=collision_guidance, floor_contact=floor_contact,
                          key_validation=key_validation)[0]
