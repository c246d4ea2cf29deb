"""SceneMI: scene-aware motion in-betweening, as a library that knows nothing of video.

Modules: ``skeleton`` (SMPL-22 tree, FK), ``rotations``, ``ik``, ``motion`` (Motion + .npz
format), ``features`` (201-D feature, shape b, canonicalisation), ``retarget`` and ``io`` (mocap
import/export), ``body`` (rigged body surface), ``scene`` and ``metrics``.
"""
__version__ = "0.1.0"
