"""SceneMI's two scene descriptors of a window (paper Sec. 3.1), computed in the window's canonical frame.

The canonical frame is the one of :func:`scenemi.core.features.canonicalize`: the pelvis of the
window's reference frame (its first frame, or its first key) above the origin, its heading turned
to +y, z up, the floor kept at z = 0. A world point ``p`` maps to ``R @ p + t``.

**Global occupancy grid** c_g (:func:`occupancy_grid`), a ``uint8`` array of shape
``GRID_SHAPE = (24, 48, 48)`` indexed ``[k, i, j]`` = ``[height z, forward y, lateral x]``:

* cell ``(k, i, j)`` has its centre at ``x = -2.4 + 0.1 (j + 0.5)``, ``y = -2.4 + 0.1 (i + 0.5)``,
  ``z = 0.1 (k + 0.5)`` in the canonical frame (48 cells of 0.1 m over +-2.4 m horizontally, 24
  cells over 0 to 2.4 m in height);
* the 24 height slices come first so that they are the ViT's 24 input channels and each slice
  is a 48 x 48 image (rows forward, columns lateral);
* a cell is occupied (1) when the scene surface passes closer than ``OCC_RADIUS`` = 0.05 m to its
  centre, i.e. through the ball inscribed in the cell, or, for a signed scene (an SDF grid, a
  mesh), when the centre is inside geometry: occupied iff ``sdf(centre) < 0.05`` (signed) or
  ``distance(centre) < 0.05`` (unsigned). The comparison keeps ``OCC_EPS`` = 0.1 mm of slack so
  that a surface lying exactly on a cell boundary (a floor at z = 0 is the usual one) is not
  marked: the floor is implied by the frame, it is not in the grid.
* one vectorised scene query for all 55,296 centres (about 20 ms against a mesh).
* ``centre_xy`` moves the grid horizontally (canonical metres, a multiple of ``VOXEL``): the
  paper's grid is centred on the window's reference pelvis (``centre_xy = (0, 0)``), which a 4 s
  walk leaves; a network with ``grid_centre="keys"`` gets one centred on its keys
  (:func:`grid_centre_xy`) and is told where it is.

Open meshes (a scanned room, a single wall) have no meaningful inside; their sign comes from ray
parity (see :mod:`scenemi.core.scene`). Pass ``signed=False`` to mark surfaces only.

**Keyframe-local BPS** c_l (:func:`bps_features`), ``float32 (N, 64, 3)``: for each key frame the
64 anchor vertices of the posed body (:meth:`scenemi.core.body.BodyModel.anchor_points`, fixed indices
chosen once by farthest-point sampling on the T-pose surface), and the offset from each anchor to
its nearest scene point, expressed in the canonical frame; offsets longer than ``BPS_MAX`` = 1 m
are rescaled to unit length; zero at non-key frames.

A scene with no geometry (``None`` or :meth:`Scene.empty`) gives an all-zero grid and zero BPS
and :class:`SceneFeatures` says ``has_scene=False``: the model then runs without the scene (its
global scene condition is dropped, as in the unconditional branch of classifier-free guidance).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from scenemi.core.body import NUM_ANCHORS, BodyModel
from scenemi.errors import InputError
from scenemi.core.scene import Scene
from scenemi.core.skeleton import Skeleton

log = logging.getLogger("scenemi")

GRID_SHAPE = (24, 48, 48)       # (height z, forward y, lateral x)
GRID_CENTRES = ("first", "keys")  # where a window's grid is centred (ModelConfig.grid_centre)
VOXEL = 0.1                     # metres per cell
GRID_HALF_EXTENT = 2.4          # horizontal axes over [-2.4, 2.4] m
GRID_HEIGHT = 2.4               # z over [0, 2.4] m
OCC_RADIUS = 0.05               # surface within this distance of a cell centre -> occupied
OCC_EPS = 1e-4                  # slack so a surface exactly on a cell boundary is not marked
BPS_MAX = 1.0                   # offsets longer than this are rescaled to unit length
NO_SCENE_MESSAGE = "no scene geometry: the model runs without scene (global scene dropped, zero BPS)"


def grid_centres(lo, shape) -> np.ndarray:
    """(nz, ny, nx, 3) centres of ``VOXEL`` cells whose grid starts at the corner ``lo`` = (x, y, z),
    in ``[z, y, x]`` order."""
    nz, ny, nx = shape
    x = lo[0] + VOXEL * (np.arange(nx) + 0.5)
    y = lo[1] + VOXEL * (np.arange(ny) + 0.5)
    z = lo[2] + VOXEL * (np.arange(nz) + 0.5)
    Z, Y, X = np.meshgrid(z, y, x, indexing="ij")
    return np.stack([X, Y, Z], axis=-1)


def cell_centres(centre_xy=(0.0, 0.0)) -> np.ndarray:
    """(24, 48, 48, 3) canonical-frame centres of the grid cells, in the grid's ``[z, y, x]`` order."""
    return grid_centres(grid_corner(centre_xy), GRID_SHAPE)


