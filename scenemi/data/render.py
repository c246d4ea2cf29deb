"""Ground-truth renders: our body surface driven by a motion, seen by a known (moving) camera.

Why this exists: the calibration, camera-tracking and motion stages need videos whose camera and
motion are known exactly. This module is a small, self-contained numpy renderer (no GPU, no
OpenGL, nothing downloaded) so that ``scripts/make_sample_video.py`` can build the shipped
samples and tests or benchmarks can render tiny clips in-process, with the same code.

The world is the motion's: metres, z up, floor z = 0. The room is an infinite floor plus an
infinite back wall, the plane y = ``Room.wall_y`` seen from y < wall_y, so that no camera path
runs out of wall. Cameras are pinhole, OpenCV convention (x right, y down, z forward), pixel
centres at integer coordinates; a camera pose is a 4x4 cam2world.

Rendering: the floor and wall are ray-cast per pixel (one ray per sub-pixel of the
supersampled image, per frame when the camera moves); the body is z-buffered triangle by
triangle with Lambert shading of interpolated vertex normals under one directional light plus
ambient light, and casts a hard shadow onto the floor along that light (soft-edged by the
supersampling). Textures (``Room.texture``):

* ``"checker"``: the original sample's 0.5 m floor checker, 1 m wall panel seams and a dado line
  at 1 m. Good for vanishing points, but repetitive: feature matchers confuse its corners;
* ``"noise"``: seeded multi-octave value noise in world coordinates (cells from 1 m down to
  about 3 cm, two colours) on floor and wall, so that every patch is distinctive for SIFT/KLT;
* ``"checker+noise"``: both (straight lines for vanishing points, distinctive corners);
* ``"none"``: flat colours, no lines: nothing for structure-from-motion to match.

Noise octaves (and the checker of ``"checker+noise"``) fade out where a cell covers less than
3 output pixels (gone at 1.5: a per-pixel level of detail from the ray's footprint), so far
surfaces do not alias into shimmer when the camera moves. Being band-limited so, the noise is
evaluated once per output pixel; coverage, checker edges and lines per sub-pixel. Speed on one
CPU core: about 0.5 s per 640x360 frame at 2x2 supersampling with a moving camera.

Furniture (``furniture=`` of :func:`render_clip` / :func:`write_clip`): a list of
:class:`PlacedItem`, each a catalogue item (:class:`scenemi.data.rooms.FurnitureItem`: object
frame, metres, z up, base z = 0, centred, front +y) or a built box (:func:`box_item`), turned by a
yaw about z and set on the floor at (x, y): world = Rz(yaw) object + (x, y, 0). The items are
z-buffered with the body in the same supersampled buffer, each face flat-shaded in the item's
colour under the body's light (Lambert, same ambient and diffuse terms), so the body hides an item
behind it and an item hides the body behind it; they cast hard shadows on the floor along the same
light. Not modelled: shadows on the furniture or on the body, and the items' shadows on the wall.
A static camera rasterises the furniture once (:func:`furniture_layer`), a moving one every frame.
Without furniture every code path and byte is the one of before. The ground truth of a furnished
clip adds ``<name>.scene.json`` (:func:`scene_record`: per item its id, catalogue id, label, yaw,
bounding-box centre, size, 4x4 pose object -> world, turn symmetry) and ``<name>.scene.ply`` (the
items merged, world frame, face colours); :func:`furniture_sdf` is their signed distance.

Camera paths (:func:`tracking_path`, :func:`handheld_path`, :func:`pan_path`) return (T, 4, 4)
cam2world stacks; :func:`path_stats` measures a path; :func:`render_clip` renders frames;
:func:`write_clip` renders, encodes and writes the ground truth (``<name>.camera.json``,
``<name>.motion.npz``, with furniture also the scene files). Deterministic: the same inputs and
numpy/ffmpeg builds give the same bytes.
"""
from __future__ import annotations

import functools
import json
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

WIDTH, HEIGHT = 640, 360
FPS = 30
HFOV_DEG = 60.0
SQUARE = 0.5                 # m, floor checker
CRF = 28
TEXTURES = ("checker", "noise", "checker+noise", "none")

FLOOR_LIGHT = np.array([0.80, 0.80, 0.77])
FLOOR_DARK = np.array([0.30, 0.32, 0.36])
WALL = np.array([0.74, 0.70, 0.62])
WALL_LINE = np.array([0.52, 0.49, 0.44])
SKIN = np.array([0.86, 0.70, 0.58])
SHADOW = 0.55                # floor brightness factor in shadow
AMBIENT, DIFFUSE = 0.32, 0.68
# direction towards the light: high, from the camera side and a bit to the left
LIGHT = np.array([-0.35, -0.55, 1.0])
LIGHT = LIGHT / np.linalg.norm(LIGHT)

# noise texture: two colours per surface, mixed by a coarse noise, times a fine brightness noise
FLOOR_NOISE = (np.array([0.62, 0.58, 0.51]), np.array([0.40, 0.47, 0.52]))
WALL_NOISE = (np.array([0.70, 0.65, 0.55]), np.array([0.52, 0.58, 0.63]))
NOISE_CELL = 1.0             # m, coarsest octave
NOISE_OCTAVES = 6            # 1 m ... 3 cm
NOISE_GAIN = 0.8             # amplitude ratio of successive octaves
NOISE_CONTRAST = 0.35        # brightness = 1 + contrast * tanh(1.2 noise), noise std ~1
FLOOR_FLAT = np.array([0.62, 0.62, 0.60])   # texture "none"
WALL_FLAT = np.array([0.74, 0.70, 0.62])
_TABLE = 256                 # noise lattice tile (cells); octaves are rotated and offset


@dataclass(frozen=True)
class Room:
    """The infinite floor z = 0 and back wall y = ``wall_y`` (normal -y), and their texture."""

    wall_y: float = 2.5
    texture: str = "checker"
    seed: int = 0
    square: float = SQUARE

    def __post_init__(self):
        if self.texture not in TEXTURES:
            raise ValueError(f"texture must be one of {TEXTURES}, got {self.texture!r}")


