"""Stage ``raw_motion``: the pose-estimation motion, moved from the camera into the world and put
on the 30 fps grid.

Inputs: ``hmr/motion_cam.npz`` (camera frame, one pose per extracted frame), ``camera/camera.json``
(``cam2world``: one 4x4 for a static camera or one per frame) and ``frames/video.json`` (the time
of every frame). Outputs: ``hmr/motion_raw.npz`` (world frame: z up, floor z = 0),
``hmr/motion_raw.bvh`` and ``hmr/raw_world.png`` (the two corrections below over time: the
torso's roll and the lower toe's height before and after, and the slide along the rays).

Frames of a source slower than 30 fps land on their nearest 30 fps tick; the ticks between them
are marked ``valid = False`` (their pose is a copy of the nearest observed one only so the arrays
stay finite): they are what in-betweening fills, never duplicated observations.

Lean (``lean_correction``, on by default): BlazePose places the body well in the image but poorly
in depth: on the eight rendered clips its up axis was turned 6-26 degrees about the camera's
horizontal axis (median over frames; one clip 3), always leaning it away from the camera, which
looked down on it. On the studio clip, whose camera looks slightly up, the dancer's centre stood
22 cm off the feet in that direction. Seen from the side that lean is a sideways roll (one foot
up to 8 cm under the other: a limp that every later stage inherits); from the front it is a body
tipped back. A turn about the camera's horizontal axis barely changes the image, so the image
cannot tell it; gravity can. A person who stands keeps the centre of the body over the feet:
in the truth of every clip the median offset is within 5 cm. :func:`correct_lean` finds the one
angle, about each frame's camera x axis through the pelvis, that brings the median offset of
the body's centre (the mean of its joints) from its feet (the mean of toes and ankles), along the
camera's horizontal depth, to zero over the frames where the person stands (pelvis at least
``LEAN_STANDING`` of the leg's length above the lower ankle), and turns the body by it; a
constant vertical shift keeps the feet's mean stance height. It is skipped when fewer than
``LEAN_MIN_FRAMES`` frames stand, when a turn hardly moves the balance (a body lying down), and
when no angle within ``LEAN_MAX_DEG`` does it. ``meta["lean"]`` records the angle, the balance
offset before and after, and as checks the torso's sideways roll and the feet's stance-height
gap before and after.

Feet on the floor (``feet_on_floor``, on by default): the image fixes the ray from the camera to
each joint, not the depth along it, and BlazePose's depth wanders: on the rendered furnished rooms
the raw body floated up to 22-31 cm above the floor in a tenth of the frames (the camera looks
down, so depth error is height error). :func:`put_feet_on_floor` slides the body, per frame,
along the camera ray through its supporting toe, which keeps that toe's image position, until the
toe stands ``STANCE_TOE_HEIGHT`` above the floor:

1. Support: the lower toe, slower than ``SUPPORT_SPEED`` horizontally, on a ray at least
   ``MIN_RAY_DROP`` downwards (a level ray cannot tell height from depth), needing a slide of at
   most ``MAX_SLIDE_HEIGHT`` in height (higher, it may stand on something).
2. The slide along the ray, lambda = (height wanted - toe height) / the ray's z, on those frames;
   a running median of ``SLIDE_MEDIAN`` frames, interpolated across the other frames (flat
   beyond the first and last), then a Gaussian of ``SLIDE_SIGMA`` frames.
3. Every joint moves by lambda times that frame's ray: rotations are unchanged.

``meta["feet_on_floor"]`` records the support fraction and the slide's median and largest size.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from pipeline.formats import read_video_json
from scenemi.errors import InputError
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import export_bvh
from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS, JOINT_INDEX

GRID_FPS = 30.0
#: Lean correction: the balance is measured on the frames where the person stands: the pelvis at least
#: this fraction of the leg's length above the lower ankle (sitting, the weight is on the seat) ...
LEAN_STANDING = 0.75
#: ... the angle is searched within +- this (degrees), on a grid of LEAN_STEP_DEG ...
LEAN_MAX_DEG = 25.0
LEAN_STEP_DEG = 0.25
#: ... and applied only where it moves the balance by at least this much (m per radian: a body
#: lying down has little height to turn) ...
LEAN_MIN_SENSITIVITY = 0.3
#: ... and brings the median balance offset within this (m) of zero ...
LEAN_TOLERANCE = 0.01
#: ... on at least this many standing frames
LEAN_MIN_FRAMES = 10
#: The feet's stance height is this quantile (%) of a toe's height
STANCE_QUANTILE = 10.0
#: Feet on the floor: a supporting toe joint stands this high above the floor (m; the rendered truth's
#: planted toes, on the shipped body's sole, are 3.4-3.5 cm up) ...
STANCE_TOE_HEIGHT = 0.034
#: ... it moves slower than this horizontally (m/s) ...
SUPPORT_SPEED = 1.0
#: ... its camera ray drops at least this much per metre (a level ray cannot tell height from depth) ...
MIN_RAY_DROP = 0.1
#: ... and it is at most this far (m) above or below where it should be (further, it may stand on something)
MAX_SLIDE_HEIGHT = 0.35
#: ... the slide is a running median over SLIDE_MEDIAN frames, then a Gaussian of SLIDE_SIGMA frames
SLIDE_MEDIAN = 5
SLIDE_SIGMA = 3.0


def load_cam2world(camera_json: str | Path, n_frames: int) -> np.ndarray:
    """(T, 4, 4) camera-to-world transforms from ``camera.json`` (static: one, repeated)."""
    try:
        cam = json.loads(Path(camera_json).read_text())
        M = np.asarray(cam["cam2world"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as e:
        raise InputError(camera_json, f"not a readable camera file ({e})") from None
    if M.shape == (4, 4):
        M = np.broadcast_to(M, (n_frames, 4, 4))
    if M.shape != (n_frames, 4, 4) or not np.isfinite(M).all():
        raise InputError(camera_json, f"cam2world must be one 4x4 or {n_frames} of them, got shape {M.shape}")
    R = M[:, :3, :3]
    if np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() > 1e-4:
        raise InputError(camera_json, "cam2world rotations are not orthonormal")
    return np.array(M)


def to_world(motion: Motion, cam2world: np.ndarray) -> Motion:
    """Apply per-frame rigid transforms (T,4,4) to a camera-frame motion."""
    R, t = cam2world[:, :3, :3], cam2world[:, :3, 3]
    L = motion.local_rotmats.copy()
    L[:, 0] = R @ L[:, 0]
    transl = np.einsum("tij,tj->ti", R, motion.transl) + t
    meta = {**motion.meta, "frame": "world", "up": "z"}
    return Motion(L, transl, motion.skeleton, motion.fps, motion.valid, meta)


def _turned(x: np.ndarray, axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(A, T, 3): the vectors ``x`` (T, 3) turned by each of ``angles`` (rad) about ``axes``
    (T, 3, unit): Rodrigues' formula, vectorised over the angles."""
    c, s = np.cos(angles)[:, None, None], np.sin(angles)[:, None, None]
    along = axes * (axes * x).sum(-1, keepdims=True)
    return x[None] * c + np.cross(axes, x)[None] * s + along[None] * (1.0 - c)


