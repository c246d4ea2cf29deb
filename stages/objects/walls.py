"""Walls as planes: the floor's far edge lifted to upright slabs.

The detect stage finds where the floor ends in the picture: up to two straight lines, the meeting
of the floor with one or two walls (``detect/objects.json`` -> ``floor.far_edge``, in the working
image's pixels, ``work_scale`` of the full image). Under a pinhole camera a line of the image on
the floor plane is a line on the floor, so each far-edge line is the foot of a wall:

1. **The foot.** The line's columns are cast onto the floor (z = 0) from the detect image's
   camera: one line spans the whole picture; two lines each span their side of the corner. Points
   beyond ``MAX_WALL_DIST_M``, or at the floor's reach (the detect stage grows the floor only so
   far beyond where the person stood, and stops there: that edge is the reach, not a wall), are
   left out, and the foot is clipped to ``PATH_MARGIN_M`` around the raw motion's path.
2. **The slab.** A box ``WALL_THICKNESS_M`` thick and ``WALL_HEIGHT_M`` high whose front face
   stands on the foot, facing the camera.
3. **The body says where it is not.** The raw motion's joints (``BODY_RADIUS_M`` around each) must
   stay in front of the face: a wall they reach through by at most ``MAX_PUSH_M`` moves back so far,
   one they reach further through is dropped (the person walked there, so no wall stands there).

The wall's score is the share of the picture's columns its line explains. A turning or static
camera sees no more than this; the wall's height is not measured (a typical room's).
"""
from __future__ import annotations

import math

import numpy as np

from .shapes import Shape, box_shape
from .silhouette import Camera

WALL_HEIGHT_M = 2.5          # not measured: a room's, and above a standing body's head
WALL_THICKNESS_M = 0.1
MAX_WALL_DIST_M = 12.0       # farther feet are too uncertain (grazing rays)
REACH_FRACTION = 0.97        # edge points at this share of the floor's reach or beyond are the reach
PATH_MARGIN_M = 3.0          # a wall is kept this far around the raw motion's path
MIN_LENGTH_M = 0.5
BODY_RADIUS_M = 0.15         # a joint's flesh
MAX_PUSH_M = 0.5
SAMPLES = 64                 # columns cast per line


def _line_spans(lines: list[dict], width_work: float) -> list[tuple[float, float]]:
    """Column span (working pixels) of each line: the whole width for one, each side of the
    corner for two."""
    if len(lines) == 1:
        return [(0.0, width_work - 1.0)]
    (a1, b1), (a2, b2) = [(ln["slope"], ln["intercept"]) for ln in lines]
    xc = (b2 - b1) / (a1 - a2) if abs(a1 - a2) > 1e-9 else width_work / 2
    xc = float(np.clip(xc, 0.0, width_work - 1.0))
    left = 0 if lines[0]["x_min"] < lines[1]["x_min"] else 1
    spans = [None, None]
    spans[left], spans[1 - left] = (0.0, xc), (xc, width_work - 1.0)
    return spans


