"""SceneMI checkpoints: the network weights with their configuration and normalisation statistics.

Two file kinds, both loaded without executing code from the file:

* ``.pt`` (training checkpoints, resumable): ``torch.save`` of plain dicts, lists, numbers,
  strings and tensors, loaded with ``torch.load(weights_only=True)``::

      {"format": "scenemi-checkpoint", "format_version": 1, "scenemi_version": "...",
       "model_config": {...}, "train_config": {...}, "stats": {"mean": (201,), "std": (201,)},
       "model": state_dict, "ema": state_dict | None, "optimizer": state_dict | None, "step": int}

* ``.safetensors`` (inference weights, :func:`export_safetensors`): the EMA weights under
  ``model.*`` plus ``stats.mean`` / ``stats.std``; the configurations are JSON strings in the
  safetensors metadata.

A checkpoint whose configuration keys or parameter shapes do not match this code raises
:class:`~scenemi.errors.InputError` naming the file and the mismatching keys.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from scenemi import __version__
from scenemi.core.body import ASSET_DIR
from scenemi.model.diffusion import CosineSchedule
from scenemi.errors import InputError
from scenemi.core.features import FEATURE_DIM
from scenemi.core.io.atomic import atomic_path
from scenemi.model.nn import ModelConfig, SceneMIDenoiser

# the checkpoint shipped in the package (``scripts/ship_checkpoint.py``; see MANIFEST.json)
SHIPPED_CHECKPOINT = ASSET_DIR / "scenemi_cpu.safetensors"
ENV_CHECKPOINT = "SCENEMI_CHECKPOINT"

FORMAT = "scenemi-checkpoint"
FORMAT_VERSION = 1
STD_FLOOR = 1e-2


@dataclass
class Stats:
    """Per-dimension mean and std of the 201-D canonical features over a corpus (std floored)."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self):
        self.mean = np.asarray(self.mean, np.float32).reshape(-1)
        self.std = np.asarray(self.std, np.float32).reshape(-1)
        if self.mean.shape != (FEATURE_DIM,) or self.std.shape != (FEATURE_DIM,):
            raise ValueError(f"stats must be ({FEATURE_DIM},), got {self.mean.shape} and {self.std.shape}")
        if not (np.isfinite(self.mean).all() and np.isfinite(self.std).all()) or (self.std <= 0).any():
            raise ValueError("stats must be finite with a positive std")

    @classmethod
    def identity(cls) -> "Stats":
        return cls(np.zeros(FEATURE_DIM), np.ones(FEATURE_DIM))

    def tensors(self, device=None, dtype=torch.float32):
        return (torch.as_tensor(self.mean, dtype=dtype, device=device),
                torch.as_tensor(self.std, dtype=dtype, device=device))

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        m, s = self.tensors(x.device, x.dtype)
        return (x - m) / s

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        m, s = self.tensors(x.device, x.dtype)
        return x * s + m

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


@dataclass
class ModelBundle:
    """A network ready to sample: weights (EMA by default), config, statistics and schedule."""

    net: SceneMIDenoiser
    config: ModelConfig
    stats: Stats
    train_config: dict = field(default_factory=dict)
    step: int = 0
    source: str | None = None

    def __post_init__(self):
        self.schedule = CosineSchedule(self.config.diffusion_steps)

    @property
    def device(self) -> torch.device:
        return next(self.net.parameters()).device

    def to(self, device) -> "ModelBundle":
        self.net.to(device)
        return self

    @classmethod
    def untrained(cls, config: ModelConfig, stats: Stats | None = None, seed: int = 0) -> "ModelBundle":
        torch.manual_seed(seed)
        net = SceneMIDenoiser(config).eval()
        return cls(net, config, stats or Stats.identity())


#: configuration keys added after checkpoints were written, with the value those checkpoints meant
ADDED_KEYS = {ModelConfig: {"grid_centre": "first"}}


def _check_config(path, d, cls=ModelConfig) -> ModelConfig:
    if not isinstance(d, dict):
        raise InputError(path, "checkpoint has no model configuration")
    d = {**ADDED_KEYS.get(cls, {}), **d}
    known = set(cls.fields())
    unknown = sorted(set(d) - known)
    missing = sorted(known - set(d))
    if unknown or missing:
        raise InputError(path, "checkpoint configuration does not match this code (scenemi "
                               f"{__version__}): unknown keys {unknown}, missing keys {missing}")
    try:
        return cls.from_dict(d)
    except (TypeError, ValueError) as e:
        raise InputError(path, f"checkpoint configuration is invalid: {e}") from None