def torso_roll(joints: np.ndarray) -> np.ndarray:
    """(...,) degrees: the sideways lean of the torso (pelvis to neck) of ``joints`` (..., 22, 3)
    about the body's forward axis, the horizontal normal of right hip to left hip; positive
    towards the left."""
    joints = np.asarray(joints, np.float64)
    torso = joints[..., JOINT_INDEX["neck"], :] - joints[..., 0, :]
    lateral = joints[..., JOINT_INDEX["l_hip"], :] - joints[..., JOINT_INDEX["r_hip"], :]
    lateral[..., 2] = 0.0
    lateral /= np.linalg.norm(lateral, axis=-1, keepdims=True).clip(1e-9, None)
    return np.degrees(np.arctan2((torso * lateral).sum(-1), torso[..., 2]))


def stance_heights(motion: Motion, valid: np.ndarray) -> np.ndarray:
    """(2,) left and right toe's stance height: the ``STANCE_QUANTILE`` quantile of its height (m)."""
    return np.percentile(motion.joints[valid][:, list(FOOT_JOINTS), 2], STANCE_QUANTILE, axis=0)


def correct_lean(motion: Motion, cam2world: np.ndarray) -> tuple[Motion, dict]:
    """The world-frame ``motion`` turned about each frame's camera x axis (``cam2world`` (T, 4, 4))
    through its pelvis by the one angle that puts its centre over its feet, in the median standing
    frame, along the camera's horizontal depth (see the module doc), and a record of what was done
    (``applied`` False, with a ``reason``, when it was not)."""
    v = np.asarray(motion.valid, bool)
    axes = cam2world[:, :3, 0] / np.linalg.norm(cam2world[:, :3, 0], axis=1, keepdims=True)
    depth = np.cross([0.0, 0.0, 1.0], axes)                 # horizontal, across the camera's x axis
    depth /= np.linalg.norm(depth, axis=1, keepdims=True).clip(1e-9, None)
    J = motion.joints
    leg = np.linalg.norm(motion.skeleton.offsets[[JOINT_INDEX["l_knee"], JOINT_INDEX["l_ankle"]]], axis=1).sum()
    standing = v & (J[:, 0, 2] - J[:, list(ANKLE_JOINTS), 2].min(axis=1) > LEAN_STANDING * leg)
    rec: dict = {"applied": False, "angle_deg": 0.0, "standing_frames": int(standing.sum())}
    if standing.sum() < LEAN_MIN_FRAMES:
        return motion, {**rec, "reason": f"{int(standing.sum())} frames where the person stands, fewer than {LEAN_MIN_FRAMES}"}
    # the centre (the mean of the 22 joints) minus the feet (toes and ankles): one vector per frame,
    # and it turns with the body about the pelvis
    s = standing
    u = J[s].mean(axis=1) - J[s][:, list(FOOT_JOINTS) + list(ANKLE_JOINTS)].mean(axis=1)
    grid = np.radians(np.arange(-LEAN_MAX_DEG, LEAN_MAX_DEG + 1e-9, LEAN_STEP_DEG))
    offset = np.median((_turned(u, axes[s], grid) * depth[s][None]).sum(-1), axis=1)      # (A,)
    zero = int(np.argmin(np.abs(grid)))
    h = int(round(5.0 / LEAN_STEP_DEG))
    sensitivity = float((offset[zero + h] - offset[zero - h]) / (grid[zero + h] - grid[zero - h]))
    best = int(np.argmin(np.abs(offset)))
    gap0 = stance_heights(motion, v)
    rec.update(balance_offset_before_m=round(float(offset[zero]), 4), sensitivity_m_per_rad=round(sensitivity, 3),
               torso_roll_before_deg=round(float(np.median(torso_roll(J[s]))), 2),
               feet_gap_before_m=round(float(gap0[0] - gap0[1]), 4))
    if abs(sensitivity) < LEAN_MIN_SENSITIVITY:
        return motion, {**rec, "reason": f"a turn about the camera's axis hardly moves the balance "
                                         f"({sensitivity:.2f} m/rad): the body is not upright enough to tell"}
    if abs(offset[best]) > LEAN_TOLERANCE:
        return motion, {**rec, "reason": f"no turn within {LEAN_MAX_DEG:g} deg puts the body over its feet "
                                         f"(best {100 * abs(offset[best]):.1f} cm off)"}
    from scipy.spatial.transform import Rotation

    angle = float(grid[best])
    L = motion.local_rotmats.copy()
    L[:, 0] = Rotation.from_rotvec(axes * angle).as_matrix() @ L[:, 0]   # about the pelvis: it stays put
    turned = Motion(L, motion.transl, motion.skeleton, motion.fps, motion.valid)
    gap1 = stance_heights(turned, v)
    transl = np.array(motion.transl, np.float64, copy=True)
    transl[:, 2] += gap0.mean() - gap1.mean()                 # the feet's mean stance height kept
    rec.update(applied=True, angle_deg=round(float(np.degrees(angle)), 2),
               balance_offset_after_m=round(float(offset[best]), 4),
               torso_roll_after_deg=round(float(np.median(torso_roll(turned.joints[s]))), 2),
               feet_gap_after_m=round(float(gap1[0] - gap1[1]), 4), shift_z_m=round(float(gap0.mean() - gap1.mean()), 4))
    return Motion(L, transl, motion.skeleton, motion.fps, motion.valid, {**motion.meta, "lean": rec}), rec


