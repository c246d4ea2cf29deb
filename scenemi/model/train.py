"""Training SceneMI: window datasets, normalisation statistics, the losses and the training loop.

**Datasets.** A corpus (ours, TRUMANS, AMASS, ...) is one :class:`WindowDataset` subclass whose
items are dicts of numpy arrays (see :data:`ITEM_KEYS`):

==============  ================  =========================================================
key             shape / dtype     meaning
==============  ================  =========================================================
x               (N, 201) f32      canonicalised motion features (:mod:`scenemi.core.features`)
offsets         (22, 3) f32       the subject skeleton's rest offsets (for FK in the losses)
shape           (7,) f32          body-shape feature b
occupancy       (24, 48, 48) u8   global occupancy grid c_g (:mod:`scenemi.model.scene_features`)
grid_centre     (2,) f32          its horizontal centre in the canonical frame (zeros, or with
                                  ``grid_centre="keys"`` the centre of the window's pelvis path)
bps             (N, 64, 3) f32    BPS offsets at *every* frame (the key mask zeroes them)
has_scene       () bool           False: no geometry, c_g is always dropped and bps is zero
x_ext           (N + 30, 201) f32 the window and the frames after it (for time warping,
                                  :mod:`scenemi.model.augment`), the last real one repeated
n_ext           () int64          how many frames of x_ext are real (>= N, or n_valid)
n_valid         () int64          how many frames of x are real: N, or fewer for a window of a
                                  short clip held at its last pose (``min_frames``); the losses
                                  count the real frames only
==============  ================  =========================================================

:class:`MotionWindowDataset` cuts 121-frame windows out of :class:`~scenemi.core.motion.Motion`
objects (with optional scenes), canonicalises each at its first frame and computes the scene
features once (cached in memory by default).

**One training step** (paper Sec. 3.2 and 3.2.1; :func:`training_losses`):

0. Augmentation when the config asks for it (``aug_*``; :mod:`scenemi.model.augment`): bone
   lengths and proportions, time warping; off in the presets the shipped model was trained with.
1. x0 = (x - mean) / std; t ~ U{0..T-1}; x_t = q_sample(x0, t, eps).
2. Key mask m: with probability ``p_prefix`` the first 60 frames plus keys every r frames (the
   autoregressive case, last frame free), with ``p_interval`` keys every r frames plus the last
   (r from ``intervals``), otherwise k ~ U{2..N} keys including the first and the last; with
   ``p_sparse_scene``, a window with a scene instead gets keys every ``sparse_every`` frames.
3. Noise-aware keys: level l ~ U(0, noise_max); l degrees of Gaussian noise on every joint
   rotation (right-multiplied axis-angle), l cm on the root translation, joints recomputed by FK;
   the first and last frame stay clean.
4. Imputation x_t' = m * s + (1 - m) * x_t with s the noisy keys, only while t >= T*; keys on
   the first / last frame (clean) at every step when ``pin_ends``.
5. The global scene is dropped with probability ``p_drop_scene`` (only c_g; keys and BPS stay).
6. Loss = L_simple (MSE on x0, mean over the N frames and 201 dims; the padding to 128 frames is
   cropped before the loss) + 2.0 L_joints (squared distance of FK joints of the predicted
   rotations and root translation to the ground-truth joints, mean over frames and joints)
   + 10.0 L_vel (the same on frame-to-frame joint displacements) + ``lambda_acc`` L_acc (the
   same on second differences: high-frequency jitter, which L_vel barely sees, shows up in
   jerk) + ``lambda_foot`` L_foot (MDM's
   foot-contact loss, Tevet et al. 2023 Sec. 4: the squared displacement of the predicted ankle
   and toe joints over the steps where the ground-truth foot is planted, i.e. its toe below
   ``FOOT_HEIGHT_THRESH`` in both frames and slower than ``FOOT_SPEED_THRESH``, the thresholds of
   the foot-skating metric; mean over steps and the four joints). The paper has neither L_acc
   nor L_foot (both 0 in the ``paper`` preset). Where the global scene is kept, ``lambda_pen``
   L_pen (:func:`penetration_loss`): how far the predicted joints and bone midpoints reach into
   the occupancy grid's furniture beyond the truth's own reach, not in the paper either.

**Loop** (:func:`train`): AdamW, gradient clipping, EMA weights (with warm-up), CUDA with mixed
precision (bf16, or fp16 with a grad scaler) when present, CPU otherwise; every step's randomness
comes from a generator seeded by (seed, step) and the batches are a function of the step, so a
resumed run continues exactly; resumable checkpoints carry the configs and the statistics; a tqdm
bar; a JSON-lines loss log.
"""
from __future__ import annotations

import abc
import copy
import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from scenemi.core import rotations as rot
from scenemi.model.checkpoint import (STD_FLOOR, ModelBundle, Stats, compare_configs, export_safetensors, load_checkpoint,
                         load_state, prior_stages, save_checkpoint, training_history, upgrade_config)
from scenemi.model.augment import EXTRA_FRAMES, AugmentConfig, augment_batch
from scenemi.model.diffusion import CosineSchedule
from scenemi.errors import InputError
from scenemi.core.features import (FEATURE_DIM, SL_JOINTS, apply_transform, canonicalize, decode_batched, encode,
                                   shape_feature)
from scenemi.core.io.atomic import write_json
from scenemi.core.motion import Motion
from scenemi.model.nn import ModelConfig, SceneMIDenoiser, get_config
from scenemi.core.scene import Scene
from scenemi.model.scene_features import (GRID_CENTRES, bps_features, occupancy_grid, penetration_field, sample_field,
                                          scene_has_geometry, window_grid_centre)