# ------------------------------------------------------------------------------- camera
def intrinsics(width: int = WIDTH, height: int = HEIGHT, hfov_deg: float = HFOV_DEG) -> np.ndarray:
    """K for a horizontal field of view, principal point at the image centre."""
    f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam2world 4x4 for an OpenCV camera at ``eye`` looking at ``target`` (world z up, no roll)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def scaled(K: np.ndarray, s: int) -> np.ndarray:
    """K of the s-times supersampled image (pixel centres at integer coordinates in both)."""
    Ks = K.copy()
    Ks[0, 0] *= s
    Ks[1, 1] *= s
    Ks[0, 2] = s * K[0, 2] + 0.5 * (s - 1)
    Ks[1, 2] = s * K[1, 2] + 0.5 * (s - 1)
    return Ks


def project(P: np.ndarray, K: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> (N, 3): pixel u, v and camera depth z."""
    pc = P @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    return np.stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2], z], axis=1)


def downsample(img: np.ndarray, s: int) -> np.ndarray:
    """Box filter by ``s`` (the supersampling resolve)."""
    if s == 1:
        return img
    h, w = img.shape[0] // s, img.shape[1] // s
    return img.reshape(h, s, w, s, *img.shape[2:]).mean(axis=(1, 3))


# ------------------------------------------------------------------------------ texture
@functools.lru_cache(maxsize=256)
def _octave(seed: int, plane: int, octave: int):
    """One octave's lattice values (a tile), offset and rotation; seeded, so reproducible."""
    rng = np.random.default_rng([seed, plane, octave])
    table = rng.random(_TABLE * _TABLE).astype(np.float32)   # flat (row-major) tile
    off = rng.random(2) * _TABLE
    a = rng.random() * 2.0 * np.pi
    return table, off, np.cos(a), np.sin(a)


def value_noise(a: np.ndarray, b: np.ndarray, footprint: np.ndarray, seed: int, plane: int,
                cell: float = NOISE_CELL, octaves: int = NOISE_OCTAVES, gain: float = NOISE_GAIN) -> np.ndarray:
    """Multi-octave value noise at surface coordinates (a, b) in metres, standard deviation ~1.

    Value noise (smoothstep-interpolated random lattice values) has blobs at every scale, which
    is what SIFT and KLT lock onto. Each octave halves the cell and is rotated and offset by a
    seeded amount, so the lattices do not line up; an octave repeats only every 256 cells.
    An octave fades out where its cell covers less than 3 (fully gone at 1.5) output pixels:
    ``footprint`` is the size of one output pixel on the surface, in metres.
    """
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    footprint = np.asarray(footprint, np.float32)
    total = np.zeros(a.shape, np.float32)
    norm = 0.0                  # sum of squared amplitudes
    amp = 1.0
    for o in range(octaves):
        c = cell / 2.0 ** o
        weight = np.clip((c / footprint - 1.5) / 1.5, 0.0, 1.0)
        norm += amp * amp
        sel = np.flatnonzero(weight)
        if len(sel):
            table, off, ca, sa = _octave(seed, plane, o)
            full = len(sel) == weight.size
            aa, bb = (a, b) if full else (a.ravel()[sel], b.ravel()[sel])
            u = (ca * aa - sa * bb) * np.float32(1.0 / c) + np.float32(off[0])
            v = (sa * aa + ca * bb) * np.float32(1.0 / c) + np.float32(off[1])
            iu, iv = np.floor(u), np.floor(v)
            fu, fv = u - iu, v - iv
            i0 = iu.astype(np.int64) & (_TABLE - 1)
            j0 = (iv.astype(np.int64) & (_TABLE - 1)) * _TABLE
            i1 = (i0 + 1) & (_TABLE - 1)
            j1 = (j0 + _TABLE) & (_TABLE * _TABLE - 1)
            su, sv = fu * fu * (3.0 - 2.0 * fu), fv * fv * (3.0 - 2.0 * fv)
            v00, v10 = table[j0 + i0], table[j0 + i1]
            v01, v11 = table[j1 + i0], table[j1 + i1]
            top = v00 + su * (v10 - v00)
            bot = v01 + su * (v11 - v01)
            val = np.float32(amp * 2.0) * (weight.ravel()[sel] if not full else weight) * (top + sv * (bot - top) - 0.5)
            if full:
                total += val
            else:
                total.ravel()[sel] += val
        amp *= gain
    # one octave of (value - 0.5) * 2 has a standard deviation of about 0.43
    return total / np.float32(0.43 * np.sqrt(norm))


def _noise_colour(a, b, footprint, seed, plane, colours):
    """Two colours mixed by a coarse noise, times a fine brightness noise (both seeded)."""
    mix = np.clip(0.5 + 0.4 * value_noise(a, b, footprint, seed, plane + 100, cell=2.0, octaves=2), 0, 1)
    # tanh: soft-clipped, so the noise reads as blobs with edges rather than as haze
    bright = 1.0 + NOISE_CONTRAST * np.tanh(1.2 * value_noise(a, b, footprint, seed, plane))
    col = colours[0] + mix[..., None] * (colours[1] - colours[0])
    return col * bright[..., None]


# --------------------------------------------------------------------------- background
def _camera_rays(K: np.ndarray, w: int, h: int) -> np.ndarray:
    """(h, w, 3) camera-frame ray through each pixel centre, z component 1 (read-only, cached:
    a moving camera re-uses them every frame)."""
    return _camera_rays_cached(tuple(np.asarray(K, np.float64).ravel().tolist()), w, h)


@functools.lru_cache(maxsize=8)
def _camera_rays_cached(k: tuple, w: int, h: int) -> np.ndarray:
    K = np.array(k).reshape(3, 3)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    dc = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    dc.setflags(write=False)
    return dc


def render_background(K: np.ndarray, c2w: np.ndarray, width: int, height: int, room: Room,
                      s: int, out_s: int | None = None):
    """Ray-cast the floor and wall at ``s``-times supersampling, returned at ``out_s`` times.

    One ray per sub-pixel, vectorised over the image: this runs once for a static camera and once
    per frame for a moving one. Returns (rgb (H*out_s, W*out_s, 3), depth (same, camera z),
    floor mask (same, 0..1)).
    """
    out_s = s if out_s is None else out_s
    Ks = scaled(K, s)
    h, w = height * s, width * s
    dc = _camera_rays(Ks, w, h)
    d = dc @ c2w[:3, :3].T          # world ray, camera-z component 1 -> t is the camera depth
    C = c2w[:3, 3]
    wall_y = room.wall_y
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 2] < 0, -C[2] / d[..., 2], np.inf)
        t_wall = np.where(d[..., 1] > 0, (wall_y - C[1]) / d[..., 1], np.inf)
    floor = t_floor < t_wall
    t = np.where(floor, t_floor, t_wall)
    if not np.isfinite(t).all():
        raise RuntimeError("the camera sees past the floor and wall; move the wall or the camera")
    P = C + t[..., None] * d
    tex = room.texture
    if tex == "checker":
        rgb_floor, rgb_wall = _checker(P, room.square)
        rgb = np.where(floor[..., None], rgb_floor, rgb_wall)
    elif tex == "none":
        rgb = np.where(floor[..., None], FLOOR_FLAT, WALL_FLAT)
    else:
        # the noise is band-limited to the output pixels (see value_noise): evaluate it once per
        # output pixel, at the pixel centre's ray, for each surface its sub-pixels see
        cover = floor.reshape(height, s, width, s).mean(axis=(1, 3))
        col_floor, fp_floor = _noise_surface(K, c2w, width, height, room, cover > 0, 0)
        col_wall, _ = _noise_surface(K, c2w, width, height, room, cover < 1, 1)

        def up(x):
            return np.repeat(np.repeat(x, s, axis=0), s, axis=1)

        rgb = np.where(floor[..., None], up(col_floor), up(col_wall))
        if tex == "checker+noise":
            # a softer checker (faded where a square is under 3 output pixels) and the wall lines,
            # both at the sub-pixels (their edges are sharp)
            chk, lines = _checker(P, room.square)
            fade = np.clip((room.square / up(fp_floor) - 1.5) / 1.5, 0.0, 1.0)[..., None]
            mean = 0.5 * (FLOOR_LIGHT + FLOOR_DARK)
            rgb = rgb * np.where(floor[..., None], 1.0 + 0.4 * fade * (chk / mean - 1.0), lines / WALL)
    r = s // out_s
    return downsample(rgb, r), downsample(t, r), downsample(floor.astype(np.float64), r)