def grid_corner(centre_xy=(0.0, 0.0)) -> np.ndarray:
    """(3,) the (x, y, z) corner of the occupancy grid centred horizontally on ``centre_xy``."""
    return np.array([centre_xy[0] - GRID_HALF_EXTENT, centre_xy[1] - GRID_HALF_EXTENT, 0.0])


def grid_centre_xy(pelvis_xy) -> np.ndarray:
    """(2,) float32: the centre of the bounding box of canonical pelvis positions ``pelvis_xy``
    (K, 2+), rounded to whole cells, so that the grid covers where the window goes and its cells
    stay on the lattice of the reference pelvis. The keys' pelvis at sampling time; in training the
    truth's over the window's real frames (the key masks are drawn per step, after the grid is
    cached), whose box the keys' spans approximately."""
    p = np.asarray(pelvis_xy, np.float64).reshape(-1, np.shape(pelvis_xy)[-1])[:, :2]
    c = 0.5 * (p.min(0) + p.max(0))
    return (np.round(c / VOXEL) * VOXEL).astype(np.float32)


def window_grid_centre(mode: str, pelvis_xy) -> np.ndarray:
    """(2,) float32: the grid centre of a window for a network whose ``grid_centre`` is ``mode``
    (one of :data:`GRID_CENTRES`): the origin for ``"first"``, :func:`grid_centre_xy` of
    ``pelvis_xy`` for ``"keys"``."""
    if mode not in GRID_CENTRES:
        raise ValueError(f"grid_centre must be one of {GRID_CENTRES}, got {mode!r}")
    return grid_centre_xy(pelvis_xy) if mode == "keys" else np.zeros(2, np.float32)


def _distance(scene: Scene, points: np.ndarray, signed: bool | None) -> np.ndarray:
    """Distance of world points to the scene: signed (negative inside) for SDF grids and meshes by
    default, unsigned for point clouds, which have no inside."""
    if signed is None:
        signed = scene.kind in ("sdf_grid", "mesh")
    return np.asarray(scene.sdf(points) if signed else scene.nearest(points)[1], np.float64)


_CENTRES = cell_centres().reshape(-1, 3)


def scene_has_geometry(scene: Scene | None) -> bool:
    return scene is not None and not scene.is_empty


def _check_transform(R, t):
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise InputError(None, f"canonical transform must be a finite (3,3) rotation and (3,) translation, "
                               f"got {R.shape} and {t.shape}")
    return R, t


def occupancy_grid(scene: Scene | None, R, t, signed: bool | None = None, centre_xy=None) -> np.ndarray:
    """The (24, 48, 48) uint8 occupancy grid of ``scene`` in the canonical frame ``p_c = R p_w + t``.

    ``signed``: use the signed distance (inside counts as occupied); default: True for SDF grids
    and meshes, False for point clouds (which have no inside). ``centre_xy``: the grid's
    horizontal centre in the canonical frame (default the origin, the paper's). An empty scene
    gives zeros.
    """
    R, t = _check_transform(R, t)
    if not scene_has_geometry(scene):
        return np.zeros(GRID_SHAPE, np.uint8)
    centres = _CENTRES if centre_xy is None else cell_centres(centre_xy).reshape(-1, 3)
    world = (centres - t) @ R                        # R^T (c - t), row-vector form
    occ = _distance(scene, world, signed) < OCC_RADIUS - OCC_EPS
    return occ.reshape(GRID_SHAPE).astype(np.uint8)