def put_feet_on_floor(motion: Motion, cam2world: np.ndarray) -> tuple[Motion, dict]:
    """The world-frame ``motion`` slid along each frame's camera ray through its supporting toe
    until that toe stands on the floor (see the module doc), and a record of what was done."""
    from scipy.ndimage import gaussian_filter1d, median_filter

    v = np.asarray(motion.valid, bool)
    T = len(motion)
    toes = motion.joints[:, list(FOOT_JOINTS)]                              # (T, 2, 3)
    lower = np.argmin(toes[..., 2], axis=1)
    toe = toes[np.arange(T), lower]
    speed = (np.linalg.norm(np.gradient(toes[..., :2], axis=0), axis=-1) * motion.fps)[np.arange(T), lower] \
        if T >= 2 else np.zeros(T)
    ray = toe - cam2world[:, :3, 3]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True).clip(1e-9, None)
    dz = STANCE_TOE_HEIGHT - toe[:, 2]
    support = v & (speed < SUPPORT_SPEED) & (ray[:, 2] < -MIN_RAY_DROP) & (np.abs(dz) <= MAX_SLIDE_HEIGHT)   # 1.
    rec: dict = {"applied": False, "support_fraction": round(float(support[v].mean()), 4) if v.any() else 0.0}
    if support.sum() < 3:
        return motion, {**rec, "reason": f"{int(support.sum())} frames with a supporting toe on a downward ray"}
    t = np.arange(T)
    lam = dz[support] / ray[support, 2]                                                                     # 2.
    lam = np.interp(t, t[support], median_filter(lam, min(SLIDE_MEDIAN, len(lam)), mode="nearest"))
    lam = gaussian_filter1d(lam, SLIDE_SIGMA, mode="nearest")
    transl = np.asarray(motion.transl, np.float64) + lam[:, None] * ray                                      # 3.
    size = np.abs(lam[v])
    rec.update(applied=True, slide_median_m=round(float(np.median(size)), 4), slide_max_m=round(float(size.max()), 4),
               height_median_m=round(float(np.median(np.abs(lam * ray[:, 2])[v])), 4))
    return Motion(motion.local_rotmats, transl, motion.skeleton, motion.fps, motion.valid,
                  {**motion.meta, "feet_on_floor": rec}), rec