def compare_configs(path, stored: ModelConfig, requested: ModelConfig) -> None:
    """InputError listing the keys whose values differ (e.g. resuming with another configuration)."""
    a, b = stored.to_dict(), requested.to_dict()
    diff = {k: (a[k], b[k]) for k in a if k != "name" and a[k] != b[k]}
    if diff:
        items = ", ".join(f"{k}: checkpoint {v[0]!r} vs requested {v[1]!r}" for k, v in sorted(diff.items()))
        raise InputError(path, f"checkpoint configuration does not match the requested one: {items}")


#: configuration keys a run may change when it starts from another run's weights (``init``), and
#: the parameters the change adds (which start at zero, so the network starts as it was)
UPGRADABLE = {"grid_centre": ("grid_pos.",)}


def upgrade_config(path, stored: ModelConfig, requested: ModelConfig) -> tuple[ModelConfig, tuple[str, ...]]:
    """``(config, new parameter prefixes)`` for a run that starts from ``stored``'s weights with
    ``requested``'s configuration: they may differ only in :data:`UPGRADABLE` keys (InputError
    listing the others)."""
    a, b = stored.to_dict(), requested.to_dict()
    diff = {k for k in a if k != "name" and a[k] != b[k]}
    fixed = diff - set(UPGRADABLE)
    if fixed:
        compare_configs(path, stored.replace(**{k: b[k] for k in diff - fixed}), requested)
    new = tuple(p for k in sorted(diff) for p in UPGRADABLE[k])
    return (requested.replace(name=stored.name) if diff else stored), new


def load_state(path, net: torch.nn.Module, state: dict, new: tuple[str, ...] = ()) -> None:
    """Load a state dict strictly; mismatching names or shapes -> InputError naming them.
    Parameters whose names start with one of ``new`` may be missing (they keep their init)."""
    own = net.state_dict()
    if new:
        state = {**{k: v for k, v in own.items() if k.startswith(new) and k not in state}, **state}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = sorted(k for k in set(own) & set(state) if tuple(own[k].shape) != tuple(state[k].shape))
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing parameters {missing[:8]}{' ...' if len(missing) > 8 else ''}")
        if unexpected:
            parts.append(f"unexpected parameters {unexpected[:8]}{' ...' if len(unexpected) > 8 else ''}")
        if shapes:
            parts.append("shape mismatch " + ", ".join(
                f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in shapes[:8]))
        raise InputError(path, "weights do not match the configuration: " + "; ".join(parts))
    net.load_state_dict(state)


def save_checkpoint(path, *, model_config: ModelConfig, stats: Stats, model_state: dict, ema_state: dict | None = None,
                    optimizer_state: dict | None = None, step: int = 0, train_config: dict | None = None,
                    extra: dict | None = None) -> None:
    """Write a resumable ``.pt`` checkpoint atomically (plain containers and tensors only)."""
    obj = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "scenemi_version": __version__,
        "model_config": model_config.to_dict(), "train_config": dict(train_config or {}),
        "stats": {"mean": torch.as_tensor(stats.mean), "std": torch.as_tensor(stats.std)},
        "model": {k: v.detach().cpu() for k, v in model_state.items()},
        "ema": None if ema_state is None else {k: v.detach().cpu() for k, v in ema_state.items()},
        "optimizer": optimizer_state, "step": int(step), "extra": dict(extra or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def default_checkpoint() -> Path | None:
    """``$SCENEMI_CHECKPOINT`` when set, else the shipped checkpoint (None if neither exists)."""
    env = os.environ.get(ENV_CHECKPOINT)
    if env:
        return Path(env)
    return SHIPPED_CHECKPOINT if SHIPPED_CHECKPOINT.is_file() else None


def checkpoint_or_default(path=None):
    """``path``, else :func:`default_checkpoint`; InputError when there is neither."""
    path = path or default_checkpoint()
    if path is None:
        raise InputError(None, f"no SceneMI model: give a checkpoint (model= / --model) or set {ENV_CHECKPOINT}; "
                               f"this install has no shipped checkpoint; train one with `scenemi train`")
    return path


def export_safetensors(path, bundle_or_ckpt, dtype: torch.dtype | None = None, extra_meta: dict | None = None) -> None:
    """Write inference weights (``model.*`` + ``stats.*``) with the configs in the metadata;
    ``dtype`` (e.g. float16, half the size) applies to the floating-point weights only (they are
    loaded back into float32 parameters); ``extra_meta`` adds string metadata."""
    from safetensors.torch import save_file

    if isinstance(bundle_or_ckpt, ModelBundle):
        b = bundle_or_ckpt
        state, cfg, stats, tcfg, step = b.net.state_dict(), b.config, b.stats, b.train_config, b.step
    else:
        c = bundle_or_ckpt
        state = c["ema"] or c["model"]
        cfg, stats, tcfg, step = c["model_config_obj"], c["stats_obj"], c["train_config"], c["step"]
        extra_meta = {"history": json.dumps(prior_stages(c)), **(extra_meta or {})}
    cast = lambda v: v.to(dtype) if dtype is not None and v.is_floating_point() else v  # noqa: E731
    tensors = {f"model.{k}": cast(v.detach().cpu()).contiguous() for k, v in state.items()}
    tensors["stats.mean"] = torch.as_tensor(stats.mean)
    tensors["stats.std"] = torch.as_tensor(stats.std)
    meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "scenemi_version": __version__,
            "model_config": json.dumps(cfg.to_dict()), "train_config": json.dumps(tcfg), "step": str(int(step)),
            **{str(k): str(v) for k, v in (extra_meta or {}).items()}}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def prior_stages(ck: dict) -> list[dict]:
    """The stages before a checkpoint's own (``extra["history"]``; empty for a first run)."""
    return list((ck.get("extra") or {}).get("history") or [])


