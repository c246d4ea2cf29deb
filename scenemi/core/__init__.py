"""The motion core: the SMPL-22 skeleton and FK, rotations, IK, the Motion format and its
feature, mocap import/export (``retarget``, ``io``), the rigged body surface, scenes, metrics and the key-interpolation baselines."""
