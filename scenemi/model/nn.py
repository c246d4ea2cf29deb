"""The SceneMI denoiser: a ViT global-scene encoder, a BPS MLP and a 1D temporal U-Net with AdaGN.

Architecture (paper Sec. 3 and the official training code, after GMD / Diffuser):

* **Input per frame** (channels of the 1D U-Net): the imputed noisy motion x_t' (201), the
  embedding of the keyframe-local BPS c_l' (64 x 3 -> ``bps_embed``, an MLP; zero at non-key
  frames) and the key mask m (1). N = 121 frames are zero-padded to ``pad_to`` = 128 frames (a
  multiple of 2^(levels-1)); the output is cropped back to N, so the padding never enters a loss.
* **Conditioning vector** (one per window): sinusoidal embedding of the diffusion step t + MLP,
  plus an MLP of the body-shape feature b (7), plus a projection of the global scene embedding
  c_g = ViT(occupancy) (multiplied by ``scene_keep``: 0 drops the scene, for classifier-free
  guidance). The paper concatenates b and c_g to the motion as extra tokens along time; a
  convolutional U-Net has no tokens, so, as the official code does, we inject them through the
  same path as the diffusion step: every residual block's GroupNorm is modulated by
  ``x * (1 + scale) + shift`` (AdaGN) with (scale, shift) a linear map of this vector.
* **U-Net**: per level two residual temporal blocks (Conv1d k=5 -> GroupNorm(8) -> AdaGN -> Mish,
  Conv1d k=5 -> GroupNorm -> Mish, the second conv zero-initialised so each block starts as the
  identity, a 1x1 residual conv when the width changes), stride-2 conv down-sampling, transposed
  conv up-sampling, skip connections at every resolution, two middle blocks, and a final
  Conv1d block + zero-initialised 1x1 conv to the 201 output channels (the network predicts x0).
  (Diffuser's TemporalUnet leaves its full-resolution skip unused; ours uses it.)
* **ViT** over the occupancy grid: the 24 height slices are the channels of a 48 x 48 image,
  12 x 12 patches (16 tokens) + a class token, pre-norm transformer encoder, class token ->
  LayerNorm -> Linear to ``vit_out``.

Configurations live in :data:`CONFIGS` (``paper``, ``cpu``, ``tiny``); :func:`parameter_counts`
counts parameters without allocating them (meta device).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from scenemi.core.body import NUM_ANCHORS
from scenemi.core.features import FEATURE_DIM, SHAPE_DIM
from scenemi.model.scene_features import GRID_CENTRES, GRID_HALF_EXTENT, GRID_SHAPE


KEY_PRIORS = ("none", "lerp")


@dataclass(frozen=True)
class ModelConfig:
    """Everything that fixes a trained SceneMI network (and is stored in its checkpoint)."""

    name: str = "custom"
    # motion window
    window: int = 121                   # N frames per window (paper)
    pad_to: int = 128                   # U-Net length (official: 121 padded to 128)
    fps: float = 30.0
    # diffusion
    diffusion_steps: int = 1000         # T
    schedule: str = "cosine"
    t_star: int = 20                    # T*: keys imputed while t >= T* (0-indexed), free below
    noise_aware: bool = True            # trained with noisy keys (l deg / l cm, l ~ U(0, 1))
    pin_ends: bool = True               # first/last frame keys imputed at every step (official code)
    # "lerp": the network also sees the linear interpolation of the key frames and predicts x0 as
    # that interpolation plus a residual (a fresh network is exactly key interpolation); "none":
    # x0 from scratch, as the paper
    key_prior: str = "none"
    # where the global occupancy grid c_g is centred: "first" on the window's reference pelvis (the
    # paper's layout; a 4 s walk leaves its +-2.4 m), "keys" on the bounding box of the keys' pelvis
    # (scene_features.grid_centre_xy), its offset added to the scene embedding by a linear layer
    grid_centre: str = "first"
    # 1D U-Net
    base_width: int = 64
    dim_mults: tuple = (1, 2, 4)
    kernel_size: int = 5
    groups: int = 8
    embed_dim: int = 128                # conditioning vector (time + shape + scene)
    # BPS MLP (per frame 64*3 -> bps_embed)
    bps_hidden: tuple = (128,)
    bps_embed: int = 32
    # ViT global scene encoder
    vit_dim: int = 128
    vit_depth: int = 2
    vit_heads: int = 4
    vit_mlp: int = 256
    vit_out: int = 128
    vit_patch: int = 12
    vit_dropout: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "dim_mults", tuple(self.dim_mults))
        object.__setattr__(self, "bps_hidden", tuple(self.bps_hidden))
        levels = len(self.dim_mults)
        if self.window > self.pad_to or self.pad_to % (2 ** (levels - 1)):
            raise ValueError(f"pad_to={self.pad_to} must be >= window={self.window} and a multiple of "
                             f"2^(levels-1)={2 ** (levels - 1)}")
        for m in self.dim_mults:
            if int(self.base_width * m) % self.groups:
                raise ValueError(f"U-Net width {self.base_width}*{m} is not divisible by groups={self.groups}")
        if self.vit_dim % self.vit_heads:
            raise ValueError(f"vit_dim={self.vit_dim} not divisible by vit_heads={self.vit_heads}")
        if GRID_SHAPE[1] % self.vit_patch or GRID_SHAPE[2] % self.vit_patch:
            raise ValueError(f"vit_patch={self.vit_patch} must divide the grid {GRID_SHAPE[1:]}")
        if not 0 <= self.t_star < self.diffusion_steps:
            raise ValueError(f"t_star={self.t_star} must be in [0, {self.diffusion_steps})")
        if self.key_prior not in KEY_PRIORS:
            raise ValueError(f"key_prior must be one of {KEY_PRIORS}, got {self.key_prior!r}")
        if self.grid_centre not in GRID_CENTRES:
            raise ValueError(f"grid_centre must be one of {GRID_CENTRES}, got {self.grid_centre!r}")
        if self.schedule != "cosine":
            raise ValueError(f"only the cosine schedule is implemented, got {self.schedule!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        d["bps_hidden"] = list(self.bps_hidden)
        return d

    @classmethod
    def fields(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        return cls(**d)

    def replace(self, **kw) -> "ModelConfig":
        return dataclasses.replace(self, **kw)


CONFIGS: dict[str, ModelConfig] = {
    # The official SceneMI network: GMD's motion U-Net (motion_unet_adagn_xl: latent 512, channel
    # multipliers 2-2-2-2, AdaGN, zero init), the BPS MLP 192 -> 1024 -> 256 -> 32 -> 32, and the
    # ViT of TRUMANS (dim 1024, depth 6, 16 heads, mlp 2048, dropout 0.1) with a 512-D output.
    "paper": ModelConfig(
        name="paper", base_width=512, dim_mults=(2, 2, 2, 2), embed_dim=512,
        bps_hidden=(1024, 256, 32), bps_embed=32,
        vit_dim=1024, vit_depth=6, vit_heads=16, vit_mlp=2048, vit_out=512, vit_dropout=0.1,
    ),
    # What trains on a 2-core CPU: base width 64, multipliers 1-2-4, a small ViT.
    # It predicts a residual over key interpolation (``key_prior="lerp"``, after the
    # Delta-interpolator of Oreshkin et al. 2022): a short CPU schedule then starts from a usable
    # in-betweener instead of from noise.
    "cpu": ModelConfig(
        name="cpu", key_prior="lerp", base_width=64, dim_mults=(1, 2, 4), embed_dim=128,
        bps_hidden=(128,), bps_embed=32,
        vit_dim=128, vit_depth=2, vit_heads=4, vit_mlp=256, vit_out=128, vit_dropout=0.0,
    ),
    # For tests: seconds to overfit a clip.
    "tiny": ModelConfig(
        name="tiny", key_prior="lerp", base_width=16, dim_mults=(1, 2), embed_dim=64,
        bps_hidden=(64,), bps_embed=16,
        vit_dim=32, vit_depth=1, vit_heads=2, vit_mlp=64, vit_out=32, vit_dropout=0.0,
    ),
}


def get_config(name_or_cfg) -> ModelConfig:
    if isinstance(name_or_cfg, ModelConfig):
        return name_or_cfg
    if name_or_cfg not in CONFIGS:
        raise ValueError(f"unknown model configuration {name_or_cfg!r}; known: {sorted(CONFIGS)}")
    return CONFIGS[name_or_cfg]


# ----------------------------------------------------------------------------------- blocks
def key_interpolation(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Linear interpolation along time of the key frames of ``x`` (B, N, D) under ``mask`` (B, N):
    each frame between keys i < j is ``x_i + (n - i) / (j - i) (x_j - x_i)``; frames before the
    first key (after the last) hold it; a window without keys gives zeros."""
    B, N, D = x.shape
    m = mask.bool()
    ar = torch.arange(N, device=x.device).expand(B, N)
    prev = torch.where(m, ar, torch.full_like(ar, -1)).cummax(1).values
    nxt = torch.where(m, ar, torch.full_like(ar, N)).flip(1).cummin(1).values.flip(1)
    prev = torch.where(prev < 0, nxt, prev)          # before the first key: the first key
    nxt = torch.where(nxt >= N, prev, nxt)           # after the last key: the last key
    any_key = m.any(1, keepdim=True)
    prev = torch.where(any_key, prev, 0)
    nxt = torch.where(any_key, nxt, 0)
    span = (nxt - prev).clamp(min=1)
    w = ((ar - prev).clamp(min=0) / span).to(x.dtype)
    w = torch.where(nxt == prev, torch.zeros_like(w), w)
    xp = torch.gather(x, 1, prev[..., None].expand(B, N, D))
    xn = torch.gather(x, 1, nxt[..., None].expand(B, N, D))
    return (xp + w[..., None] * (xn - xp)) * any_key[..., None].to(x.dtype)


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """(B,) integer steps -> (B, dim) [sin, cos] features (Transformer / DDPM positional encoding)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.sin(args), torch.cos(args)], -1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class MLP(nn.Module):
    """Linear -> Mish -> ... -> Linear."""

    def __init__(self, d_in: int, hidden: tuple, d_out: int):
        super().__init__()
        dims = [d_in, *hidden, d_out]
        layers: list[nn.Module] = []
        for i in range(len(dims) - 1):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < len(dims) - 2:
                layers.append(nn.Mish())
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class ResidualTemporalBlock(nn.Module):
    """GMD's residual block: conv -> GN -> AdaGN(cond) -> Mish, conv(zero init) -> GN -> Mish, + residual."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int = 5, groups: int = 8):
        super().__init__()
        pad = kernel // 2
        self.conv1 = nn.Conv1d(c_in, c_out, kernel, padding=pad)
        self.norm1 = nn.GroupNorm(groups, c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel, padding=pad)
        self.norm2 = nn.GroupNorm(groups, c_out)
        self.ada = nn.Linear(cond_dim, 2 * c_out)
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        # zero init: the conditioning starts as the identity (scale = shift = 0) and the block as
        # its residual path (GMD "zero")
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)
        nn.init.zeros_(self.conv2.weight)
        nn.init.zeros_(self.conv2.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.ada(F.mish(cond)).unsqueeze(-1).chunk(2, dim=1)
        h = self.norm1(self.conv1(x))
        h = F.mish(h * (1 + scale) + shift)                       # AdaGN
        h = F.mish(self.norm2(self.conv2(h)))
        return h + self.residual(x)


class TemporalUNet(nn.Module):
    """1D U-Net over (B, C_in, L) with AdaGN conditioning; L a multiple of 2^(levels-1)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, base: int, mults: tuple, kernel: int = 5,
                 groups: int = 8):
        super().__init__()
        widths = [int(base * m) for m in mults]
        self.levels = len(widths)
        blk = lambda a, b: ResidualTemporalBlock(a, b, cond_dim, kernel, groups)  # noqa: E731
        self.cond_mlp = nn.Sequential(nn.Linear(cond_dim, 4 * cond_dim), nn.Mish(), nn.Linear(4 * cond_dim, cond_dim))
        self.downs = nn.ModuleList()
        prev = c_in
        for i, w in enumerate(widths):
            down = nn.Conv1d(w, w, 3, stride=2, padding=1) if i < self.levels - 1 else nn.Identity()
            self.downs.append(nn.ModuleList([blk(prev, w), blk(w, w), down]))
            prev = w
        self.mid = nn.ModuleList([blk(prev, prev), blk(prev, prev)])
        self.ups = nn.ModuleList()
        for i in reversed(range(self.levels)):
            w = widths[i]
            up = nn.ConvTranspose1d(w, w, 4, stride=2, padding=1) if i > 0 else nn.Identity()
            self.ups.append(nn.ModuleList([blk(prev + w, w), blk(w, w), up]))
            prev = w
        self.final = nn.Sequential(
            nn.Conv1d(prev, prev, kernel, padding=kernel // 2), nn.GroupNorm(groups, prev), nn.Mish(),
            nn.Conv1d(prev, c_out, 1),
        )
        nn.init.zeros_(self.final[-1].weight)
        nn.init.zeros_(self.final[-1].bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = self.cond_mlp(cond)
        skips = []
        for b1, b2, down in self.downs:
            x = b2(b1(x, c), c)
            skips.append(x)
            x = down(x)
        for b in self.mid:
            x = b(x, c)
        for b1, b2, up in self.ups:
            x = torch.cat([x, skips.pop()], 1)
            x = b2(b1(x, c), c)
            x = up(x)
        return self.final(x)


class SceneViT(nn.Module):
    """ViT over the (B, 24, 48, 48) occupancy grid: height slices as channels, square patches."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        C, H, W = GRID_SHAPE
        p = cfg.vit_patch
        self.patch = p
        n_tokens = (H // p) * (W // p)
        patch_dim = C * p * p
        self.embed = nn.Sequential(nn.LayerNorm(patch_dim), nn.Linear(patch_dim, cfg.vit_dim), nn.LayerNorm(cfg.vit_dim))
        self.cls = nn.Parameter(torch.zeros(1, 1, cfg.vit_dim))
        self.pos = nn.Parameter(torch.randn(1, n_tokens + 1, cfg.vit_dim) * 0.02)
        self.drop = nn.Dropout(cfg.vit_dropout)
        layer = nn.TransformerEncoderLayer(cfg.vit_dim, cfg.vit_heads, cfg.vit_mlp, cfg.vit_dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.vit_depth, enable_nested_tensor=False)
        self.head = nn.Sequential(nn.LayerNorm(cfg.vit_dim), nn.Linear(cfg.vit_dim, cfg.vit_out))

    def forward(self, occ: torch.Tensor) -> torch.Tensor:
        B, C, H, W = occ.shape
        p = self.patch
        x = occ.reshape(B, C, H // p, p, W // p, p).permute(0, 2, 4, 3, 5, 1).reshape(B, (H // p) * (W // p), p * p * C)
        x = self.embed(x)
        x = torch.cat([self.cls.expand(B, -1, -1), x], 1) + self.pos
        x = self.encoder(self.drop(x))
        return self.head(x[:, 0])


class SceneMIDenoiser(nn.Module):
    """D_theta(x_t', t, m, c_l', b, c_g) -> x0_hat, all features normalised, (B, N, 201)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        E = cfg.embed_dim
        self.time_mlp = nn.Sequential(nn.Linear(E, E), nn.SiLU(), nn.Linear(E, E))
        self.shape_mlp = MLP(SHAPE_DIM, (E,), E)
        self.scene_encoder = SceneViT(cfg)
        self.scene_proj = nn.Linear(cfg.vit_out, E)
        if cfg.grid_centre == "keys":
            # zero init: a network fine-tuned from a "first" one starts as it was
            self.grid_pos = nn.Linear(2, cfg.vit_out)
            nn.init.zeros_(self.grid_pos.weight)
            nn.init.zeros_(self.grid_pos.bias)
        self.bps_mlp = MLP(NUM_ANCHORS * 3, cfg.bps_hidden, cfg.bps_embed)
        c_in = FEATURE_DIM * (2 if cfg.key_prior == "lerp" else 1) + cfg.bps_embed + 1
        self.unet = TemporalUNet(c_in, FEATURE_DIM, E, cfg.base_width, cfg.dim_mults, cfg.kernel_size, cfg.groups)

    def encode_scene(self, occupancy: torch.Tensor, grid_centre: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 24, 48, 48) -> (B, vit_out). Independent of the diffusion step: once per window.
        ``grid_centre`` (B, 2): where the grid is centred (canonical metres), which a
        ``grid_centre="keys"`` network needs (zeros: the reference pelvis)."""
        emb = self.scene_encoder(occupancy.float())
        if self.cfg.grid_centre == "keys":
            if grid_centre is None:
                raise ValueError("this network's grid is centred on its keys: encode_scene needs grid_centre (B, 2)")
            emb = emb + self.grid_pos(grid_centre.to(emb.dtype) / GRID_HALF_EXTENT)
        return emb

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, mask: torch.Tensor, bps: torch.Tensor,
                shape: torch.Tensor, scene_emb: torch.Tensor | None, scene_keep: torch.Tensor) -> torch.Tensor:
        """
        Args:
            x_t: (B, N, 201) imputed noisy motion x_t' (normalised).
            t: (B,) integer diffusion steps in [0, T).
            mask: (B, N) key mask m (bool or 0/1).
            bps: (B, N, 64, 3) keyframe-local BPS (already zero at non-key frames).
            shape: (B, 7) body-shape feature b.
            scene_emb: (B, vit_out) from :meth:`encode_scene`, or None (no scene at all).
            scene_keep: (B,) 1 keeps the global scene, 0 drops it (classifier-free guidance).
        """
        B, N, D = x_t.shape
        cfg = self.cfg
        if N > cfg.pad_to:
            raise ValueError(f"window of {N} frames is longer than the network's {cfg.pad_to}")
        m = mask.to(x_t.dtype)
        cond = self.time_mlp(sinusoidal_embedding(t, cfg.embed_dim)) + self.shape_mlp(shape.to(x_t.dtype))
        if scene_emb is not None:
            cond = cond + self.scene_proj(scene_emb.to(x_t.dtype)) * scene_keep.to(x_t.dtype)[:, None]
        local = self.bps_mlp(bps.reshape(B, N, -1).to(x_t.dtype)) * m[..., None]
        parts = [x_t, local, m[..., None]]
        prior = None
        if cfg.key_prior == "lerp":
            # the keys are in x_t' (imputed while t >= T*; nearly clean x_t below T*)
            prior = key_interpolation(x_t, m)
            parts.insert(1, prior)
        h = torch.cat(parts, -1).transpose(1, 2)                                # (B, C, N)
        h = F.pad(h, (0, cfg.pad_to - N))
        out = self.unet(h, cond)[:, :, :N].transpose(1, 2)
        return out if prior is None else prior + out


def build_model(cfg) -> SceneMIDenoiser:
    return SceneMIDenoiser(get_config(cfg))


def parameter_counts(cfg) -> dict[str, int]:
    """Parameter counts of a configuration, by part, computed on the meta device (no memory)."""
    with torch.device("meta"):
        m = build_model(cfg)
    count = lambda mod: sum(p.numel() for p in mod.parameters())  # noqa: E731
    parts = {
        "unet": count(m.unet),
        "scene_vit": count(m.scene_encoder) + count(m.scene_proj),
        "bps_mlp": count(m.bps_mlp),
        "embeddings": count(m.time_mlp) + count(m.shape_mlp),
    }
    parts["total"] = count(m)
    return parts