def bps_offsets(anchors_world: np.ndarray, scene: Scene | None, R) -> np.ndarray:
    """Offsets (..., 64, 3) from world anchor points to their nearest scene points, rotated into
    the canonical frame by ``R`` and rescaled to at most ``BPS_MAX``; zeros without a scene."""
    a = np.asarray(anchors_world, dtype=np.float64)
    if not scene_has_geometry(scene):
        return np.zeros(a.shape, np.float32)
    R = np.asarray(R, dtype=np.float64)
    flat = a.reshape(-1, 3)
    closest, _ = scene.nearest(flat)
    off = (closest - flat) @ R.T                     # a rigid map moves offsets by its rotation only
    n = np.linalg.norm(off, axis=1, keepdims=True)
    off = off / np.maximum(n / BPS_MAX, 1.0)
    return off.reshape(a.shape).astype(np.float32)


def bps_features(local_rotmats, transl, skeleton: Skeleton, key_mask, scene: Scene | None, R,
                 body: BodyModel | None = None) -> np.ndarray:
    """Keyframe-local BPS (N, 64, 3): offsets at the key frames of a world-frame window, zero elsewhere.

    ``local_rotmats`` (N, 22, 3, 3) and ``transl`` (N, 3) are world-frame poses (only the key
    frames are read); ``key_mask`` (N,) bool; ``R`` the canonical rotation of the window.
    """
    key_mask = np.asarray(key_mask, bool)
    N = key_mask.shape[0]
    out = np.zeros((N, NUM_ANCHORS, 3), np.float32)
    if not scene_has_geometry(scene) or not key_mask.any():
        return out
    body = BodyModel.load() if body is None else body
    idx = np.flatnonzero(key_mask)
    L = np.asarray(local_rotmats, dtype=np.float64)[idx]
    tr = np.asarray(transl, dtype=np.float64)[idx]
    anchors = body.anchor_points(L, tr, skeleton)            # (K, 64, 3) world
    out[idx] = bps_offsets(anchors, scene, R)
    return out


@dataclass
class SceneFeatures:
    occupancy: np.ndarray   # (24, 48, 48) uint8
    bps: np.ndarray         # (N, 64, 3) float32
    has_scene: bool


def window_scene_features(local_rotmats, transl, skeleton: Skeleton, key_mask, scene: Scene | None, R, t,
                          body: BodyModel | None = None, signed: bool | None = None,
                          warn: bool = True, centre_xy=None) -> SceneFeatures:
    """Both descriptors of one window; logs a warning when the scene has no geometry."""
    has = scene_has_geometry(scene)
    if not has and warn and scene is not None:
        log.warning(NO_SCENE_MESSAGE)
    occ = occupancy_grid(scene, R, t, signed=signed, centre_xy=centre_xy)
    bps = bps_features(local_rotmats, transl, skeleton, key_mask, scene, R, body)
    return SceneFeatures(occ, bps, has)


# ------------------------------------------------------------------ penetration (training loss)
def penetration_field(occupancy, margin_cells: int = 1, depth_cells: int = 5):
    """A penalty field (B, 24, 48, 48) in metres from occupancy grids (B, 24, 48, 48): 0 farther than
    ``margin_cells`` cells from any occupied cell, rising by one ``VOXEL`` per cell towards and into
    the geometry (``depth_cells`` deep), so that its trilinear interpolation has a gradient that
    points out of the furniture everywhere within that band.

    Built from binary dilations and erosions (3x3x3 max-pools, Chebyshev distance in cells): a
    cell ``c`` cells outside scores ``VOXEL (margin_cells - c + 1)``, an occupied cell ``d`` cells
    deep ``VOXEL (margin_cells + min(d, depth_cells))``. Cheap on a batch (a few ms on CPU), so it is
    computed per step rather than stored with every window.
    """
    import torch
    import torch.nn.functional as F

    o = torch.as_tensor(occupancy).float()[:, None]
    field = o.clone()
    d = o
    for _ in range(margin_cells):
        d = F.max_pool3d(d, 3, 1, 1)
        field = field + d
    e = o
    for _ in range(depth_cells - 1):
        e = 1.0 - F.max_pool3d(1.0 - e, 3, 1, 1)
        field = field + e
    return VOXEL * field[:, 0]