def plot(path, camera: Motion, leaned: Motion, world: Motion, fps: float, lean: dict, floor: dict) -> None:
    """``hmr/raw_world.png``: per frame, the torso's roll and the lower toe's height as placed by the
    camera (``camera``, in the world), after the lean correction (``leaned``) and on the floor
    (``world``), and the slide between the last two."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenemi.core.io.atomic import atomic_path

    t = np.arange(len(camera)) / fps
    v = np.asarray(camera.valid, bool)

    def roll(m):
        return np.where(v, torso_roll(m.joints), np.nan)

    def toe(m):
        return np.where(v, m.joints[:, list(FOOT_JOINTS), 2].min(axis=1), np.nan)

    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    axes[0].plot(t, roll(camera), color="0.6", lw=1, label="as placed by the camera")
    axes[0].plot(t, roll(leaned), color="tab:blue", lw=1.5, label="lean corrected")
    axes[0].axhline(0.0, color="k", lw=0.6)
    axes[0].set_ylabel("torso roll (deg)")
    axes[0].set_title("lean: " + (f"turned {lean['angle_deg']:+.1f} deg about the camera's horizontal axis"
                                  if lean.get("applied") else f"left as it is ({lean.get('reason', 'off')})"), fontsize=9)
    axes[1].plot(t, 100 * toe(leaned), color="0.6", lw=1, label="before")
    axes[1].plot(t, 100 * toe(world), color="tab:blue", lw=1.5, label="feet on the floor")
    axes[1].axhline(100 * STANCE_TOE_HEIGHT, color="tab:green", lw=0.8, ls="--", label="a planted toe")
    axes[1].axhline(0.0, color="k", lw=0.6)
    axes[1].set_ylabel("lower toe height (cm)")
    slide = np.where(v, np.linalg.norm(world.transl - leaned.transl, axis=1), np.nan)
    axes[2].plot(t, 100 * slide, color="tab:purple", lw=1.5)
    axes[2].set_ylabel("slide along the ray (cm)")
    axes[2].set_title("feet on the floor: " + (f"a supporting toe in {100 * floor['support_fraction']:.0f}% of the "
                                               f"frames, median slide {100 * floor['slide_median_m']:.1f} cm"
                                               if floor.get("applied") else f"left as it is ({floor.get('reason', 'off')})"),
                      fontsize=9)
    for ax in axes[:2]:
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def grid_ticks(frame_times, fps: float = GRID_FPS) -> np.ndarray:
    """The grid frame of each extracted frame: the ``fps`` grid starts at the first frame's time."""
    times = np.asarray(frame_times, dtype=np.float64)
    return np.rint((times - times[0]) * fps).astype(int)


