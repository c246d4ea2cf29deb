"""Does a placed mesh explain the shading inside its mask? A tie-breaker for the silhouette search.

A silhouette often cannot tell an object's yaw: a bar stool seen from behind and the same stool
turned to face the camera cast nearly the same outline (on ``scene_side`` the refined IoU is
0.73-0.76 for yaws anywhere from 0 to 180 deg). The light on its faces can: the backrest's rear
and the seat's top lie at other angles to the light in the two poses.

:func:`shading_r2` casts the test pixels' rays at the placed mesh, takes the normal of the face
each ray meets first, and fits the plate's colour there, per channel, by the first-order
(Lambertian without attached shadows, distant light, constant albedo) shading model

    c(p) = a + b . n(p)

in least squares (4 unknowns a channel: an ambient term and a light vector scaled by the albedo,
as in the first-order spherical-harmonics lighting of inverse rendering). The score is the
fraction of the colour variance it explains (R^2, the mean over the channels with contrast). On
the stool: 0.40-0.53 in the true pose's basin, 0.18-0.19 for the flipped poses of nearly the same
IoU. Textured or many-coloured objects explain less in every pose; the search therefore only
lets it choose among fits whose silhouette scores are within ``SEARCH["shading_band"]`` of the
best (:func:`stages.objects.retrieval.retrieve`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .silhouette import Camera

#: The crop the test works on: its longer side at most this (pixels of a resized copy).
MAX_SIDE = 256
#: The mask is eroded by this (crop pixels) so that its outline's mixed pixels stay out.
ERODE_PX = 2
#: Fewer test pixels (covered by the mesh) than this: no verdict.
MIN_PX = 150
#: A channel whose variance inside the mask is under this (8-bit levels squared) has no contrast.
MIN_VAR = 4.0


@dataclass
class ShadingTarget:
    """The plate's colours at one object's test pixels, and the camera of their crop."""

    cam: Camera                 # the crop's camera (full-resolution intrinsics, shifted and resized)
    rows: np.ndarray            # (n,) test pixels in the crop
    cols: np.ndarray
    colours: np.ndarray         # (n, 3) float: the plate's colours there


def make_shading_target(cam: Camera, plate: np.ndarray, mask: np.ndarray, ignore: np.ndarray | None = None,
                        max_side: int = MAX_SIDE, erode_px: int = ERODE_PX) -> ShadingTarget | None:
    """The test pixels of one object (``mask`` on the full-resolution ``plate``, minus ``ignore``):
    the mask's bounding box, resized so its longer side is at most ``max_side``, the mask eroded.
    None when too few pixels are left."""
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return None
    H, W = mask.shape
    x0, y0 = max(0, int(xs.min()) - 2), max(0, int(ys.min()) - 2)
    x1, y1 = min(W, int(xs.max()) + 3), min(H, int(ys.max()) + 3)
    f = min(1.0, float(max_side) / max(x1 - x0, y1 - y0))
    w, h = max(1, round((x1 - x0) * f)), max(1, round((y1 - y0) * f))
    sx, sy = w / (x1 - x0), h / (y1 - y0)
    # pixel centres at integers: u' = (u - x0 + 0.5) * sx - 0.5
    S = np.array([[sx, 0.0, (0.5 - x0) * sx - 0.5], [0.0, sy, (0.5 - y0) * sy - 0.5], [0.0, 0.0, 1.0]])
    crop_cam = Camera(S @ cam.K, cam.cam2world, w, h)
    m = cv2.resize(mask[y0:y1, x0:x1].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    if ignore is not None:
        m &= ~cv2.resize(ignore[y0:y1, x0:x1].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    if erode_px > 0:
        m = cv2.erode(m.astype(np.uint8), np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8))
    rows, cols = np.nonzero(m)
    if len(rows) < MIN_PX:
        return None
    img = cv2.resize(plate[y0:y1, x0:x1], (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
    return ShadingTarget(crop_cam, rows, cols, img[rows, cols].reshape(len(rows), -1))


def visible_normals(cam: Camera, vertices_world: np.ndarray, faces: np.ndarray, rows: np.ndarray,
                    cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hit (n,) bool, unit normals (n, 3), world frame) of the mesh where the rays of the pixels
    (``rows``, ``cols``) of ``cam`` first meet it (open3d's ray casting: exact visibility, which a
    painter's order of large faces is not). Each normal is turned toward the camera, so the test
    does not depend on the mesh's winding or on seeing a face from behind."""
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices_world, np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    d = cam.rays(np.stack([cols, rows], axis=1).astype(np.float64))
    rays = np.concatenate([np.broadcast_to(cam.centre, d.shape), d], axis=1).astype(np.float32)
    ans = rc.cast_rays(o3d.core.Tensor(rays))
    hit = np.isfinite(ans["t_hit"].numpy())
    n = ans["primitive_normals"].numpy().astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    n[(n * d).sum(axis=1) > 0] *= -1.0
    return hit, n


def shading_r2(target: ShadingTarget, vertices_world: np.ndarray, faces: np.ndarray) -> float | None:
    """The fraction of the colour variance at the test pixels that the first-order shading of the
    mesh's normals explains (see the module doc); None when the mesh covers under ``MIN_PX`` of
    them or no channel has contrast."""
    hit, n = visible_normals(target.cam, vertices_world, faces, target.rows, target.cols)
    if hit.sum() < MIN_PX:
        return None
    A = np.concatenate([np.ones((int(hit.sum()), 1)), n[hit]], axis=1)
    Y = target.colours[hit]
    var = Y.var(axis=0)
    use = var > MIN_VAR
    if not use.any():
        return None
    coef, *_ = np.linalg.lstsq(A, Y[:, use], rcond=None)
    res = Y[:, use] - A @ coef
    return float(np.mean(1.0 - res.var(axis=0) / var[use]))
