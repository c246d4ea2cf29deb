"""Stage ``objects``: a mesh per detected object, placed in the world (issue 14, item 3).

``run(detect_dir, depth_npz, camera_json, motion_npz, out_dir, cfg=None, log=None)`` writes
``objects/objects.json``, one ``objNN.ply`` per object and ``overlay.jpg``; see :mod:`.stage`.

One module per job:

- :mod:`.silhouette`: the camera (projection, rays, planes) and fast mesh silhouettes, IoU;
- :mod:`.shapes`: candidate meshes in the object frame, their volume samples, the body's free space;
- :mod:`.retrieval`: catalogue retrieval and alignment by silhouette (yaw, scale, floor position);
- :mod:`.extrude`: the mask lifted with depth to a solid on what is under it (no catalogue kind);
- :mod:`.external`: the pluggable image-to-3D command (``objects_external_command``);
- :mod:`.completion`: supports the motion implies (sitting, lying) where nothing was detected;
- :mod:`.stage`: ``run``: inputs, order, the three backends, completion, outputs.
"""
from .stage import DEFAULTS, PRODUCER, run

__all__ = ["run", "DEFAULTS", "PRODUCER"]