def training_history(ck: dict) -> list[dict]:
    """The training stages that made a checkpoint, oldest first: ``{"steps", "train_config"}`` each
    (``step`` counts the last stage only). A run started with ``init=`` carries its parent's stages
    in ``extra["history"]``, so a fine-tuned model's card lists every stage."""
    return prior_stages(ck) + [{"steps": int(ck.get("step", 0)), "train_config": dict(ck.get("train_config") or {})}]


def _read_pt(path: Path) -> dict:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # UnpicklingError (code in the file), zip errors, truncation ...
        raise InputError(path, f"not a loadable SceneMI checkpoint ({type(e).__name__}: "
                               f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise InputError(path, f"not a SceneMI checkpoint (no format={FORMAT!r} record)")
    if obj.get("format_version") != FORMAT_VERSION:
        raise InputError(path, f"checkpoint format version {obj.get('format_version')} is not the "
                               f"version {FORMAT_VERSION} this code reads")
    return obj


def _read_safetensors(path: Path) -> dict:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:
        raise InputError(path, f"not a readable safetensors file ({type(e).__name__}: {e})") from None
    if meta.get("format") != FORMAT:
        raise InputError(path, f"not a SceneMI weights file (metadata has no format={FORMAT!r})")
    if meta.get("format_version") != str(FORMAT_VERSION):
        raise InputError(path, f"weights format version {meta.get('format_version')} is not {FORMAT_VERSION}")
    try:
        mcfg = json.loads(meta["model_config"])
        tcfg = json.loads(meta.get("train_config", "{}"))
    except (KeyError, ValueError) as e:
        raise InputError(path, f"weights metadata has no readable model_config ({e})") from None
    if "stats.mean" not in tensors or "stats.std" not in tensors:
        raise InputError(path, "weights file has no normalisation statistics (stats.mean, stats.std)")
    model = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
    extra = {"history": []}
    for key in ("history", "select"):     # select: the held-out score that chose best.safetensors
        if key in meta:
            try:
                extra[key] = json.loads(meta[key])
            except ValueError:
                raise InputError(path, f"weights metadata {key!r} is not JSON") from None
    return {"format": FORMAT, "model_config": mcfg, "train_config": tcfg, "extra": extra,
            "stats": {"mean": tensors["stats.mean"], "std": tensors["stats.std"]},
            "model": model, "ema": None, "optimizer": None, "step": int(meta.get("step", 0))}


def load_checkpoint(path) -> dict:
    """Read and validate a checkpoint (``.pt`` or ``.safetensors``); adds ``model_config_obj`` and
    ``stats_obj``. Never executes code from the file."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, "checkpoint not found")
    obj = _read_safetensors(p) if p.suffix == ".safetensors" else _read_pt(p)
    obj["model_config_obj"] = _check_config(p, obj.get("model_config"))
    try:
        st = obj["stats"]
        obj["stats_obj"] = Stats(st["mean"].numpy(), st["std"].numpy())
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise InputError(p, f"checkpoint normalisation statistics are missing or invalid ({e})") from None
    if not isinstance(obj.get("model"), dict):
        raise InputError(p, "checkpoint has no model weights")
    return obj


def load_model(path, device=None, use_ema: bool = True) -> ModelBundle:
    """A :class:`ModelBundle` from a checkpoint (EMA weights when present and ``use_ema``)."""
    ck = load_checkpoint(path)
    cfg = ck["model_config_obj"]
    net = SceneMIDenoiser(cfg)
    state = ck["ema"] if (use_ema and ck.get("ema")) else ck["model"]
    load_state(path, net, state)
    net.eval()
    if device is not None:
        net.to(device)
    return ModelBundle(net, cfg, ck["stats_obj"], ck.get("train_config") or {}, int(ck.get("step", 0)),
                       os.fspath(path))
