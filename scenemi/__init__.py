"""SceneMI: scene-aware motion in-betweening, as a library that knows nothing of video.

Three parts: ``scenemi.core`` (the SMPL-22 skeleton and FK, ``rotations``, ``ik``, ``motion``
(Motion + .npz format), ``features`` (201-D feature, shape b, canonicalisation), ``retarget`` and
``io`` (mocap import/export), ``body`` (rigged body surface), ``scene``, ``metrics``, ``baselines``
(key interpolation, noisy keys));
``scenemi.model`` (``scene_features`` (occupancy grid, BPS), ``nn`` (ViT + AdaGN U-Net,
configurations), ``diffusion``, ``train``, ``sampler`` (``inbetween``), its post-processes
``seams`` and ``footlock``, ``checkpoint``, ``cli_model``); ``scenemi.data``
(``corpus``, ``rooms``, ``synthetic``, ``render``). The model API is re-exported here.
"""
__version__ = "0.1.0"

# The model API, loaded on first use so that ``import scenemi`` stays light.
_LAZY = {"inbetween": "model.sampler", "inbetween_many": "model.sampler", "load_model": "model.checkpoint"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'scenemi' has no attribute {name!r}")