from scenemi.core.metrics import FOOT_HEIGHT_THRESH, FOOT_SPEED_THRESH
from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS, NUM_JOINTS, PARENTS, forward_kinematics

log = logging.getLogger("scenemi")

ITEM_KEYS = ("x", "offsets", "shape", "occupancy", "grid_centre", "bps", "has_scene", "x_ext", "n_ext", "n_valid")


# ----------------------------------------------------------------------------------- datasets
class WindowDataset(abc.ABC):
    """A corpus of fixed-length canonical windows; ``__getitem__`` returns a dict with ITEM_KEYS."""

    window: int = 121

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def __getitem__(self, i: int) -> dict: ...


class MotionWindowDataset(WindowDataset):
    """Windows of ``window`` frames every ``stride`` frames over a list of motions.

    Args:
        motions: :class:`Motion` objects (world frame, 30 fps). Windows with an invalid frame and
            motions shorter than a window are skipped, unless ``min_frames``:
        min_frames: a motion of at least this many frames but fewer than ``window`` (all valid)
            gives one window, held at its last pose to the window's length; its item's ``n_valid``
            says how many frames are real, and the losses count only those. Short clips are most
            of some sources (HDM05's cut takes: a median of 48 frames), and what they hold is
            otherwise never trained on. None: skipped.
        scenes: None, one :class:`Scene` for all motions, or one Scene-or-None per motion.
        cache: keep the computed items in memory (about 0.3 MB a window).
        signed: passed to :func:`scenemi.model.scene_features.occupancy_grid`.
        grid_centre: where the occupancy grid is centred, as the network's
            :attr:`~scenemi.model.nn.ModelConfig.grid_centre` (``train`` checks they agree):
            ``"first"`` the window's first pelvis, ``"keys"`` the box of its pelvis path.
    """

    def __init__(self, motions, scenes=None, window: int = 121, stride: int = 30, cache: bool = True,
                 body=None, signed: bool | None = None, fps: float = 30.0, min_frames: int | None = None,
                 grid_centre: str = "first"):
        self.motions = list(motions)
        if not self.motions:
            raise InputError(None, "no motions to build a dataset from")
        if scenes is None or isinstance(scenes, Scene):
            scenes = [scenes] * len(self.motions)
        scenes = list(scenes)
        if len(scenes) != len(self.motions):
            raise InputError(None, f"{len(scenes)} scenes for {len(self.motions)} motions")
        self.scenes = scenes
        self.window, self.stride = int(window), int(stride)
        if self.window < 2 or self.stride < 1:
            raise ValueError(f"window must be >= 2 and stride >= 1, got {window}, {stride}")
        if min_frames is not None and not 2 <= int(min_frames) <= self.window:
            raise ValueError(f"min_frames must be within [2, window = {self.window}], got {min_frames}")
        self.min_frames = None if min_frames is None else int(min_frames)
        self.signed, self._body, self.cache = signed, body, cache
        if grid_centre not in GRID_CENTRES:
            raise ValueError(f"grid_centre must be one of {GRID_CENTRES}, got {grid_centre!r}")
        self.grid_centre = grid_centre
        self._cache: dict[int, dict] = {}
        self.index: list[tuple[int, int]] = []
        self._n_valid: dict[int, int] = {}          # index position -> real frames, short windows only
        skipped = 0
        for mi, m in enumerate(self.motions):
            if not isinstance(m, Motion):
                raise InputError(None, f"motion {mi} is a {type(m).__name__}, not a Motion")
            if abs(m.fps - fps) > 1e-3 * fps:
                raise InputError(m.meta.get("source"), f"motion {mi} is at {m.fps:g} fps; SceneMI windows are at {fps:g} fps")
            n = len(m)
            if self.min_frames is not None and self.min_frames <= n < self.window:
                if m.valid.all():
                    self._n_valid[len(self.index)] = n
                    self.index.append((mi, 0))
                else:
                    skipped += 1
                continue
            starts = list(range(0, n - self.window + 1, self.stride))
            if n >= self.window and starts[-1] != n - self.window:
                starts.append(n - self.window)          # the tail too
            for s in starts:
                if m.valid[s:s + self.window].all():
                    self.index.append((mi, s))
                else:
                    skipped += 1
        if skipped:
            log.info("dataset: %d windows skipped (invalid frames)", skipped)
        if not self.index:
            raise InputError(None, f"no complete {self.window}-frame windows in {len(self.motions)} motions")

    def __len__(self) -> int:
        return len(self.index)

    def n_valid(self, i: int) -> int:
        """The real frames of window ``i``: ``window``, or fewer for a held short clip."""
        return self._n_valid.get(i, self.window)

    @property
    def body(self):
        if self._body is None:
            from scenemi.core.body import BodyModel

            self._body = BodyModel.load()
        return self._body

    def __getitem__(self, i: int) -> dict:
        if i in self._cache:
            return self._cache[i]
        mi, s = self.index[i]
        m, scene = self.motions[mi], self.scenes[mi]
        nv = self.n_valid(i)
        hold = np.minimum(np.arange(self.window), nv - 1) + s      # a short clip held at its last pose
        L, tr, J = m.local_rotmats[hold], m.transl[hold], m.joints[hold]
        (Lc, trc, Jc), (R, t) = canonicalize(L, tr, J, frame=0)
        has = scene_has_geometry(scene)
        x = encode(Lc, trc, Jc).astype(np.float32)
        # the frames after the window, in its canonical frame, up to the first invalid one (none
        # for a held short clip: time warping would stretch it)
        e = s + self.window
        more = m.valid[e:e + EXTRA_FRAMES] if nv == self.window else np.zeros(0, bool)
        n_more = int(np.argmin(more)) if not more.all() else len(more)
        ext = encode(*apply_transform(R, t, m.local_rotmats[e:e + n_more], m.transl[e:e + n_more],
                                      m.joints[e:e + n_more])).astype(np.float32)
        x_ext = np.concatenate([x, ext] + [(ext if n_more else x)[-1:]] * (EXTRA_FRAMES - n_more))
        centre = window_grid_centre(self.grid_centre, Jc[:nv, 0])
        item = {
            "x": x_ext[:self.window],          # a view: the cache holds the window's frames once
            "x_ext": x_ext,
            "n_ext": np.int64(nv + n_more),
            "n_valid": np.int64(nv),
            "offsets": m.skeleton.offsets.astype(np.float32),
            "shape": shape_feature(m.skeleton).astype(np.float32),
            "occupancy": occupancy_grid(scene, R, t, signed=self.signed, centre_xy=centre),
            "grid_centre": centre,
            "bps": bps_features(L, tr, m.skeleton, np.ones(self.window, bool), scene, R, self.body if has else None),
            "has_scene": np.bool_(has),
        }
        if self.cache:
            self._cache[i] = item
        return item