def _noise_surface(K, c2w, width: int, height: int, room: Room, need: np.ndarray, plane: int):
    """Noise colour (H, W, 3) of the floor (plane 0) or wall (plane 1) where the pixel centre's
    ray meets that plane, at the pixels ``need`` (H, W) (elsewhere 0), and the footprint (H, W):
    the size of one output pixel on the plane, distance / f stretched by the grazing angle."""
    dc = _camera_rays(K, width, height)
    d = dc @ c2w[:3, :3].T
    C = c2w[:3, 3]
    axis = 2 if plane == 0 else 1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (0.0 - C[2]) / d[..., 2] if plane == 0 else (room.wall_y - C[1]) / d[..., 1]
    t = np.where(np.isfinite(t) & (t > 0), t, 1e4)  # a centre ray that misses: far away (no detail)
    P = C + t[..., None] * d
    cos = np.abs(d[..., axis]) / np.linalg.norm(d, axis=-1)
    fp = t * np.linalg.norm(dc, axis=-1) / K[0, 0] / np.maximum(cos, 0.05)
    col = np.zeros((height, width, 3))
    a, b = (P[..., 0], P[..., 1]) if plane == 0 else (P[..., 0], P[..., 2])
    col[need] = _noise_colour(a[need], b[need], fp[need], room.seed, plane,
                              FLOOR_NOISE if plane == 0 else WALL_NOISE)
    return col, fp


def _checker(P: np.ndarray, square: float):
    """The original floor checker and wall (seams, dado line, a slight falloff with height)."""
    checker = (np.floor(P[..., 0] / square) + np.floor(P[..., 1] / square)) % 2 == 0
    rgb_floor = np.where(checker[..., None], FLOOR_LIGHT, FLOOR_DARK)
    # wall: 1 m panel seams (vertical) and a dado line at 1 m height, 2 cm wide
    gx = np.abs(P[..., 0] - np.round(P[..., 0]))
    line = (gx < 0.01) | (np.abs(P[..., 2] - 1.0) < 0.01)
    rgb_wall = np.where(line[..., None], WALL_LINE, WALL)
    # a little falloff with height on the wall so it is not flat
    rgb_wall = rgb_wall * (0.92 + 0.08 * np.clip(1.0 - P[..., 2] / 3.0, 0, 1))[..., None]
    return rgb_floor, rgb_wall


# ------------------------------------------------------------------------------ raster
def rasterize(uvz: np.ndarray, faces: np.ndarray, h: int, w: int):
    """Candidate pixels of every triangle: (pixel index, face, barycentrics (N, 3), depth).

    ``uvz`` (V, 3) are pixel coordinates and camera depth. A pixel centre is inside when all
    three edge functions agree in sign (either winding), edges included. Vectorised over all
    triangles at once (each triangle's bounding box is enumerated), which suits a body of a few
    thousand small triangles.
    """
    tri = uvz[faces]                                    # (F, 3, 3)
    keep = (tri[:, :, 2] > 1e-3).all(axis=1)
    lo = np.ceil(tri[:, :, :2].min(axis=1)).astype(np.int64)
    hi = np.floor(tri[:, :, :2].max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    nx, ny = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep &= (nx > 0) & (ny > 0)
    f_id = np.nonzero(keep)[0]
    nx, ny, lo = nx[f_id], ny[f_id], lo[f_id]
    cnt = nx * ny
    fi = np.repeat(f_id, cnt)
    k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    nxr = np.repeat(nx, cnt)
    px = np.repeat(lo[:, 0], cnt) + k % nxr
    py = np.repeat(lo[:, 1], cnt) + k // nxr
    a, b, c = tri[fi, 0], tri[fi, 1], tri[fi, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])

    def edge(p, q):
        return (q[:, 0] - p[:, 0]) * (py - p[:, 1]) - (q[:, 1] - p[:, 1]) * (px - p[:, 0])

    w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        bary = np.stack([w0, w1, w2], axis=1) / area[:, None]
    inside = (np.abs(area) > 1e-12) & (bary >= 0).all(axis=1)
    bary, fi, px, py = bary[inside], fi[inside], px[inside], py[inside]
    a, b, c = a[inside], b[inside], c[inside]
    # perspective-correct: 1/z is linear in screen space
    inv_z = bary[:, 0] / a[:, 2] + bary[:, 1] / b[:, 2] + bary[:, 2] / c[:, 2]
    return py * w + px, fi, bary, 1.0 / inv_z