def sample_field(field, points, centre_xy=None):
    """Trilinear samples (B, P) of grids (B, 24, 48, 48) at canonical-frame points (B, P, 3); zero
    outside the grid. The grid's ``[z, y, x]`` order and cell centres are those of :func:`cell_centres`,
    centred on ``centre_xy`` (B, 2) (default the origin)."""
    import torch

    p = torch.as_tensor(points)
    lo = torch.tensor([-GRID_HALF_EXTENT, -GRID_HALF_EXTENT, 0.0], dtype=p.dtype, device=p.device)
    lo = lo.expand(field.shape[0], 3)
    if centre_xy is not None:
        c = torch.as_tensor(centre_xy, dtype=p.dtype, device=p.device)
        lo = lo + torch.cat([c, torch.zeros_like(c[:, :1])], 1)
    return sample_grid(field, p, lo, VOXEL)


def sample_grid(field, points, lo, voxel: float):
    """Trilinear samples (B, P) of grids (B, nz, ny, nx), indexed ``[z, y, x]``, whose cells of
    ``voxel`` metres start at the corners ``lo`` (B, 3) = (x, y, z), at points (B, P, 3); zero
    outside the grid."""
    import torch
    import torch.nn.functional as F

    p = torch.as_tensor(points)
    lo = torch.as_tensor(lo, dtype=p.dtype, device=p.device)[:, None]              # (B, 1, 3)
    nz, ny, nx = field.shape[1:]
    size = voxel * torch.tensor([nx, ny, nz], dtype=p.dtype, device=p.device)
    g = 2.0 * (p - lo) / size - 1.0                                                 # (x, y, z) -> (W, H, D)
    out = F.grid_sample(field[:, None].to(p.dtype), g[:, None, None], mode="bilinear", padding_mode="zeros",
                        align_corners=False)
    return out[:, 0, 0, 0]


#: the collision guidance's clearance grid: 0.1 m cells over 6.4 x 6.4 x 2.4 m around a window's
#: keys (wider than the network's 4.8 m grid, which a 4 s walk leaves: measured, the shortcut
#: objects that the body enters lie 2.4-3.2 m from the window's first pelvis)
CLEARANCE_SHAPE = (24, 64, 64)
CLEARANCE_MARGIN = 0.15         # a joint closer than this to a surface is penalised: the body reaches
                                # 10-15 cm beyond its joints (0.1 left half the collisions of a test walk)


def clearance_field(scene: Scene | None, R, t, centre_xy, margin: float = CLEARANCE_MARGIN):
    """The collision guidance's penalty grid in the canonical frame ``p_c = R p_w + t``:
    ``(field (24, 64, 64) float32, lo (3,))``, ``field = max(0, margin - d)`` with ``d`` the
    scene's signed distance (unsigned for point clouds) at the cell centres, over 6.4 m squares
    centred on ``centre_xy`` (canonical) and 0-2.4 m in height. Cells whose nearest surface is the
    floor (``d`` within 1 mm of the height) score 0: standing is not a collision. An empty scene
    gives zeros."""
    nz, ny, nx = CLEARANCE_SHAPE
    lo = np.array([centre_xy[0] - 0.5 * VOXEL * nx, centre_xy[1] - 0.5 * VOXEL * ny, 0.0])
    if not scene_has_geometry(scene):
        return np.zeros(CLEARANCE_SHAPE, np.float32), lo
    R, t = _check_transform(R, t)
    world = (grid_centres(lo, CLEARANCE_SHAPE).reshape(-1, 3) - t) @ R
    d = _distance(scene, world, None)
    floor = np.abs(d - world[:, 2]) < 1e-3
    f = np.where(floor, 0.0, np.maximum(0.0, margin - d))
    return f.reshape(CLEARANCE_SHAPE).astype(np.float32), lo
