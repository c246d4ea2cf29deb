"""Stage ``calibrate``: intrinsics, static-vs-moving camera, gravity and the floor, camera poses.

Two entry points (two workflow jobs):

:func:`run_intrinsics` -> ``camera/intrinsics.json``. The intrinsics, in this order:

1. ``config``: ``cfg["intrinsics"]`` ({fx, fy, cx, cy}, source-video pixels);
2. ``calibration_file``: ``cfg["calibration_file"]``, else a file found next to the source
   (:func:`find_calibration_file`: a PROX recording ``<root>/recordings/<rec>/Color/`` has
   ``<root>/calibration/Color.json``; a video file ``clip.mp4`` may have
   ``clip.calibration.json``). Formats: PROX ``{"camera_mtx": 3x3, "k": [...]}`` or ours
   ``{"K": 3x3, "dist": [...], "width": .., "height": ..}`` (width/height optional: the pixel
   grid K is given in, default the source size);
3. ``vanishing_points``: Manhattan-world self-calibration from line segments on a few frames
   (:func:`stages.geometry.estimate_focal_from_vps`), accepted only when plausible and
   consistent (see ``VP_*`` constants here and in :mod:`stages.geometry`);
4. ``fov_prior``: ``cfg["fov_prior_deg"]`` horizontal, principal point at the image centre.

Intrinsics given in source pixels are scaled to the extracted frames (``video.json`` width,
height vs source_width, source_height), pixel centres kept: ``c' = (c + 0.5) * s - 0.5``.

:func:`run` -> ``camera/camera.json``, ``camera/floor_fit.png``, ``camera/camera_motion.png``:
the camera-motion model that stands (``static``; ``sfm``: pycolmap structure from motion, person
masked out, intrinsics fixed, at the metric scale given by the person and checked against the
person's own speed; ``rotation``: the rotation from background tracks; see :mod:`.stage`), the
floor through the person's foot contacts made upright (:func:`.world.upright_floor`: the SfM
floor, the image's up from its lines (:func:`stages.geometry.image_up`) or the body's vertical
as reference), the world frame
from it (z up, floor z = 0, origin under the first camera, y = its forward on the floor), and
the world's checks (camera height, head above the toes).
"""
# One file a job (the workflow's rules call run_intrinsics and run, as before):
#   inputs.py      reading records, frames and masks
#   intrinsics.py  run_intrinsics and its chain
#   motion.py      static or moving, the camera's rotation from background tracks
#   sfm.py         structure from motion and its metric scale
#   world.py       landmarks, foot contacts, the body's vertical, the floor and an upright world
#   plots.py       the pictures
#   stage.py       run: the camera-motion model, the floor, camera.json
from .intrinsics import (PRODUCER, find_calibration_file, load_calibration, plot_vanishing_points,
                         read_intrinsics, run_intrinsics)
from .motion import STATIC_MAX_PX_CLIP, STATIC_MAX_PX_PER_FRAME, decide_static
from .plots import plot_floor
from .sfm import sfm_metric_scale, sfm_poses
from .stage import run
from .world import CONTACT_HEIGHTS, body_up_hint, foot_points, read_landmarks

__all__ = ["PRODUCER", "CONTACT_HEIGHTS", "STATIC_MAX_PX_CLIP", "STATIC_MAX_PX_PER_FRAME", "body_up_hint",
           "decide_static", "find_calibration_file", "foot_points", "load_calibration", "plot_floor",
           "plot_vanishing_points", "read_intrinsics", "read_landmarks", "run", "run_intrinsics",
           "sfm_metric_scale", "sfm_poses"]