def collate(items: list[dict]) -> dict[str, torch.Tensor]:
    """Stack items; ``x_ext``/``n_ext`` are optional (a dataset without them is not time-warped)."""
    return {k: torch.from_numpy(np.stack([np.asarray(it[k]) for it in items])) for k in ITEM_KEYS if k in items[0]}


def compute_stats(dataset: WindowDataset, std_floor: float = STD_FLOOR) -> Stats:
    """Mean and std (floored at ``std_floor``) of the 201-D features over every frame of the dataset."""
    s = np.zeros(FEATURE_DIM)
    s2 = np.zeros(FEATURE_DIM)
    n = 0
    for i in range(len(dataset)):
        x = np.asarray(dataset[i]["x"], np.float64)
        s += x.sum(0)
        s2 += (x * x).sum(0)
        n += x.shape[0]
    mean = s / n
    std = np.sqrt(np.maximum(s2 / n - mean * mean, 0.0))
    return Stats(mean, np.maximum(std, std_floor))


# ----------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class TrainConfig:
    steps: int = 1_200_000              # official SceneMI num_steps
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 0.01
    betas: tuple = (0.9, 0.999)
    warmup_steps: int = 0
    anneal: bool = False                # linear decay of the lr to 0 at ``steps``
    grad_clip: float = 1.0
    ema_decay: float = 0.9999           # GMD avg_model_beta; warm-up min(decay, (1+s)/(10+s))
    lambda_joints: float = 2.0
    lambda_vel: float = 10.0
    lambda_foot: float = 0.0            # MDM's foot-contact loss (not in the paper)
    lambda_acc: float = 0.0             # joint-acceleration matching (not in the paper)
    # scene penetration beyond the truth's (not in the paper): the key poses already say where the
    # body goes, so without it nothing in the losses needs the scene, and the scene branch learns
    # to change nothing (measured: the same collisions with and without scene features)
    lambda_pen: float = 0.0
    pen_margin_cells: int = 1           # the penalty starts this many 0.1 m cells outside geometry
    shortcut_boost: float = 1.0         # draw weight of a window whose room is a shortcut room
    # with this probability a window with a scene gets keys every ``sparse_every`` frames and the
    # last instead of the mask of step 2: the setting in which the straight in-between crosses the
    # furniture, which the other masks (about 5% of them that sparse) seldom leave room for
    p_sparse_scene: float = 0.0
    sparse_every: int = 60
    p_drop_scene: float = 0.1
    p_interval: float = 0.3
    intervals: tuple = (3, 5, 10, 15, 20, 30, 60)
    p_prefix: float = 0.1
    prefix: int = 60                    # v, the frames an autoregressive window inherits
    noise_max: float = 1.0              # l ~ U(0, noise_max): l deg, l cm
    seed: int = 0
    log_every: int = 100
    save_every: int = 10_000
    num_workers: int = 0
    amp: bool = True                    # mixed precision on CUDA
    # augmentation (scenemi.model.augment; 0 / 1.0 = off): bone sizes and proportions, tempo
    aug_bone_global: float = 0.0        # global size factor U(1 - a, 1 + a)
    aug_bone_part: float = 0.0          # per body part, on top of it
    aug_speed_min: float = 1.0          # tempo factor, log-uniform in [min, max]
    aug_speed_max: float = 1.0
    aug_p_time_warp: float = 0.5        # fraction of the scene-free windows time-warped
    # source balance a: a window of a source with n windows is drawn with weight n^-a (0: every
    # window alike, one epoch-wise permutation; 1: every source alike). One studio can be 99% of
    # a corpus, and what the others hold (HDM05's lying down) is then all but never seen.
    balance_sources: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "betas", tuple(self.betas))
        object.__setattr__(self, "intervals", tuple(int(r) for r in self.intervals))
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("steps and batch_size must be >= 1")
        if not (0 <= self.p_prefix and 0 <= self.p_interval and self.p_prefix + self.p_interval <= 1):
            raise ValueError("p_prefix + p_interval must be within [0, 1]")
        if self.lambda_pen < 0 or self.pen_margin_cells < 0 or self.shortcut_boost <= 0:
            raise ValueError("lambda_pen and pen_margin_cells must be >= 0 and shortcut_boost > 0")
        if not 0.0 <= self.balance_sources <= 1.0:
            raise ValueError(f"balance_sources must be within [0, 1], got {self.balance_sources}")

    def augment(self) -> AugmentConfig:
        return AugmentConfig(bone_global=self.aug_bone_global, bone_part=self.aug_bone_part,
                             speed_min=self.aug_speed_min, speed_max=self.aug_speed_max,
                             p_time_warp=self.aug_p_time_warp)

    @classmethod
    def of_checkpoint(cls, ck: dict, path) -> "TrainConfig | None":
        """The training configuration a checkpoint was trained with (None when it has none);
        InputError naming ``path`` when it does not fit this code."""
        if not ck.get("train_config"):
            return None
        try:
            return cls(**ck["train_config"])
        except (TypeError, ValueError) as e:
            raise InputError(path, f"checkpoint training configuration does not match this code ({e})") from None

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["betas"], d["intervals"] = list(self.betas), list(self.intervals)
        return d

    def replace(self, **kw) -> "TrainConfig":
        return dataclasses.replace(self, **{k: v for k, v in kw.items() if v is not None})