def nearest(pix: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Indices of the nearest candidate of each covered pixel (the z-buffer test)."""
    order = np.lexsort((depth, pix))
    first = np.ones(len(order), dtype=bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    return order[first]


def vertex_normals(V: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (the winding decides their sign; see :func:`outward_sign`)."""
    fn = np.cross(V[faces[:, 1]] - V[faces[:, 0]], V[faces[:, 2]] - V[faces[:, 0]])
    n = np.zeros_like(V)
    for i in range(3):
        np.add.at(n, faces[:, i], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def outward_sign(V: np.ndarray, faces: np.ndarray) -> float:
    """+1 when the faces wind counter-clockwise seen from outside (positive signed volume)."""
    a, b, c = V[faces[:, 0]], V[faces[:, 1]], V[faces[:, 2]]
    return 1.0 if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0 else -1.0


def render_frame(V, faces, sign, K, cam2world, width: int, height: int, room: Room | None = None,
                 s: int = 2, background=None, furniture=None) -> np.ndarray:
    """One frame (H, W, 3) uint8 RGB: the body ``V`` (V, 3) world vertices, or none (``V=None``).

    ``cam2world`` is this frame's camera. ``background`` is a precomputed
    :func:`render_background` result at ``s`` times for that same camera (a static camera reuses
    it); without one the floor and wall are ray-cast here for this frame's camera at ``s`` times.
    ``furniture``: placed items (a list of :class:`PlacedItem`) or their precomputed
    :class:`FurnitureLayer` for this camera at ``s`` times (a static camera reuses it); they share
    the z-buffer with the body and cast shadows on the floor with it.
    """
    room = Room() if room is None else room
    if background is None:
        background = render_background(K, cam2world, width, height, room, s)
    bg_rgb, bg_depth, bg_floor = background
    if furniture is not None and not isinstance(furniture, FurnitureLayer):
        furniture = (furniture_layer(furniture, K, cam2world, width, height, s, background)
                     if len(furniture) else None)
    w2c = np.linalg.inv(cam2world)
    h, w = height * s, width * s
    Ks = scaled(K, s)
    rgb = bg_rgb.reshape(-1, 3).copy()
    limit = bg_depth.reshape(-1)
    if furniture is not None:
        # the furniture's shadows (and the body's, below) darken the visible floor once
        shade = np.where(furniture.shadow, SHADOW, 1.0)
        if V is not None:
            Vs = V - (V[:, 2:3] / LIGHT[2]) * LIGHT
            Vs[:, 2] = 0.0
            pix, _, _, _ = rasterize(project(Vs, Ks, w2c), faces, h, w)
            shade[np.unique(pix)] = SHADOW
        rgb *= (1.0 - bg_floor.reshape(-1) * (1.0 - shade))[:, None]
        cover = np.isfinite(furniture.depth)
        rgb[cover] = furniture.rgb[cover]
        limit = np.minimum(limit, furniture.depth)
        shadow_done = True
    else:
        shadow_done = False
    if V is not None:
        if not shadow_done:
            # shadow: the body flattened onto z = 0 along the light, drawn on visible floor only
            Vs = V - (V[:, 2:3] / LIGHT[2]) * LIGHT
            Vs[:, 2] = 0.0
            pix, _, _, _ = rasterize(project(Vs, Ks, w2c), faces, h, w)
            shade = np.ones(h * w)
            shade[np.unique(pix)] = SHADOW
            rgb *= (1.0 - bg_floor.reshape(-1) * (1.0 - shade))[:, None]
        # body
        pix, fi, bary, depth = rasterize(project(V, Ks, w2c), faces, h, w)
        front = depth < limit[pix]
        pix, fi, bary, depth = pix[front], fi[front], bary[front], depth[front]
        sel = nearest(pix, depth)
        pix, fi, bary = pix[sel], fi[sel], bary[sel]
        n = sign * vertex_normals(V, faces)
        nf = np.einsum("ij,ijk->ik", bary, n[faces[fi]])
        nf /= np.maximum(np.linalg.norm(nf, axis=1, keepdims=True), 1e-12)
        lam = np.clip(nf @ LIGHT, 0.0, 1.0)
        rgb[pix] = SKIN * (AMBIENT + DIFFUSE * lam)[:, None]
    out = downsample(rgb.reshape(h, w, 3), s)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


def _as_stack(cam2world, n: int | None) -> np.ndarray:
    M = np.asarray(cam2world, np.float64)
    if M.shape == (4, 4):
        return M[None] if n is None else np.broadcast_to(M, (n, 4, 4))
    if M.ndim != 3 or M.shape[1:] != (4, 4) or (n is not None and len(M) != n):
        raise ValueError(f"cam2world must be (4, 4) or ({n if n is not None else 'T'}, 4, 4), got {M.shape}")
    return M


def _is_static(M: np.ndarray) -> bool:
    return bool((M == M[0]).all())


def posed_vertices(motion, body=None):
    """(T, V, 3) float64 world vertices of our body surface for ``motion``, and the faces."""
    if body is None:
        from scenemi.core.body import BodyModel

        body = BodyModel.load()
    verts = np.asarray(body.pose(motion.local_rotmats, motion.transl, motion.skeleton), np.float64)
    return verts, body.faces.numpy().astype(np.int64)


def render_clip(motion, cam2world, K, width: int, height: int, *, texture: str = "checker+noise",
                seed: int = 0, room: Room | None = None, ss: int = 2, bg_ss: int | None = None,
                body=None, n_frames: int | None = None, furniture=None) -> list[np.ndarray]:
    """Render ``motion`` (a :class:`scenemi.core.motion.Motion`, or None for the empty room).

    ``cam2world``: one 4x4 (static) or (T, 4, 4), one camera per motion frame. ``room`` overrides
    ``texture``/``seed`` (default room: wall at y = 2.5). ``ss``: supersampling of the frame;
    ``bg_ss``: of the background when the camera is static (computed once, then resolved to
    ``ss``); a moving camera's background is ray-cast per frame at ``ss``. ``n_frames``: length
    when ``motion`` is None. ``furniture``: a list of :class:`PlacedItem` standing in the room in
    every frame (rasterised once for a static camera, per frame for a moving one); None or empty:
    the room alone, exactly as before furniture existed. Returns a list of (height, width, 3)
    uint8 RGB frames, frame i = motion frame i.
    """
    room = Room(texture=texture, seed=seed) if room is None else room
    furniture = list(furniture) if furniture else None
    if motion is not None:
        verts, faces = posed_vertices(motion, body)
        T = len(verts)
        sign = outward_sign(verts[0], faces)
    else:
        if n_frames is None:
            n_frames = 1 if np.ndim(cam2world) == 2 else len(cam2world)
        T, verts, faces, sign = n_frames, [None] * n_frames, None, 1.0
    M = _as_stack(cam2world, T)
    bg = None
    layer = furniture
    if _is_static(M):
        bg = render_background(K, M[0], width, height, room, bg_ss or ss, ss)
        if furniture:
            layer = furniture_layer(furniture, K, M[0], width, height, ss, bg)
    return [render_frame(verts[i], faces, sign, K, M[i], width, height, room, ss, bg, layer) for i in range(T)]


# ---------------------------------------------------------------------------- furniture
SYMMETRY_TOL_M = 0.035       # symmetry_deg: 90th percentile of the surface's mismatch when turned


def rz(yaw_deg: float) -> np.ndarray:
    """3x3 rotation by ``yaw_deg`` about the world z axis."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class PlacedItem:
    """One furniture item standing on the floor of the room.

    ``item``: a :class:`scenemi.data.rooms.FurnitureItem` (or :func:`box_item`), i.e. ``id``,
    ``kind``, ``size`` (w, d, h), ``vertices`` (V, 3) and ``faces`` in the object frame (metres,
    z up, base on z = 0, footprint centred on x = y = 0, front toward +y). It is turned by
    ``yaw_deg`` about z and moved to ``position`` (x, y) on the floor: world = Rz(yaw) object +
    (x, y, 0), so yaw 0 faces +y (the back wall) and yaw 180 faces -y. ``colour``: its flat RGB
    colour (0..1), lit like the body. ``label``: the category in the scene file (default the
    item's kind); ``name``: its id there (default ``obj<index>``).
    """

    item: object
    yaw_deg: float = 0.0
    position: tuple = (0.0, 0.0)
    colour: tuple = (0.6, 0.6, 0.6)
    label: str | None = None
    name: str | None = None

    @property
    def kind(self) -> str:
        return self.label or self.item.kind

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.item.faces, np.int64)

    def pose(self) -> np.ndarray:
        """4x4 object frame -> world."""
        m = np.eye(4)
        m[:3, :3] = rz(self.yaw_deg)
        m[:2, 3] = self.position
        return m

    def world_vertices(self) -> np.ndarray:
        P = self.pose()
        return np.asarray(self.item.vertices, np.float64) @ P[:3, :3].T + P[:3, 3]

    def to_object(self, points) -> np.ndarray:
        """World points (N, 3) in the object frame."""
        P = self.pose()
        return (np.asarray(points, np.float64).reshape(-1, 3) - P[:3, 3]) @ P[:3, :3]

    def sdf(self, points) -> np.ndarray:
        """Signed distance (N,) of world points to the item, negative inside (``item.sdf``)."""
        return np.asarray(self.item.sdf(self.to_object(points)), np.float64)


@dataclass(frozen=True)
class FurnitureLayer:
    """The furniture rasterised for one camera at the frame's supersampling, flattened pixels:
    ``depth`` (camera z, inf where no item), ``rgb`` (lit colour), ``shadow`` (the items' shadow
    on the floor plane, bool; applied to visible floor only)."""

    depth: np.ndarray
    rgb: np.ndarray
    shadow: np.ndarray


def _furniture_arrays(furniture):
    """World vertices, faces and per-face lit colours of all items, concatenated."""
    vs, fs, cols, n = [], [], [], 0
    for p in furniture:
        V, F = p.world_vertices(), p.faces
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        fn *= outward_sign(V, F) / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
        lam = np.clip(fn @ LIGHT, 0.0, 1.0)
        cols.append(np.asarray(p.colour, np.float64) * (AMBIENT + DIFFUSE * lam)[:, None])
        vs.append(V)
        fs.append(F + n)
        n += len(V)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(cols)


def furniture_layer(furniture, K, cam2world, width: int, height: int, s: int, background) -> FurnitureLayer:
    """Rasterise the placed items (flat-shaded faces, one directional light plus ambient, as the
    body) for one camera at ``s`` times, behind-the-wall/floor parts dropped, and their shadow on
    the floor along the light. ``background``: :func:`render_background` at ``s`` for this camera."""
    V, F, col = _furniture_arrays(furniture)
    w2c = np.linalg.inv(cam2world)
    h, w = height * s, width * s
    Ks = scaled(K, s)
    bg_depth = background[1].reshape(-1)
    pix, fi, _, depth = rasterize(project(V, Ks, w2c), F, h, w)
    front = depth < bg_depth[pix]
    pix, fi, depth = pix[front], fi[front], depth[front]
    sel = nearest(pix, depth)
    out_depth = np.full(h * w, np.inf)
    out_rgb = np.zeros((h * w, 3))
    out_depth[pix[sel]] = depth[sel]
    out_rgb[pix[sel]] = col[fi[sel]]
    Vs = V - (V[:, 2:3] / LIGHT[2]) * LIGHT
    Vs[:, 2] = 0.0
    spix, _, _, _ = rasterize(project(Vs, Ks, w2c), F, h, w)
    shadow = np.zeros(h * w, bool)
    shadow[spix] = True
    return FurnitureLayer(out_depth, out_rgb, shadow)


def box_item(size, id: str = "box", name: str = "Box"):
    """A closed box (w, d, h) in the object frame (base z = 0, centred), as a
    :class:`scenemi.data.rooms.FurnitureItem` of kind ``"box"`` (no catalogue mesh)."""
    import trimesh

    from scenemi.data.rooms.catalogue import FurnitureItem

    size = np.asarray(size, np.float64)
    m = trimesh.creation.box(extents=size)
    v = np.asarray(m.vertices, np.float64) + [0.0, 0.0, size[2] / 2.0]
    return FurnitureItem(id=id, name=name, category="", kind="box", vertices=v.astype(np.float32),
                         faces=np.asarray(m.faces, np.int32), size=size, top_height=float(size[2]))


def furniture_mesh(furniture):
    """All placed items merged into one ``trimesh.Trimesh`` (world frame; face colours = the
    items' colours)."""
    import trimesh

    vs, fs, cs, n = [], [], [], 0
    for p in furniture:
        V, F = p.world_vertices(), p.faces
        vs.append(V)
        fs.append(F + n)
        cs.append(np.tile(np.r_[np.round(np.asarray(p.colour) * 255), 255].astype(np.uint8), (len(F), 1)))
        n += len(V)
    return trimesh.Trimesh(np.concatenate(vs), np.concatenate(fs), face_colors=np.concatenate(cs), process=False)


def furniture_sdf(furniture, points) -> np.ndarray:
    """Signed distance (N,) of world points to the nearest placed item (negative inside one)."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.full(len(P), np.inf)
    for p in furniture:
        out = np.minimum(out, p.sdf(P))
    return out


def symmetry_deg(item, tol_m: float = SYMMETRY_TOL_M) -> int:
    """The item's turn symmetry about its vertical axis: 90 when it looks the same turned by
    90 degrees (a square table, a cube), 180 when turned by 180 (a rectangular table, a
    bench), else 360 (a chair, a sofa: they have a back). Its surface samples, turned, must lie
    within ``tol_m`` of the unturned ones (90th percentile); so a yaw error is meaningful only
    modulo this angle."""
    from scipy.spatial import cKDTree

    pts = getattr(item, "samples", None)
    if pts is None:
        import trimesh

        pts = trimesh.Trimesh(item.vertices, item.faces, process=False).sample(4000, seed=0)
    pts = np.asarray(pts, np.float64)
    tree = cKDTree(pts)

    def fits(deg):
        return float(np.percentile(tree.query(pts @ rz(deg).T)[0], 90)) < tol_m

    if fits(90.0):
        return 90
    return 180 if fits(180.0) else 360


def scene_record(furniture, video_name: str, mesh_file: str, generator: str = "scenemi.data.render",
                 catalogue: str | None = None) -> dict:
    """The ground-truth scene file's content (``<name>.scene.json``): one record per placed item,
    world frame (z up, floor z = 0, metres): ``id``, ``catalogue_id`` (None for a built box),
    ``label`` (the item's kind, or ``"box"``), ``name``, ``yaw_deg``, ``centre`` (bounding-box
    centre: Rz(yaw) (0, 0, h/2) + (x, y, 0)), ``size`` [w, d, h] (object frame), ``pose`` (4x4
    object -> world), ``top_z``, ``symmetry_deg`` (:func:`symmetry_deg`), ``colour``."""
    objects = []
    for i, p in enumerate(furniture):
        it = p.item
        size = np.asarray(it.size, np.float64)
        P = p.pose()
        centre = P[:3, :3] @ np.array([0.0, 0.0, size[2] / 2.0]) + P[:3, 3]
        built = getattr(it, "kind", None) == "box"         # box_item: no catalogue mesh
        objects.append({
            "id": p.name or f"obj{i:02d}",
            "catalogue_id": None if built else str(it.id),
            "label": p.kind,
            "name": getattr(it, "name", str(it.id)),
            "yaw_deg": float(p.yaw_deg),
            "centre": [round(float(x), 9) + 0.0 for x in centre],
            "size": [round(float(x), 9) for x in size],
            "pose": (np.round(P, 12) + 0.0).tolist(),
            "top_z": round(float(size[2]), 9),
            "symmetry_deg": symmetry_deg(it),
            "colour": [float(c) for c in p.colour],
        })
    return {
        "description": "ground truth scene of the rendered sample video (not a pipeline input)",
        "video": video_name,
        "frame": "world",
        "units": "m",
        "floor_z": 0.0,
        "conventions": {
            "world": "metres, z up, floor z = 0 (the camera file's and the motion's world frame)",
            "object": "metres, z up, base on z = 0, footprint centred on x = y = 0, front toward +y",
            "pose": "4x4 object -> world = [Rz(yaw_deg) | (x, y, 0)]",
            "symmetry_deg": "the yaw is only defined modulo this (90, 180, or 360 for none)",
        },
        "objects": objects,
        "mesh": mesh_file,
        "catalogue": catalogue,
        "generator": generator,
    }


def write_scene_truth(name: str, furniture, truth_dir, video_name: str, generator: str = "scenemi.data.render",
                      catalogue: str | None = None) -> tuple[Path, Path]:
    """Write ``truth_dir/<name>.scene.json`` (:func:`scene_record`) and ``<name>.scene.ply`` (the
    placed items merged, world frame, binary PLY with face colours). Returns both paths."""
    from scenemi.core.io.atomic import atomic_path, write_text

    truth_dir = Path(truth_dir)
    ply = truth_dir / f"{name}.scene.ply"
    rec = scene_record(furniture, video_name, ply.name, generator, catalogue)
    js = truth_dir / f"{name}.scene.json"
    write_text(js, compact_json(rec))
    data = furniture_mesh(furniture).export(file_type="ply", encoding="binary")
    with atomic_path(ply) as tmp:
        Path(tmp).write_bytes(data)
    return js, ply


# ------------------------------------------------------------------------------- video
def write_video(frames: list[np.ndarray], path: Path, fps: int = FPS, crf: int = CRF) -> str:
    """Encode RGB frames: ffmpeg/libx264 (yuv420p, single thread, bitexact, no metadata) so the
    bytes are reproducible; OpenCV's mp4v when ffmpeg is missing or fails. Returns the codec."""
    from scenemi.core.io.atomic import atomic_path

    path = Path(path)
    h, w = frames[0].shape[:2]
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg:
        with atomic_path(path) as tmp:
            cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                   "-s", f"{w}x{h}", "-r", str(fps), "-i", "-",
                   "-c:v", "libx264", "-preset", "medium", "-crf", str(crf), "-pix_fmt", "yuv420p",
                   "-threads", "1", "-map_metadata", "-1", "-fflags", "+bitexact",
                   "-flags:v", "+bitexact", "-movflags", "+faststart", str(tmp)]
            proc = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames),
                                  capture_output=True)
            if proc.returncode == 0:
                return "h264 (ffmpeg libx264)"
            print(f"ffmpeg failed ({proc.stderr.decode(errors='replace').strip()}); "
                  "falling back to OpenCV mp4v", file=sys.stderr)
    import cv2
    with atomic_path(path) as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not vw.isOpened():
            raise RuntimeError("neither ffmpeg nor OpenCV could write the video")
        for f in frames:
            vw.write(f[:, :, ::-1])
        vw.release()
    return "mpeg4 (OpenCV mp4v)"


# ------------------------------------------------------------------------- camera paths
def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues, batched (..., 3) -> (..., 3, 3)."""
    from scenemi.core.rotations import axis_angle_to_matrix

    return axis_angle_to_matrix(np.asarray(w, np.float64))


def _rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0   # trace(Ra^T Rb) = sum Ra*Rb
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def path_stats(cam2world) -> dict:
    """``travel_m``: length of the camera centre's path; ``rotation_range_deg``: the largest
    rotation angle of any frame's camera from frame 0's."""
    M = _as_stack(cam2world, None)
    C = M[:, :3, 3]
    travel = float(np.linalg.norm(np.diff(C, axis=0), axis=1).sum()) if len(M) > 1 else 0.0
    rot = float(_rotation_angle_deg(M[:1, :3, :3], M[:, :3, :3]).max())
    return {"travel_m": travel, "rotation_range_deg": rot}


def smooth_track(points: np.ndarray, degree: int = 3) -> np.ndarray:
    """A least-squares polynomial in time through (T, D) points: a camera operator's smooth
    follow of a subject whose pelvis sways with every step."""
    P = np.asarray(points, np.float64)
    T = len(P)
    if T < 2:
        return P.copy()
    t = np.linspace(-1.0, 1.0, T)
    A = np.vander(t, min(degree, T - 1) + 1)
    coef, *_ = np.linalg.lstsq(A, P, rcond=None)
    return A @ coef


def tracking_path(subject: np.ndarray, side_m: float = 4.0, height_m: float = 1.4,
                  target_height_m: float = 0.9, lead_m: float = 0.0, degree: int = 3) -> np.ndarray:
    """A tracking (dolly) shot alongside a subject moving along a roughly straight line.

    ``subject`` (T, 2 or 3): the subject's positions (e.g. the pelvis). The line is the best
    fit through them (its direction = start -> end); the camera runs parallel to it ``side_m``
    to its right (negative = left), ``height_m`` above the floor, at the subject's smoothed
    progress along the line (:func:`smooth_track`), plus ``lead_m`` * (-1 at the start ... +1 at
    the end): a camera that starts behind and overtakes the subject travels ``2 lead_m`` more.
    It looks at the subject's smoothed point on the line at ``target_height_m``: with
    ``lead_m = 0`` its orientation is fixed (a pure translation), with a lead it turns by
    ``2 atan(lead_m / side_m)`` over the shot. Returns (T, 4, 4) cam2world.
    """
    xy = np.asarray(subject, np.float64)[:, :2]
    T = len(xy)
    mean = xy.mean(axis=0)
    direction = xy[-1] - xy[0]
    if np.linalg.norm(direction) < 1e-9:
        raise ValueError("the subject does not move: a tracking shot needs a travel direction")
    # principal direction of the positions, oriented start -> end
    _, _, vt = np.linalg.svd(xy - mean, full_matrices=False)
    e = vt[0] if vt[0] @ direction > 0 else -vt[0]
    right = np.array([e[1], -e[0]])                 # the subject's right when it faces e
    progress = smooth_track(((xy - mean) @ e)[:, None], degree)[:, 0]
    subject_on_line = mean + progress[:, None] * e
    camera_on_line = subject_on_line + (lead_m * np.linspace(-1.0, 1.0, T))[:, None] * e
    out = np.empty((T, 4, 4))
    for i in range(T):
        eye = np.r_[camera_on_line[i] + side_m * right, height_m]
        out[i] = look_at(eye, np.r_[subject_on_line[i], target_height_m])
    return out


def pan_path(eye, subject: np.ndarray, target_height_m: float = 0.9, degree: int = 3) -> np.ndarray:
    """A camera fixed at ``eye`` (3,) that pans (and tilts a little) to follow a subject:
    it looks at the subject's smoothed floor position (:func:`smooth_track`) at
    ``target_height_m``. Returns (T, 4, 4) cam2world."""
    xy = smooth_track(np.asarray(subject, np.float64)[:, :2], degree)
    eye = np.asarray(eye, np.float64)
    return np.stack([look_at(eye, np.r_[p, target_height_m]) for p in xy])


def handheld_path(base: np.ndarray, n_frames: int, fps: float = FPS, rotation_deg: float = 2.0,
                  translation_m: float = 0.03, freq_hz=(1.0, 4.0), translation_freq_hz=(0.3, 1.0),
                  n_sines: int = 3, seed: int = 0) -> np.ndarray:
    """A hand-held camera: ``base`` (4x4 cam2world) with smooth seeded shake.

    Shake = per axis a sum of ``n_sines`` sinusoids with seeded frequencies and phases (the k-th
    slowest with amplitude ~1/k, as in hand tremor), taken relative to frame 0, so frame 0 is
    ``base``. The rotation (a rotation vector in the camera frame, frequencies in ``freq_hz``, roll
    weighted 0.4 of pitch and yaw) is scaled so that the largest angle of any frame from frame 0
    is exactly ``rotation_deg``; the
    translation (world axes, vertical weighted 0.6; slower, ``translation_freq_hz``: a body sways,
    a wrist shakes) so that the largest offset from frame 0 is ``translation_m``. Returns (T, 4, 4).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps

    def shake(weights, band):
        f = np.sort(rng.uniform(band[0], band[1], size=(3, n_sines)), axis=1)   # strongest = slowest
        ph = rng.uniform(0.0, 2.0 * np.pi, size=(3, n_sines))
        amp = rng.uniform(0.5, 1.0, size=(3, n_sines)) / np.arange(1, n_sines + 1)
        x = (amp[None] * np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None])).sum(-1)
        x = (x - x[:1]) * np.asarray(weights)
        peak = np.linalg.norm(x, axis=1).max()
        return x / peak if peak > 0 else x

    w = np.radians(rotation_deg) * shake([1.0, 1.0, 0.4], freq_hz)   # camera x (pitch), y (yaw), z (roll)
    d = translation_m * shake([1.0, 1.0, 0.6], translation_freq_hz)
    base = np.asarray(base, np.float64)
    out = np.repeat(base[None], n_frames, axis=0)
    out[:, :3, :3] = base[:3, :3] @ _rotvec_to_matrix(w)
    out[:, :3, 3] = base[:3, 3] + d
    return out


