"""Objects with no catalogue mesh (a box, a speaker, a screen, ``unknown``): the mask lifted to a
solid that stands on what is under it.

1. The mask (eroded by a couple of pixels: depth at an outline often belongs to what is behind)
   is lifted to world points: with the depth map where it has a value, else on the vertical plane
   of the object's front face: the plane through the mask's floor contact (its lowest pixels cast
   onto the support plane ``z = base_z``, a line fitted through them), or facing the camera
   through the contact when the contact is a point.
2. The footprint is the oriented box of the points on the support plane (``cv2.minAreaRect``
   for the orientation, the 0.5th-99.5th percentiles for the extents, robust to stray depths).
   Its axis across the line of sight is the width; the other is the depth. Where the camera sees
   the top face (it is above it, the points come from the depth map and those near the top
   spread in depth) the points show
   the whole depth; else a single view mostly does not see it: the depth is then at least what
   the points show and at least the width times ``depth_ratio``, bounded to ``[min_depth,
   max_depth]``, growing away from the camera from the visible near side.
3. The solid is that box, extruded from ``z = base_z`` to the points' top (99.5th percentile): a
   closed mesh, front (+y of the object frame) toward the camera.

Where the depth map has nothing for the mask and the camera is above the object, the front-plane
lift puts the top face's pixels too high (their rays meet the front plane above the real top): the
height is then taken where the rays of the mask's upper outline meet the *back* plane (the front
plane moved back by the footprint's depth), so the box's projection meets the mask's top. That
holds for box-like objects whose top is seen; a real depth map is better.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from .retrieval import contact_points
from .shapes import Shape, box_shape
from .silhouette import Camera

EXTRUDE = {
    "depth_ratio": 1.0,     # unseen depth: at least the width times this ...
    "min_depth": 0.05,      # ... bounded (m)
    "max_depth": 1.0,
    "min_height": 0.02,
    "max_points": 20000,    # mask pixels lifted at most (an even subsample)
    "erode_px": 2,
}


def _front_plane(cam: Camera, contact: np.ndarray):
    """(point, unit normal toward the camera) of the vertical plane through the contact points."""
    xy = contact[:, :2]
    c = xy.mean(0)
    to_cam = cam.centre[:2] - c
    to_cam = to_cam / max(np.linalg.norm(to_cam), 1e-9)
    if len(xy) >= 2:
        q = xy - c
        w, V = np.linalg.eigh(q.T @ q)
        if math.sqrt(max(w[-1], 0) / len(xy)) > 0.02:           # the contact is a line, not a point
            d = V[:, -1]
            n = np.array([-d[1], d[0]])
            if n @ to_cam < 0:
                n = -n
            # a line seen almost end-on would make a plane along the line of sight: face the camera
            if abs(n @ to_cam) > 0.3:
                return np.array([c[0], c[1], contact[:, 2].mean()]), np.array([n[0], n[1], 0.0])
    return np.array([c[0], c[1], contact[:, 2].mean()]), np.array([to_cam[0], to_cam[1], 0.0])


def lift_mask(cam: Camera, mask: np.ndarray, depth: np.ndarray | None = None, *, base_z: float = 0.0,
              blocked: np.ndarray | None = None, erode_px: int = EXTRUDE["erode_px"],
              max_points: int = EXTRUDE["max_points"], untrusted_contact: bool = True) -> dict:
    """World points of the mask's pixels (see the module doc, step 1).

    Returns ``{"points" (N, 3), "contact" (M, 3), "from_depth" (fraction lifted with depth),
    "method"}``. With no depth at all and the bottom hidden or cut by the border, the lowest
    visible pixels are the contact when ``untrusted_contact`` (method ``untrusted_contact+...``).
    Raises ValueError when the mask is empty, or neither depth nor a contact can place it."""
    m = np.asarray(mask) > 0
    if not m.any():
        raise ValueError("empty mask")
    if erode_px > 0:
        # across only: the top and bottom rows carry the far edge of a top face seen at a grazing
        # angle (2 px there can be 5 cm of depth) and the floor contact
        e = cv2.erode(m.astype(np.uint8), np.ones((1, 2 * erode_px + 1), np.uint8)).astype(bool)
        if e.sum() >= 0.3 * m.sum():
            m_in = e
        else:
            m_in = m                                      # too thin to erode
    else:
        m_in = m
    rows, cols = np.nonzero(m_in)
    if len(rows) > max_points:
        sel = np.linspace(0, len(rows) - 1, max_points).round().astype(int)
        rows, cols = rows[sel], cols[sel]
    uv = np.stack([cols, rows], 1).astype(float)
    contact, _ = contact_points(cam, m, blocked, base_z)
    d = None
    if depth is not None and depth.shape == m.shape:
        d = depth[rows, cols].astype(float)
        d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
    have = np.zeros(len(rows), bool) if d is None else np.isfinite(d)
    P = np.full((len(rows), 3), np.nan)
    if have.any():
        P[have] = cam.from_depth(uv[have], d[have])
    method = "depth"
    if not have.all() and len(contact) == 0 and not have.any() and untrusted_contact:
        # bottom hidden or cut by the border and no depth at all: the lowest visible pixels stand
        # in for the contact (an object cut by the image's bottom edge is nearer than that)
        contact, _ = contact_points(cam, m, None, base_z)
        method = "untrusted_contact+"
    if not have.all():
        if len(contact) == 0:
            if not have.any():
                raise ValueError("no depth and no floor contact (the mask's bottom is hidden or above "
                                 "the horizon)")
            # depth for some pixels: the rest at their median depth
            P[~have] = cam.from_depth(uv[~have], np.full((~have).sum(), np.nanmedian(d)))
            method = "depth+median"
        else:
            p0, n = _front_plane(cam, contact)
            r = cam.rays(uv[~have])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((p0 - cam.centre) @ n) / (r @ n)
            t = np.where(np.isfinite(t) & (t > 0), t, np.nan)
            P[~have] = cam.centre + r * t[:, None]
            method = (method if method.endswith("+") else "") + \
                ("front_plane" if not have.any() else "depth+front_plane")
    P = P[np.isfinite(P).all(1)]
    if len(P) < 3:
        raise ValueError("the mask lifts to fewer than 3 points")
    return {"points": P, "contact": contact, "from_depth": float(have.mean()), "method": method}


def _top_on_back_plane(cam: Camera, mask: np.ndarray, n: np.ndarray, offset: float) -> float | None:
    """Height (99th percentile) where the rays of the mask's top pixel in each column meet the
    vertical plane ``p . n = offset`` (``n`` horizontal, unit)."""
    m = np.asarray(mask) > 0
    cols = np.flatnonzero(m.any(0))
    if len(cols) == 0:
        return None
    top_rows = np.argmax(m[:, cols], axis=0)
    r = cam.rays(np.stack([cols, top_rows - 0.5], 1))                   # the pixel's upper edge
    nd = r[:, :2] @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offset - cam.centre[:2] @ n) / nd
    ok = np.isfinite(t) & (t > 0)
    if ok.sum() < 3:
        return None
    z = cam.centre[2] + r[ok, 2] * t[ok]
    return float(np.percentile(z, 99))


def extrude(cam: Camera, mask: np.ndarray, depth: np.ndarray | None = None, *, shape_id: str = "obj",
            kind: str = "other", base_z: float = 0.0, blocked: np.ndarray | None = None,
            depth_ratio: float = EXTRUDE["depth_ratio"], min_depth: float = EXTRUDE["min_depth"],
            max_depth: float = EXTRUDE["max_depth"]) -> tuple[Shape, np.ndarray, dict]:
    """The extruded solid of one mask (see the module doc).

    Returns (a box :class:`Shape` in the object frame, ``params`` (yaw, x, y, 0) placing it with
    its base on ``z = base_z``, info: width, depth, height, observed depth, lift method)."""
    lift = lift_mask(cam, mask, depth, base_z=base_z, blocked=blocked)
    P = lift["points"]
    xy = P[:, :2].astype(np.float32)
    (_, _), (_, _), ang = cv2.minAreaRect(xy)
    a = math.radians(ang)
    a1 = np.array([math.cos(a), math.sin(a)])
    a2 = np.array([-a1[1], a1[0]])
    centre0 = np.median(P[:, :2], 0)
    view = centre0 - cam.centre[:2]
    view = view / max(np.linalg.norm(view), 1e-9)
    # the width axis is the one across the line of sight; the depth axis points away from the camera
    u, n = (a1, a2) if abs(a1 @ view) <= abs(a2 @ view) else (a2, a1)
    if n @ view < 0:
        n = -n
    pu, pn = P[:, :2] @ u, P[:, :2] @ n
    u_lo, u_hi = np.percentile(pu, [0.5, 99.5])
    n_lo, n_hi = np.percentile(pn, [0.5, 99.5])
    width = max(float(u_hi - u_lo), 0.02)
    seen = float(n_hi - n_lo)
    top = float(np.percentile(P[:, 2], 99.5))
    height = max(top - base_z, EXTRUDE["min_height"])
    # the top face seen (camera above it, points near the top spread in depth): the far side
    # is seen too; else the depth is at least the width times depth_ratio
    band = pn[P[:, 2] >= top - max(0.02, 0.05 * height)]
    top_seen = bool(lift["from_depth"] > 0.5 and cam.centre[2] > top + 0.05 and len(band) >= 10
                    and float(np.ptp(np.percentile(band, [2, 98]))) > max(0.5 * seen, min_depth))
    guess = min(max(width * depth_ratio, min_depth), max_depth)
    dep = max(seen, min_depth) if top_seen else max(seen, guess)
    top_from = "points"
    if lift["from_depth"] == 0 and cam.centre[2] > top + 0.05:
        # no depth: every pixel sits on the front plane, so the top face seen from above is lifted
        # too high. The mask's upper outline is then the far top edge: meet its rays with the
        # back plane (the front plane moved back by the depth) for a solid that projects onto it
        tb = _top_on_back_plane(cam, mask, n, n_lo + dep)
        if tb is not None and base_z + EXTRUDE["min_height"] < tb < top:
            top, top_from = tb, "back_edge"
            height = top - base_z
    # object frame: x = u, front +y = toward the camera (-n); right-handed needs u x (-n) = +z
    front = -n
    if u[0] * front[1] - u[1] * front[0] < 0:
        u = -u
        u_lo, u_hi = -u_hi, -u_lo
    yaw = math.atan2(u[1], u[0])
    c = u * (u_lo + u_hi) / 2 + n * (n_lo + dep / 2)
    shape = box_shape(shape_id, (width, dep, height), kind=kind, source="extruded")
    info = {"width": round(width, 4), "depth": round(dep, 4), "height": round(height, 4),
            "seen_depth": round(seen, 4), "top_seen": top_seen, "top_from": top_from, "lift": lift["method"], "from_depth": round(lift["from_depth"], 3),
            "points": int(len(P)), "base_z": round(float(base_z), 4)}
    return shape, np.array([yaw, c[0], c[1], 0.0]), info