TRAIN_PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(),
    # regular key intervals more often than the paper (0.6 vs 0.3): a short schedule spends its
    # steps on the settings that are evaluated
    # and foot-contact and acceleration losses: planted feet and jitter, the first things a short
    # schedule gets wrong (the shipped model's stage 2; its stage 1 had 50 and 0)
    "cpu": TrainConfig(steps=200_000, batch_size=32, lr=2e-4, warmup_steps=500, anneal=True, ema_decay=0.999,
                       log_every=50, save_every=2_000, p_interval=0.6, lambda_foot=100.0, lambda_acc=40.0),
    # for tests: overfits one clip in 300 steps (about 15 s on 2 cores)
    "tiny": TrainConfig(steps=300, batch_size=4, lr=3e-3, warmup_steps=20, ema_decay=0.99, log_every=20,
                        save_every=1_000_000),
}


# ----------------------------------------------------------------------------------- masks, noise
def sample_key_masks(B: int, N: int, g: torch.Generator, cfg: TrainConfig) -> torch.Tensor:
    """(B, N) bool key masks (see the module doc, step 2)."""
    masks = torch.zeros(B, N, dtype=torch.bool)
    u = torch.rand(B, generator=g).tolist()
    for b in range(B):
        r = cfg.intervals[int(torch.randint(len(cfg.intervals), (1,), generator=g))]
        if u[b] < cfg.p_prefix and cfg.prefix < N:
            masks[b, :cfg.prefix] = True
            masks[b, cfg.prefix - 1 + r::r] = True
        elif u[b] < cfg.p_prefix + cfg.p_interval:
            masks[b, ::r] = True
            masks[b, N - 1] = True
        else:
            k = int(torch.randint(2, N + 1, (1,), generator=g))
            masks[b, 0] = masks[b, N - 1] = True
            if k > 2:
                masks[b, 1 + torch.randperm(N - 2, generator=g)[:k - 2]] = True
    return masks


def sparse_scene_masks(mask: torch.Tensor, has_scene: torch.Tensor, g: torch.Generator,
                       cfg: TrainConfig) -> torch.Tensor:
    """``mask`` (B, N) with, for each window with a scene drawn with probability
    ``cfg.p_sparse_scene``, keys every ``cfg.sparse_every`` frames and the last instead."""
    B, N = mask.shape
    sparse = (torch.rand(B, generator=g) < cfg.p_sparse_scene).to(mask.device) & has_scene.to(mask.device).bool()
    if not bool(sparse.any()):
        return mask
    m = torch.zeros(N, dtype=torch.bool, device=mask.device)
    m[::cfg.sparse_every] = True
    m[N - 1] = True
    out = mask.clone()
    out[sparse] = m
    return out


