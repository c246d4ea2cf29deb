"""SceneMI: scene-aware motion in-betweening, as a library that knows nothing of video.

Modules: ``skeleton`` (SMPL-22 tree, FK), ``rotations``, ``ik``, ``motion`` (Motion + .npz
format), ``features`` (201-D feature, shape b, canonicalisation), ``retarget`` and ``io`` (mocap
import/export), ``body`` (rigged body surface), ``scene`` and ``metrics``; the model:
``scene_features`` (occupancy grid, BPS), ``nn`` (ViT + AdaGN U-Net, configurations),
``diffusion`` (cosine schedule, DDIM/DDPM sampler), ``train``, ``sampler`` (``inbetween``),
its post-processes ``seams`` (key-seam smoothing) and ``footlock`` (foot-contact clean-up),
``checkpoint`` and ``cli_model``.
"""
__version__ = "0.1.0"

# The model API, loaded on first use so that ``import scenemi`` stays light.
_LAZY = {"inbetween": "sampler", "inbetween_many": "sampler", "load_model": "checkpoint"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'scenemi' has no attribute {name!r}")