# ------------------------------------------------------------------------- ground truth
def place_motion(motion, yaw_deg: float = 0.0, shift=(0.0, 0.0)):
    """The motion turned by ``yaw_deg`` about the world z axis, then shifted on the floor:
    lay a mocap take out in the room (a proper rotation: nothing is mirrored). Returns a new
    Motion, its ``meta['render_transform']`` records the map."""
    from scenemi.core.features import apply_transform
    from scenemi.core.motion import Motion

    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([shift[0], shift[1], 0.0])
    L, tr = apply_transform(R, t, motion.local_rotmats, motion.transl)
    meta = dict(motion.meta)
    meta["render_transform"] = {"yaw_deg": float(yaw_deg), "shift_m": [float(shift[0]), float(shift[1])],
                                "note": "p_render = Rz(yaw) p_import + shift"}
    return Motion(L, tr, motion.skeleton, motion.fps, motion.valid.copy(), meta)


def compact_json(obj) -> str:
    """Indented JSON with each innermost list of numbers (a matrix row) on one line."""
    text = json.dumps(obj, indent=2)
    return re.sub(r"\[\s*([-0-9.eE+,\s]+?)\s*\]",
                  lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]",
                  text) + "\n"


def camera_record(video_name: str, K, width: int, height: int, cam2world, room: Room, fps: int,
                  n_frames: int, motion_info: dict, camera_path: dict | None = None,
                  generator: str = "scenemi.data.render") -> dict:
    """The ground-truth camera file's content (``<name>.camera.json``).

    ``cam2world`` is one 4x4 for a static camera (``static: true``), else a list of n_frames
    4x4. ``camera_path`` carries the path's kind and parameters; ``travel_m`` and
    ``rotation_range_deg`` are measured here (:func:`path_stats`).
    """
    M = _as_stack(cam2world, None)
    static = len(M) == 1 or _is_static(M)
    if not static and len(M) != n_frames:
        raise ValueError(f"{len(M)} cameras for {n_frames} frames")
    K = np.asarray(K, np.float64)
    hfov = float(np.degrees(2.0 * np.arctan((width / 2.0) / K[0, 0])))
    stats = path_stats(M)
    path = {"kind": "static"} if camera_path is None else dict(camera_path)
    path = {"kind": path.pop("kind", "static" if static else "custom"), **stats, **path}
    floor = {"normal": [0.0, 0.0, 1.0], "offset": 0.0}
    if room.texture in ("checker", "checker+noise"):
        floor["square_m"] = room.square
    return {
        "description": "ground truth camera of the rendered sample video (not a pipeline input)",
        "video": video_name,
        "K": K.tolist(),
        "width": width,
        "height": height,
        "cam2world": (M[0] + 0.0).tolist() if static else (M + 0.0).tolist(),   # + 0.0: no "-0.0"
        "static": static,
        "fps": fps,
        "n_frames": n_frames,
        "hfov_deg": round(hfov, 9),
        "camera_height": float(M[0, 2, 3]),
        "floor": floor,
        "wall": {"normal": [0.0, -1.0, 0.0], "y": room.wall_y},
        "conventions": {
            "world": "metres, z up, floor z = 0 (the motion's world frame)",
            "camera": "OpenCV: x right, y down, z forward; cam2world maps camera to world",
            "pixels": "pixel centres at integer coordinates, (0, 0) = centre of the top-left pixel",
        },
        "motion": motion_info,
        "generator": generator,
        "camera_path": path,
        "texture": room.texture,
        "texture_seed": room.seed,
    }