def perturb_keys(x_raw: torch.Tensor, offsets: torch.Tensor, level: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Noisy copies of raw (B, N, 201) features: ``level`` (B,) degrees on every joint rotation and
    ``level`` cm on the root translation, joints by FK; frames 0 and N-1 unchanged."""
    B, N, _ = x_raw.shape
    R, tr = decode_batched(x_raw)
    sig_r = (level * math.pi / 180.0).to(x_raw)[:, None, None, None]
    sig_t = (level / 100.0).to(x_raw)[:, None, None]
    aa = torch.randn(B, N, NUM_JOINTS, 3, generator=g).to(x_raw) * sig_r
    Rn = R @ rot.axis_angle_to_matrix(aa)
    trn = tr + torch.randn(B, N, 3, generator=g).to(x_raw) * sig_t
    J, _ = forward_kinematics(Rn, trn, offsets[:, None])
    xn = encode(Rn, trn, J)
    xn[:, 0], xn[:, -1] = x_raw[:, 0], x_raw[:, -1]
    return xn


def fk_joints(x_raw: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Joints (B, N, 22, 3) by FK of the rotations and root translation in raw features."""
    R, tr = decode_batched(x_raw)
    return forward_kinematics(R, tr, offsets[:, None])[0]


def imputation_mask(mask: torch.Tensor, t: torch.Tensor, t_star: int, pin_ends: bool) -> torch.Tensor:
    """(B, N) bool: where x_t is replaced by the keys at step t (keys while t >= T*; end keys always)."""
    imp = mask & (t >= t_star)[:, None]
    if pin_ends:
        ends = torch.zeros_like(mask)
        ends[:, 0] = ends[:, -1] = True
        imp = imp | (mask & ends)
    return imp


def training_losses(net: SceneMIDenoiser, schedule: CosineSchedule, batch: dict, stats: Stats, tcfg: TrainConfig,
                    g: torch.Generator, autocast=None) -> dict[str, torch.Tensor]:
    cfg = net.cfg
    dev = batch["x"].device
    batch = augment_batch(batch, g, tcfg.augment())                                       # 0.
    x_raw = batch["x"].float()
    B, N, _ = x_raw.shape
    x0 = stats.normalise(x_raw)
    t = torch.randint(0, schedule.T, (B,), generator=g).to(dev)
    eps = torch.randn(B, N, FEATURE_DIM, generator=g).to(dev)
    x_t = schedule.q_sample(x0, t, eps)                                                    # 1.
    mask = sample_key_masks(B, N, g, tcfg).to(dev)                                         # 2.
    if tcfg.p_sparse_scene > 0:      # (drawn only when asked: other runs keep their random streams)
        mask = sparse_scene_masks(mask, batch["has_scene"].to(dev), g, tcfg)
    valid = None
    if "n_valid" in batch and bool((batch["n_valid"] < N).any()):
        # a held short clip: its last real frame and the hold after it are keys, as they are the truth
        valid = torch.arange(N, device=dev)[None] < batch["n_valid"].to(dev)[:, None]     # (B, N)
        short = torch.nonzero(batch["n_valid"].to(dev) < N).flatten()
        mask = mask | ~valid
        mask[short, batch["n_valid"].to(dev)[short] - 1] = True
    if cfg.noise_aware:                                                                    # 3.
        level = torch.rand(B, generator=g) * tcfg.noise_max
        keys = stats.normalise(perturb_keys(x_raw, batch["offsets"].float(), level.to(dev), g))
        t_star = cfg.t_star
    else:
        keys, t_star = x0, 0
    imp = imputation_mask(mask, t, t_star, cfg.pin_ends)[..., None].to(x0.dtype)            # 4.
    x_in = imp * keys + (1 - imp) * x_t
    keep = (torch.rand(B, generator=g) >= tcfg.p_drop_scene).to(dev) & batch["has_scene"].to(dev)  # 5.
    bps = batch["bps"].float() * mask[..., None, None].to(torch.float32)
    ctx = autocast if autocast is not None else torch.autocast(dev.type, enabled=False)
    with ctx:
        centre = batch["grid_centre"].float().to(dev) if "grid_centre" in batch else None
        scene_emb = net.encode_scene(batch["occupancy"], centre)
        pred = net(x_in, t, mask, bps, batch["shape"].float(), scene_emb, keep.float())
    pred = pred.float()
    l_simple = _frame_mean((pred - x0) ** 2, valid)                                      # 6.
    J_pred = fk_joints(stats.denormalise(pred), batch["offsets"].float())
    J_gt = x_raw[..., SL_JOINTS].reshape(B, N, NUM_JOINTS, 3)
    l_joints = _frame_mean(((J_pred - J_gt) ** 2).sum(-1), valid)
    l_vel = _difference_loss(J_pred, J_gt, 1, valid)
    l_foot = foot_contact_loss(J_pred, J_gt, 1.0 / net.cfg.fps, valid)
    l_acc = accel_loss(J_pred, J_gt, valid)
    l_pen = (penetration_loss(J_pred, J_gt, batch["occupancy"], keep, tcfg.pen_margin_cells, valid, centre)
             if tcfg.lambda_pen > 0 else J_pred.new_zeros(()))
    loss = (l_simple + tcfg.lambda_joints * l_joints + tcfg.lambda_vel * l_vel + tcfg.lambda_foot * l_foot
            + tcfg.lambda_acc * l_acc + tcfg.lambda_pen * l_pen)
    return {"loss": loss, "l_simple": l_simple, "l_joints": l_joints, "l_vel": l_vel, "l_foot": l_foot,
            "l_acc": l_acc, "l_pen": l_pen}


def body_points(J: torch.Tensor) -> torch.Tensor:
    """(..., 43, 3): the 22 joints and the midpoints of the 21 bones, a coarse sampling of the body."""
    mid = 0.5 * (J[..., 1:, :] + J[..., list(PARENTS[1:]), :])
    return torch.cat([J, mid], dim=-2)


def penetration_loss(J_pred: torch.Tensor, J_gt: torch.Tensor, occupancy: torch.Tensor, keep: torch.Tensor,
                     margin_cells: int = 1, valid: torch.Tensor | None = None,
                     grid_centre: torch.Tensor | None = None) -> torch.Tensor:
    """L_pen on (B, N, 22, 3) canonical joints: the squared excess of the predicted body points'
    penalty (:func:`scenemi.model.scene_features.penetration_field`, metres into or near the
    occupied cells) over the true body's at the same point, mean over the windows whose global
    scene the network saw (``keep``), frames and points. Relative to the truth, so that a body
    that sits or leans on furniture as the truth does pays nothing. ``grid_centre`` (B, 2): the
    grids' centres (default the origin)."""
    sel = torch.as_tensor(keep, dtype=torch.bool, device=J_pred.device)
    if not bool(sel.any()):
        return J_pred.new_zeros(())
    field = penetration_field(occupancy[sel.to(occupancy.device)].to(J_pred.device), margin_cells)
    B = int(sel.sum())
    N = J_pred.shape[1]
    p_pred = body_points(J_pred[sel]).reshape(B, -1, 3)
    p_gt = body_points(J_gt[sel]).reshape(B, -1, 3)
    c = None if grid_centre is None else grid_centre[sel.to(grid_centre.device)].to(J_pred.device)
    excess = torch.relu(sample_field(field, p_pred, c) - sample_field(field, p_gt, c).detach())
    return _frame_mean((excess ** 2).reshape(B, N, -1), None if valid is None else valid[sel])


def _frame_mean(v: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``v`` (B, N, ...) over its real frames (``valid`` (B, N) bool; None: all)."""
    if valid is None:
        return v.mean()
    w = valid.to(v.dtype).reshape(valid.shape + (1,) * (v.ndim - 2))
    per_frame = v[0, 0].numel()
    return (v * w).sum() / (w.sum() * per_frame).clamp_min(1.0)


def _valid_steps(valid: torch.Tensor | None, order: int) -> torch.Tensor | None:
    """(B, N - order) bool: the differences of ``order`` whose frames are all real."""
    if valid is None:
        return None
    out = valid[:, order:]
    for k in range(order):
        out = out & valid[:, k:valid.shape[1] - order + k]
    return out


def accel_loss(J_pred: torch.Tensor, J_gt: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """L_acc on (B, N, 22, 3) joints: squared error of the second differences along time (m per
    frame^2), mean over frames and joints. It matches the truth's acceleration rather than
    minimising it, so it penalises jitter without rewarding a glide."""
    return _difference_loss(J_pred, J_gt, 2, valid)


def _difference_loss(J_pred: torch.Tensor, J_gt: torch.Tensor, order: int,
                     valid: torch.Tensor | None = None) -> torch.Tensor:
    """Squared distance of the ``order``-th differences along time (dim 1), summed over x, y, z,
    mean over the rest: order 1 is L_vel, 2 is L_acc."""
    d2 = ((torch.diff(J_pred, n=order, dim=1) - torch.diff(J_gt, n=order, dim=1)) ** 2).sum(-1)
    return _frame_mean(d2, _valid_steps(valid, order))


def foot_contact_loss(J_pred: torch.Tensor, J_gt: torch.Tensor, dt: float,
                      valid: torch.Tensor | None = None) -> torch.Tensor:
    """MDM's L_foot on (B, N, 22, 3) joints: squared displacement of the predicted ankle and toe
    of each foot over the steps where the true foot is planted (toe low in both frames and slow)."""
    toe_gt = J_gt[:, :, list(FOOT_JOINTS)]                                             # (B, N, 2, 3)
    low = toe_gt[..., 2] < FOOT_HEIGHT_THRESH
    slow = (toe_gt[:, 1:, :, :2] - toe_gt[:, :-1, :, :2]).norm(dim=-1) < FOOT_SPEED_THRESH * dt
    planted = (low[:, 1:] & low[:, :-1] & slow).to(J_pred.dtype)                          # (B, N-1, 2)
    foot = J_pred[:, :, list(ANKLE_JOINTS) + list(FOOT_JOINTS)]                           # ankles, toes
    d2 = ((foot[:, 1:] - foot[:, :-1]) ** 2).sum(-1)                                      # (B, N-1, 4)
    return _frame_mean(d2 * planted.repeat(1, 1, 2), _valid_steps(valid, 1))


# ----------------------------------------------------------------------------------- loop
class EMA:
    """Exponential moving average of the weights, decay min(decay, (1 + s) / (10 + s))."""

    def __init__(self, net: torch.nn.Module, decay: float):
        self.decay = decay
        self.net = copy.deepcopy(net).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, net: torch.nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for e, p in zip(self.net.parameters(), net.parameters()):
            e.lerp_(p.detach(), 1.0 - d)
        for e, b in zip(self.net.buffers(), net.buffers()):
            e.copy_(b)


class StepBatchSampler(torch.utils.data.Sampler):
    """Batches as a function of the step: epoch-wise permutations seeded by (seed, epoch)."""

    def __init__(self, n: int, batch_size: int, seed: int, start_step: int, steps: int):
        self.n, self.b, self.seed, self.start, self.steps = n, batch_size, seed, start_step, steps
        self._perms: dict[int, list[int]] = {}

    def _perm(self, e: int) -> list[int]:
        if e not in self._perms:
            self._perms = {e: torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 7919 + e)).tolist()}
        return self._perms[e]

    def batch(self, step: int) -> list[int]:
        q0 = step * self.b
        return [self._perm(q // self.n)[q % self.n] for q in range(q0, q0 + self.b)]

    def __iter__(self):
        for s in range(self.start, self.steps):
            yield self.batch(s)

    def __len__(self) -> int:
        return max(0, self.steps - self.start)


class WeightedStepBatchSampler(StepBatchSampler):
    """Batches drawn with replacement by window weight, from a generator seeded by (seed, step):
    a resumed run draws the same batches as an uninterrupted one."""

    def __init__(self, weights, batch_size: int, seed: int, start_step: int, steps: int):
        w = torch.as_tensor(weights, dtype=torch.float64)
        if w.ndim != 1 or not len(w) or not torch.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError("window weights must be finite, non-negative and not all zero")
        super().__init__(len(w), batch_size, seed, start_step, steps)
        self.weights = w / w.sum()

    def batch(self, step: int) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + step)
        return torch.multinomial(self.weights, self.b, replacement=True, generator=g).tolist()


def source_weights(sources: Sequence[str], balance: float) -> tuple[np.ndarray, dict[str, float]]:
    """Per-window weights n_s^-balance (n_s: the windows of the window's source) and each
    source's resulting share of the draws."""
    names, inverse, counts = np.unique(np.asarray(sources, dtype=object).astype(str), return_inverse=True,
                                       return_counts=True)
    w = counts.astype(np.float64)[inverse] ** -float(balance)
    shares = {str(n): float(w[inverse == k].sum() / w.sum()) for k, n in enumerate(names)}
    return w, shares


def batch_sampler(dataset, tcfg: TrainConfig, start_step: int) -> StepBatchSampler:
    """The run's batches: epoch-wise permutations, or weighted draws: source-balanced
    (``balance_sources``, which needs a dataset that names each window's source,
    ``window_sources()``) and shortcut rooms drawn ``shortcut_boost`` times as often (a dataset
    that names each window's room kind, ``window_room_kinds()``)."""
    if tcfg.balance_sources <= 0 and tcfg.shortcut_boost == 1.0:
        return StepBatchSampler(len(dataset), tcfg.batch_size, tcfg.seed, start_step, tcfg.steps)
    w = np.ones(len(dataset))
    if tcfg.balance_sources > 0:
        if not hasattr(dataset, "window_sources"):
            raise ValueError("balance_sources needs a dataset that names each window's source (window_sources())")
        w, shares = source_weights(dataset.window_sources(), tcfg.balance_sources)
        log.info("source balance %.2f: %s", tcfg.balance_sources,
                 ", ".join(f"{k} {100 * v:.1f}% of draws" for k, v in shares.items()))
    if tcfg.shortcut_boost != 1.0:
        if not hasattr(dataset, "window_room_kinds"):
            raise ValueError("shortcut_boost needs a dataset that names each window's room kind (window_room_kinds())")
        short = np.asarray([k == "shortcut" for k in dataset.window_room_kinds()])
        if not short.any():
            raise ValueError("shortcut_boost: no training window has a shortcut room")
        w = w * np.where(short, tcfg.shortcut_boost, 1.0)
        log.info("shortcut rooms: %d windows, %.1f%% of draws", int(short.sum()), 100 * w[short].sum() / w.sum())
    return WeightedStepBatchSampler(w, tcfg.batch_size, tcfg.seed, start_step, tcfg.steps)


def pick_device(device=None) -> torch.device:
    """The torch device: ``None``/``"auto"`` a GPU when present, else the CPU; a GPU asked for
    where torch sees none is a clear error, not one from deep inside the first ``.to()``."""
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(None, f"device {device!r} asked for, but torch sees no GPU here")
    return dev


def _lr_at(step: int, tcfg: TrainConfig) -> float:
    f = 1.0
    if tcfg.warmup_steps and step < tcfg.warmup_steps:
        f = (step + 1) / tcfg.warmup_steps
    if tcfg.anneal:
        f *= max(0.0, 1.0 - step / tcfg.steps)
    return tcfg.lr * f


def train(dataset: WindowDataset, model_config: ModelConfig | str | None, train_config: TrainConfig, out_dir,
          *, resume=None, init=None, device=None, progress: bool = True, stats: Stats | None = None,
          max_seconds: float | None = None, select=None, select_every: int = 0) -> dict:
    """Train (or resume) and write ``out_dir/{checkpoint.pt, model.safetensors, log.jsonl, config.json,
    stats.json}``. Returns a summary with the logged records. ``model_config=None`` with ``resume``
    takes the checkpoint's configuration; a differing one raises InputError naming the keys.
    ``init`` (a ``.pt`` or ``.safetensors``, e.g. the shipped checkpoint) starts a new run from its
    weights, configuration and statistics with a fresh optimizer: fine-tuning, or continuing a run
    whose optimizer state is gone.

    ``max_seconds``: a chunk. The run stops after the first step that ends past this wall time,
    saves ``checkpoint.pt`` there and exports the EMA weights, as at the end; ``resume`` then
    continues it exactly (same schedule, batches and noise as an uninterrupted run).

    ``select``: a callable scoring the EMA weights (a :class:`ModelBundle`) and returning a dict
    with ``"score"`` (lower is better), e.g. :class:`scenemi.model.select.HeldOutScore` on a
    held-out source. It runs every ``select_every`` steps and at the end; each score goes to the
    log, and the best weights so far to ``best.safetensors``. The best score and its step are kept
    in ``checkpoint.pt``, so a resumed run goes on comparing against them. Scoring draws from its
    own generators, so it leaves the training's batches and noise as they were.
    """
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dev = pick_device(device)
    tcfg = train_config
    step0 = 0
    ck = None
    if resume is not None and init is not None:
        raise ValueError("resume and init are exclusive: resume continues a run, init starts one from weights")
    init_ck = None
    history: list[dict] = []            # the stages before this run (see training_history)
    best: dict = {}                     # the best held-out score so far: {"step", "score", ...}
    if init is not None:
        init_ck = load_checkpoint(init)
        history = training_history(init_ck)
        model_config = init_ck["model_config_obj"] if model_config is None else model_config
        # a fine-tune may move the grid (UPGRADABLE): the new layer starts at zero
        model_config, new_params = upgrade_config(init, init_ck["model_config_obj"], get_config(model_config))
        stats = init_ck["stats_obj"]
    if resume is not None:
        ck = load_checkpoint(resume)
        cfg = ck["model_config_obj"]
        if model_config is not None:
            compare_configs(resume, cfg, get_config(model_config))
        stats = ck["stats_obj"]
        step0 = int(ck["step"])
        history = prior_stages(ck)
        best = dict((ck.get("extra") or {}).get("best") or {})
        if ck.get("optimizer") is None:
            raise InputError(resume, "checkpoint has no optimizer state (an inference export?); it can not be resumed")
        had = (ck.get("extra") or {}).get("windows")
        if had is not None and int(had) != len(dataset):
            raise InputError(resume, f"the run trained on {int(had)} windows, this dataset has {len(dataset)}: resume it "
                                     "with the same data and dataset options (rooms, short clips)")
    else:
        if model_config is None:
            raise ValueError("model_config is required unless resuming")
        cfg = get_config(model_config)
        stats = stats or compute_stats(dataset)
    if getattr(dataset, "window", cfg.window) != cfg.window:
        raise InputError(None, f"dataset windows have {dataset.window} frames, the model {cfg.window}")
    if getattr(dataset, "grid_centre", "first") != cfg.grid_centre:
        raise InputError(None, f"the dataset centres its occupancy grids on {dataset.grid_centre!r}, the network "
                               f"on {cfg.grid_centre!r}: build the dataset with grid_centre={cfg.grid_centre!r}")

    torch.manual_seed(tcfg.seed)
    net = SceneMIDenoiser(cfg).to(dev)
    opt = torch.optim.AdamW(net.parameters(), lr=tcfg.lr, betas=tcfg.betas, weight_decay=tcfg.weight_decay)
    ema = EMA(net, tcfg.ema_decay)
    if init_ck is not None:
        load_state(init, net, init_ck["model"], new_params)
        load_state(init, ema.net, init_ck["ema"] or init_ck["model"], new_params)
    if ck is not None:
        load_state(resume, net, ck["model"])
        load_state(resume, ema.net, ck["ema"] or ck["model"])
        opt.load_state_dict(ck["optimizer"])
    ema.net.to(dev)
    schedule = CosineSchedule(cfg.diffusion_steps)

    use_amp = tcfg.amp and dev.type == "cuda"
    amp_dtype = torch.bfloat16 if (use_amp and torch.cuda.is_bf16_supported()) else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)
    autocast = torch.autocast(dev.type, dtype=amp_dtype, enabled=use_amp)

    sampler = batch_sampler(dataset, tcfg, step0)
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=sampler, collate_fn=collate,
                                         num_workers=tcfg.num_workers, pin_memory=dev.type == "cuda")
    write_json(out / "config.json", {"model": cfg.to_dict(), "train": tcfg.to_dict()})
    write_json(out / "stats.json", stats.to_dict())
    ckpt_path, log_path = out / "checkpoint.pt", out / "log.jsonl"

    def save(step):
        save_checkpoint(ckpt_path, model_config=cfg, stats=stats, model_state=net.state_dict(),
                        ema_state=ema.net.state_dict(), optimizer_state=opt.state_dict(), step=step,
                        train_config=tcfg.to_dict(),
                        extra={"history": history, "windows": len(dataset), "best": best})

    def score(step, logf):
        bundle = ModelBundle(ema.net, cfg, stats, tcfg.to_dict(), step)
        res = {k: float(v) for k, v in select(bundle).items()}
        rec = {"step": step, "select": res, "best": not best or res["score"] < best["score"]}
        if rec["best"]:
            best.clear()
            best.update({"step": step, **res})
            export_safetensors(out / "best.safetensors", bundle,
                               extra_meta={"history": json.dumps(history), "select": json.dumps(best)})
        logf.write(json.dumps(rec) + "\n")
        logf.flush()
        log.info("train: step %d held-out score %.4f (best %.4f at step %d)", step, res["score"],
                 best["score"], best["step"])

    t_start = time.perf_counter()
    last = step0
    records: list[dict] = []
    acc = {"loss": 0.0, "l_simple": 0.0, "l_joints": 0.0, "l_vel": 0.0, "l_foot": 0.0, "l_acc": 0.0, "l_pen": 0.0}
    n_acc, t_last = 0, time.perf_counter()
    bar = tqdm(total=tcfg.steps, initial=step0, disable=not progress, desc="train", unit="step", dynamic_ncols=True)
    net.train()
    with open(log_path, "a") as logf:
        for step, batch in enumerate(loader, start=step0):
            batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
            for gparam in opt.param_groups:
                gparam["lr"] = _lr_at(step, tcfg)
            g = torch.Generator().manual_seed(tcfg.seed * 1_000_003 + step)
            losses = training_losses(net, schedule, batch, stats, tcfg, g, autocast)
            opt.zero_grad(set_to_none=True)
            scaler.scale(losses["loss"]).backward()
            scaler.unscale_(opt)
            gnorm = torch.nn.utils.clip_grad_norm_(net.parameters(), tcfg.grad_clip if tcfg.grad_clip > 0 else float("inf"))
            scaler.step(opt)
            scaler.update()
            ema.update(net, step)
            for k in acc:
                acc[k] += float(losses[k].detach())
            n_acc += 1
            bar.update(1)
            done = step + 1
            if done % tcfg.log_every == 0 or done == tcfg.steps:
                now = time.perf_counter()
                rec = {"step": done, **{k: v / n_acc for k, v in acc.items()}, "grad_norm": float(gnorm),
                       "lr": opt.param_groups[0]["lr"], "s_per_step": (now - t_last) / n_acc}
                logf.write(json.dumps(rec) + "\n")
                logf.flush()
                records.append(rec)
                bar.set_postfix(loss=f"{rec['loss']:.4f}")
                acc = dict.fromkeys(acc, 0.0)
                n_acc, t_last = 0, now
            last = done
            if select is not None and select_every > 0 and done % select_every == 0 and done != tcfg.steps:
                score(done, logf)
            if done % tcfg.save_every == 0 and done != tcfg.steps:
                save(done)
            if max_seconds is not None and time.perf_counter() - t_start > max_seconds and done < tcfg.steps:
                log.info("train: stopping the chunk at step %d of %d after %.0f s; resume from %s",
                         done, tcfg.steps, time.perf_counter() - t_start, ckpt_path)
                break
    bar.close()
    end = last                          # tcfg.steps, or where the chunk stopped
    if select is not None and end == tcfg.steps and end > step0:     # this call reached the end
        with open(log_path, "a") as logf:
            score(end, logf)
    save(end)
    net.eval()
    bundle = ModelBundle(ema.net, cfg, stats, tcfg.to_dict(), end)
    export_safetensors(out / "model.safetensors", bundle, extra_meta={"history": json.dumps(history)})
    return {"steps": end, "total_steps": tcfg.steps, "start_step": step0, "device": str(dev), "checkpoint": str(ckpt_path),
            "weights": str(out / "model.safetensors"), "log": str(log_path), "records": records,
            "bundle": bundle, "best": dict(best)}