def to_grid(motion: Motion, frame_times: np.ndarray, fps: float = GRID_FPS) -> Motion:
    """Put frames taken at ``frame_times`` (s) on the ``fps`` grid starting at the first frame."""
    if len(frame_times) != len(motion):
        raise InputError(None, f"{len(frame_times)} frame times for a motion of {len(motion)} frames")
    ticks = grid_ticks(frame_times, fps)
    if len(ticks) and np.all(np.diff(ticks) == 1) and ticks[0] == 0:
        return Motion(motion.local_rotmats, motion.transl, motion.skeleton, fps, motion.valid,
                      {**motion.meta, "fps": fps})
    if np.any(np.diff(ticks) < 1):
        raise InputError(None, "frame times are not increasing by at least one grid step; "
                               "a source faster than the grid should have been brought down by the frames stage")
    n = int(ticks[-1]) + 1
    # nearest observed frame for every tick, for finite arrays; observed ticks keep their validity
    nearest = np.clip(np.searchsorted(ticks, np.arange(n)), 0, len(ticks) - 1)
    prev = np.clip(nearest - 1, 0, len(ticks) - 1)
    closer_prev = np.abs(ticks[prev] - np.arange(n)) < np.abs(ticks[nearest] - np.arange(n))
    src = np.where(closer_prev, prev, nearest)
    valid = np.zeros(n, bool)
    valid[ticks] = motion.valid
    return Motion(motion.local_rotmats[src], motion.transl[src], motion.skeleton, fps, valid,
                  {**motion.meta, "fps": fps, "source_ticks": ticks.tolist()})


def run(motion_cam: str | Path, camera_json: str | Path, video_json: str | Path, out_npz: str | Path,
        out_bvh: str | Path, cfg: dict | None = None, log: logging.Logger | None = None,
        out_plot: str | Path | None = None) -> dict:
    log = log or logging.getLogger("stages.raw_motion")
    cfg = cfg or {}
    video = read_video_json(video_json)
    motion = load_motion(motion_cam)
    if motion.meta.get("frame") != "camera":
        raise InputError(motion_cam, f"expected a camera-frame motion, meta says frame={motion.meta.get('frame')!r}")
    cam2world = load_cam2world(camera_json, len(motion))
    world = placed = to_world(motion, cam2world)
    lean = floor = {}
    if cfg.get("lean_correction", True):
        world, lean = correct_lean(world, cam2world)
        world.meta["lean"] = lean
        if lean["applied"]:
            log.info("lean: turned the body %.1f deg about the camera's horizontal axis: its centre %.1f -> %.1f cm "
                     "off its feet, the torso's roll %.1f -> %.1f deg", lean["angle_deg"],
                     100 * lean["balance_offset_before_m"], 100 * lean["balance_offset_after_m"],
                     lean["torso_roll_before_deg"], lean["torso_roll_after_deg"])
        else:
            log.info("lean: left as it is (%s)", lean["reason"])
    leaned = world
    if cfg.get("feet_on_floor", True):
        world, floor = put_feet_on_floor(world, cam2world)
        world.meta["feet_on_floor"] = floor
        if floor["applied"]:
            log.info("feet on the floor: slid the body along the camera's rays by %.1f cm in the median frame (at most "
                     "%.1f cm), a supporting toe in %.0f%% of the frames", 100 * floor["slide_median_m"],
                     100 * floor["slide_max_m"], 100 * floor["support_fraction"])
        else:
            log.info("feet on the floor: left as it is (%s)", floor["reason"])
    if out_plot is not None:
        plot(out_plot, placed, leaned, world, motion.fps, lean, floor)
    world = to_grid(world, video["frame_times"])
    J = world.joints[world.valid]
    summary = {
        "frames": len(world), "valid_frames": int(world.valid.sum()), "fps": world.fps,
        "height_m": round(world.skeleton.height(), 3),
        "lowest_joint_z_median_m": round(float(np.median(J[..., 2].min(-1))), 3) if len(J) else None,
    }
    save_motion(out_npz, world, producer="stages.raw_motion", source=str(motion_cam), camera=str(camera_json))
    export_bvh(out_bvh, world)
    log.info("raw motion in the world: %s", summary)
    return summary
