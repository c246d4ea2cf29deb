"""Moving cameras: is a region standing on the floor, or a patch of the floor or of a wall?

A region of frame 0 is lifted as if it stood upright on its floor contact. A dark patch of a
textured floor, or the base of a wall that the floor's colour test stopped short of, passes that
test as well as a box does, and becomes a false object. A camera that moves tells them apart:

1. **Floor patch (plane + parallax).** Each pixel of the region has two positions in the world:
   on the floor (z = 0), and on the upright face through its column's floor contact
   (:func:`stages.depth.column_depth`). A later frame sees the two at different pixels (the
   parallax of the camera's translation). The frame-0 pixels are compared with frame k's at
   both positions (normalised cross-correlation, person pixels left out). A region whose
   pixels match under the floor's position and not under the upright one lies flat on the
   floor. A camera that only turns gives no parallax, and the test says "undecided".
   The frame used is the one with the most parallax up to ``MAX_PARALLAX_PX``.
2. **Wall (the surface goes on above).** The SfM cloud of the calibrate stage
   (``camera/sfm_points.npz``, world frame) is projected into frame 0. Most of the points inside
   the region lie on the ground-plane trace of points that stand in the same image columns
   above the region, well above its top. The region is then the foot of a taller vertical
   surface: a wall, not furniture. A sofa in front of a wall keeps its front face a sofa's
   depth away from the wall's points, and stays.

:func:`classify` returns a verdict per region, "floor", "wall", "standing" or "undecided", with
its measurements; the detect stage leaves the first two out and records why.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stages.geometry import project_points

#: Frames searched for parallax (offsets from frame 0). The one where the two hypotheses land
#: farthest apart (median over the region) within these bounds, with at least half the region
#: in view, is compared: more parallax makes the test more decisive, up to the point where the
#: view has changed too much for a pixel-wise comparison.
FRAME_OFFSETS = (5, 10, 15, 20, 30, 45, 60, 90, 120)
MIN_PARALLAX_PX = 6.0
MAX_PARALLAX_PX = 40.0
#: Floor verdict: the floor's NCC beats the upright one by this much, and is at least this high.
NCC_MARGIN = 0.15
NCC_MIN = 0.4
MIN_PIXELS = 200           # region pixels seen (in frame k, not the person) needed for a verdict
MAX_PIXELS = 6000          # region pixels sampled (a regular subsample of larger regions)
MIN_TEXTURE = 4.0          # grey-level std (0-255) below which NCC says nothing
#: Wall verdict: SfM points inside the region and above it (same columns, at least
#: ``WALL_ABOVE_M`` above the region's top).
SFM_MIN_POINTS = 8
WALL_ABOVE_M = 0.3
WALL_TRACE_M = 0.15        # a region point within this of the surface above (ground plane) is on it
WALL_FRACTION = 0.6        # ... and this fraction of the region's points on it makes a wall
WALL_BEHIND_M = 0.3        # points this far behind the region's upright depth are not its own


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 1e-9 else float("nan")


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    m = uv.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)


def floor_parallax(mask: np.ndarray, fdepth: np.ndarray, rays: np.ndarray, K: np.ndarray, cams: np.ndarray,
                   load_frame, load_person=None, offsets=FRAME_OFFSETS,
                   upright_depth: np.ndarray | None = None) -> dict:
    """Test 1 of the module doc for one region (working-scale ``mask``, ``fdepth``, ``rays``,
    ``K``; ``cams`` (T, 4, 4) cam2world; ``load_frame(t)`` a grey working-scale frame as float,
    ``load_person(t)`` its person mask or None; ``upright_depth`` the region's
    :func:`stages.depth.column_depth` when the caller has it). Returns {"verdict": "floor" | "standing" |
    "undecided", "frame", "parallax_px", "ncc_floor", "ncc_upright", "pixels", "why"}."""
    from stages.depth import column_depth

    out = {"verdict": "undecided", "frame": None, "parallax_px": None, "ncc_floor": None, "ncc_upright": None,
           "pixels": 0, "why": ""}
    vs, us = np.nonzero(mask)
    if len(vs) > MAX_PIXELS:
        keep = np.linspace(0, len(vs) - 1, MAX_PIXELS).round().astype(int)
        vs, us = vs[keep], us[keep]
    if upright_depth is None:
        upright_depth = column_depth(mask, fdepth, rays, cams[0])
    du = upright_depth[vs, us]
    df = fdepth[vs, us]
    ok = np.isfinite(du) & np.isfinite(df)
    if ok.sum() < MIN_PIXELS:
        out["why"] = "the region is mostly above the horizon or off the floor's columns"
        return out
    vs, us, du, df = vs[ok], us[ok], du[ok], df[ok]
    R0, C0 = cams[0][:3, :3], cams[0][:3, 3]
    dirs = rays[vs, us] @ R0.T
    X_floor, X_up = C0 + dirs * df[:, None], C0 + dirs * du[:, None]
    H, W = mask.shape
    p0 = load_person(0) if load_person is not None else None
    seen0 = np.ones(len(vs), bool) if p0 is None else ~p0[vs, us]
    best, hidden = None, False                # best: (parallax, offset, uf, uu, pixels to compare)
    for off in offsets:
        if off >= len(cams):
            break
        uf, zf = project_points(X_floor, K, cams[off])
        uu, zu = project_points(X_up, K, cams[off])
        inb = (zf > 0.1) & (zu > 0.1) & _in_image(uf, W, H) & _in_image(uu, W, H)
        if inb.sum() < max(MIN_PIXELS, 0.5 * len(inb)):
            continue
        par = float(np.median(np.linalg.norm(uf[inb] - uu[inb], axis=1)))
        if not (MIN_PARALLAX_PX <= par <= MAX_PARALLAX_PX) or (best is not None and par <= best[0]):
            continue
        use = inb & seen0
        pk = load_person(off) if load_person is not None else None
        if pk is not None:
            for uv in (uf, uu):
                ui = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
                vi = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
                use &= ~pk[vi, ui]
        if use.sum() < MIN_PIXELS:
            hidden = True
            continue
        best = (par, off, uf, uu, use)
    if best is None:
        out["why"] = "the person hides the region" if hidden else \
            "no frame sees the region with %g-%g px of parallax" % (MIN_PARALLAX_PX, MAX_PARALLAX_PX)
        return out
    par, off, uf, uu, use = best
    g0, gk = load_frame(0), load_frame(off)
    out.update(frame=int(off), parallax_px=round(par, 2), pixels=int(use.sum()))
    a = g0[vs[use], us[use]]
    if a.std() < MIN_TEXTURE:
        out["why"] = "the region has no texture to compare"
        return out
    nf, nu = _ncc(a, _sample(gk, uf[use])), _ncc(a, _sample(gk, uu[use]))
    out.update(ncc_floor=round(nf, 3), ncc_upright=round(nu, 3))
    if nf >= NCC_MIN and nf > nu + NCC_MARGIN:
        out.update(verdict="floor", why="frame %d (%.0f px of parallax) matches it on the floor (NCC %.2f) and "
                                        "not upright (%.2f)" % (off, par, nf, nu))
    else:
        out.update(verdict="standing", why="frame %d (%.0f px of parallax): NCC on the floor %.2f, upright %.2f"
                                           % (off, par, nf, nu))
    return out


def _in_image(uv: np.ndarray, W: int, H: int) -> np.ndarray:
    return (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)


def wall_continuation(mask: np.ndarray, top_z: float, points_world: np.ndarray, K: np.ndarray,
                      cam2world: np.ndarray, upright_depth: np.ndarray | None = None) -> dict:
    """Test 2 of the module doc for one region (working-scale ``mask`` and ``K``; ``top_z`` the
    region's top height, m). ``upright_depth``: the region's depth standing on its contacts
    (:func:`stages.depth.column_depth`); points inside the mask more than ``WALL_BEHIND_M``
    beyond it are left out: they lie behind the region (seen past it from another frame), and a
    wall behind a sofa would otherwise make the sofa a wall. Returns {"verdict": "wall" |
    "standing" | "undecided", "points", "points_above", "on_surface", "why"}."""
    out = {"verdict": "undecided", "points": 0, "points_above": 0, "on_surface": None, "why": ""}
    H, W = mask.shape
    uv, z = project_points(np.asarray(points_world, np.float64), K, cam2world)
    ok = (z > 0.1) & np.isfinite(uv).all(1)
    ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    ok &= (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    inside = np.zeros(len(z), bool)
    inside[ok] = mask[vi[ok], ui[ok]]
    if upright_depth is not None:
        with np.errstate(invalid="ignore"):
            behind = z[inside] > upright_depth[vi[inside], ui[inside]] + WALL_BEHIND_M
        inside[np.flatnonzero(inside)[behind | ~np.isfinite(upright_depth[vi[inside], ui[inside]])]] = False
    rows = np.where(mask.any(0), mask.argmax(0), H)                  # each column's top row
    above = np.zeros(len(z), bool)
    above[ok] = (vi[ok] < rows[ui[ok]]) & (points_world[ok, 2] > top_z + WALL_ABOVE_M)
    out.update(points=int(inside.sum()), points_above=int(above.sum()))
    if inside.sum() < SFM_MIN_POINTS or above.sum() < SFM_MIN_POINTS:
        out["why"] = "too few SfM points inside or above the region"
        return out
    a, b = points_world[inside, :2], points_world[above, :2]
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(1)
    frac = float(np.mean(d < WALL_TRACE_M))
    out["on_surface"] = round(frac, 3)
    if frac >= WALL_FRACTION:
        out.update(verdict="wall", why="%.0f%% of its %d SfM points lie on the surface that goes on above it "
                                       "(%d points)" % (100 * frac, inside.sum(), above.sum()))
    else:
        out.update(verdict="standing", why="%.0f%% of its SfM points on the surface above it" % (100 * frac))
    return out


def frame_loaders(frames_dir: Path, person_dir: Path, size: tuple[int, int]):
    """(load_frame, load_person) for :func:`floor_parallax`: grey float frames and boolean person
    masks at the working size ``size`` (w, h), read once each."""
    cache_f, cache_p = {}, {}

    def load_frame(t: int) -> np.ndarray:
        if t not in cache_f:
            img = cv2.imread(str(frames_dir / f"{t:06d}.jpg"), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise FileNotFoundError(frames_dir / f"{t:06d}.jpg")
            cache_f[t] = cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        return cache_f[t]

    def load_person(t: int):
        if t not in cache_p:
            path = person_dir / f"{t:06d}.png"
            pm = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
            cache_p[t] = None if pm is None else cv2.dilate(
                cv2.resize(pm, size, interpolation=cv2.INTER_NEAREST), np.ones((5, 5), np.uint8)) > 127
        return cache_p[t]

    return load_frame, load_person