def write_clip(name: str, motion, cam2world, K, width: int, height: int, video_dir, truth_dir, *,
               room: Room, camera_path: dict | None = None, ss: int = 2, bg_ss: int | None = None,
               crf: int = CRF, fps: int = FPS, generator: str = "scenemi.data.render", body=None,
               motion_source: str | None = None, furniture=None, catalogue: str | None = None) -> dict:
    """Render ``motion`` and write ``video_dir/<name>.mp4``, ``truth_dir/<name>.camera.json``
    and ``truth_dir/<name>.motion.npz`` (the true motion, frame i = video frame i, world frame
    = cam2world's). With ``furniture`` (a list of :class:`PlacedItem`) also
    ``truth_dir/<name>.scene.json`` and ``<name>.scene.ply`` (:func:`write_scene_truth`; the
    camera file then names it under ``scene``; ``catalogue`` says where the items come from).
    Returns a summary (paths, sizes, codec, path stats)."""
    from scenemi.core.io.atomic import write_text
    from scenemi.core.motion import save_motion

    video_dir, truth_dir = Path(video_dir), Path(truth_dir)
    if abs(float(motion.fps) - fps) > 1e-6:
        raise ValueError(f"the motion is at {motion.fps} fps, the video at {fps}")
    frames = render_clip(motion, cam2world, K, width, height, room=room, ss=ss, bg_ss=bg_ss, body=body,
                         furniture=furniture)
    video = video_dir / f"{name}.mp4"
    codec = write_video(frames, video, fps, crf)
    info = {"source": motion_source or motion.meta.get("source", "unknown"), "frames": len(frames),
            "file": f"{name}.motion.npz"}
    if "render_transform" in motion.meta:
        info["render_transform"] = motion.meta["render_transform"]
    cam = camera_record(video.name, K, width, height, cam2world, room, fps, len(frames), info,
                        camera_path, generator)
    cam_path = truth_dir / f"{name}.camera.json"
    motion_path = truth_dir / f"{name}.motion.npz"
    out = {}
    if furniture:
        scene_json, scene_ply = write_scene_truth(name, furniture, truth_dir, video.name, generator, catalogue)
        cam["scene"] = scene_json.name
        out = {"scene": scene_json, "scene_mesh": scene_ply}
    write_text(cam_path, compact_json(cam))
    save_motion(motion_path, motion, producer=generator, video=video.name, camera=cam_path.name)
    for p in (video, cam_path, motion_path, *out.values()):
        p.chmod(0o644)
    return {"video": video, "camera": cam_path, "motion": motion_path, "codec": codec,
            "bytes": video.stat().st_size, "frames": len(frames), **out, **cam["camera_path"]}