def wall_feet(far_edge: dict, cam: Camera, reach_m: float | None, path_xy: np.ndarray | None = None) -> list[dict]:
    """The walls' feet on the floor: per far-edge line ``{"p0", "p1"}`` (world xy of its ends),
    ``"normal"`` (unit xy, towards the camera), ``"columns"``, or ``"dropped"`` with the reason."""
    lines = list(far_edge.get("lines") or [])
    s = far_edge.get("work_scale")
    if not lines or not s:
        return []
    s = float(s)
    out = []
    for ln, (x0, x1) in zip(lines, _line_spans(lines, cam.width * s)):
        rec = {"columns": int(ln["columns"]), "score": round(min(1.0, ln["columns"] / (cam.width * s)), 4)}
        xs = np.linspace(x0, x1, SAMPLES)
        ys = ln["slope"] * xs + ln["intercept"]
        uv = np.stack([xs, ys], 1) / s
        inside = (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
        P, ok = cam.on_plane(uv, 0.0, max_depth=1e6)
        ok &= inside
        dist = np.linalg.norm(P[:, :2] - cam.centre[:2], axis=1)
        at_reach = ok & (dist >= REACH_FRACTION * float(reach_m)) if reach_m else np.zeros_like(ok)
        near = ok & ~at_reach & (dist <= MAX_WALL_DIST_M)
        if path_xy is not None and len(path_xy):
            lo, hi = path_xy.min(0) - PATH_MARGIN_M, path_xy.max(0) + PATH_MARGIN_M
            near &= np.all((P[:, :2] >= lo) & (P[:, :2] <= hi), axis=1)
        if near.sum() < 2:
            why = ("no column of it meets the floor in front of the camera" if not ok.any() else
                   "it is the floor's reach, not a wall" if at_reach.sum() > ok.sum() / 2 else
                   f"its foot is farther than {MAX_WALL_DIST_M:g} m from the camera or {PATH_MARGIN_M:g} m from the path")
            out.append({**rec, "dropped": why})
            continue
        idx = np.nonzero(near)[0]
        p0, p1 = P[idx[0], :2], P[idx[-1], :2]
        d = p1 - p0
        L = float(np.linalg.norm(d))
        if L < MIN_LENGTH_M:
            out.append({**rec, "dropped": f"its foot is {L:.2f} m long"})
            continue
        n = np.array([-d[1], d[0]]) / L
        if np.dot(cam.centre[:2] - p0, n) < 0:
            n = -n
        out.append({**rec, "p0": p0, "p1": p1, "normal": n})
    return out


def clear_of_body(foot: dict, joints: np.ndarray | None) -> dict:
    """Move the wall back behind the body's joints (or drop it); sets ``"pushed_m"``."""
    foot = dict(foot)
    foot["pushed_m"] = 0.0
    if joints is None or "dropped" in foot or len(joints) == 0:
        return foot
    p0, p1, n = foot["p0"], foot["p1"], foot["normal"]
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    along = (joints[:, :2] - p0) @ d
    near = (along > -BODY_RADIUS_M) & (along < np.linalg.norm(p1 - p0) + BODY_RADIUS_M)
    if not near.any():
        return foot
    front = (joints[near, :2] - p0) @ n           # > 0: in front of the wall, on the camera's side
    need = float(BODY_RADIUS_M - front.min())
    if need <= 0:
        return foot
    if need > MAX_PUSH_M:
        foot["dropped"] = f"the raw body reaches {need:.2f} m through it (more than {MAX_PUSH_M} m): no wall there"
        return foot
    foot["p0"], foot["p1"], foot["pushed_m"] = p0 - n * need, p1 - n * need, round(need, 4)
    return foot


def walls_of_floor(floor: dict, cam: Camera, joints: np.ndarray | None = None) -> list[dict]:
    """Steps 1 and 3 for the detect stage's ``floor`` record: each far-edge line's foot, moved
    back behind (or given way to) the raw body's ``joints`` (N, 22, 3), world frame, valid frames."""
    feet = wall_feet(floor.get("far_edge") or {}, cam, floor.get("reach_m"),
                     None if joints is None else joints[:, 0, :2])
    return [clear_of_body(f, None if joints is None else joints.reshape(-1, 3)) for f in feet]


def wall_shape(foot: dict, shape_id: str) -> tuple[Shape, np.ndarray]:
    """The wall's box (object frame, front +y) and its params (yaw, x, y, log scale 0)."""
    p0, p1, n = foot["p0"], foot["p1"], foot["normal"]
    L = float(np.linalg.norm(p1 - p0))
    shape = box_shape(shape_id, (L, WALL_THICKNESS_M, WALL_HEIGHT_M), kind="wall", source="wall")
    # object +y (its front) turned onto n: yaw rotates (0, 1) to n
    yaw = math.atan2(-n[0], n[1])
    c = (p0 + p1) / 2 - n * WALL_THICKNESS_M / 2
    return shape, np.array([yaw, c[0], c[1], 0.0])
