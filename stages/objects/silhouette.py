"""The pinhole camera of the background plate and fast silhouettes of meshes.

A :class:`Camera` holds ``K`` and ``cam2world`` (OpenCV camera frame -> world, z up, floor z = 0)
and the image size; it projects world points, casts pixel rays and meets them with horizontal
planes (``z = const``: the floor, a table top) and with depths (metres along the camera z axis).

:func:`render_silhouette` draws a mesh's projection the fast way: every front-facing triangle
(normal toward the camera, so a closed solid's silhouette is complete with half of its triangles;
the test is the sign of the projected triangle's area, no 3D normals) is filled with
``cv2.fillConvexPoly`` in 1/8-pixel fixed point. A single ``cv2.fillPoly`` call over all triangles
would be faster but it fills by the even-odd rule, so overlapping triangles cancel; one
``fillConvexPoly`` per triangle costs about 1 us. Measured on this 2-core CPU (one thread): a
catalogue item decimated to 800 triangles (about 400 drawn) at 320x180, drawn and scored against a
mask, 0.59 ms median over the 46 items of the CC0 catalogue; the full 1,500-triangle item at
1280x720 without culling, 6 ms. OpenCV fills every pixel a polygon touches, so a silhouette is
about 0.6 px fatter than the true one all round: at 320 px a 1-2% bias in a fitted scale, which
the full-resolution ``mask_iou`` of the final pose does not have.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stages.geometry import scale_intrinsics

#: Points nearer to the camera than this (metres along its axis) are not projected.
NEAR_M = 0.05
#: Fixed-point bits of the triangle corners (1/8 px).
SHIFT = 3


@dataclass
class Camera:
    """Pinhole camera: ``K`` (3x3), ``cam2world`` (4x4), image ``width`` x ``height`` (pixels)."""

    K: np.ndarray
    cam2world: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        self.cam2world = np.asarray(self.cam2world, np.float64).reshape(4, 4)
        self.world2cam = np.linalg.inv(self.cam2world)
        self.Kinv = np.linalg.inv(self.K)
        self.width, self.height = int(self.width), int(self.height)

    @property
    def centre(self) -> np.ndarray:
        """The camera centre in the world."""
        return self.cam2world[:3, 3].copy()

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width), as numpy images have it."""
        return self.height, self.width

    def scaled(self, max_side: int) -> "Camera":
        """The same camera for the image resized so its longer side is at most ``max_side``."""
        f = min(1.0, float(max_side) / max(self.width, self.height))
        if f >= 1.0:
            return self
        w, h = max(1, round(self.width * f)), max(1, round(self.height * f))
        return Camera(scale_intrinsics(self.K, (self.width, self.height), (w, h)), self.cam2world, w, h)

    def to_camera(self, points) -> np.ndarray:
        """World points (..., 3) -> camera frame."""
        p = np.asarray(points, np.float64)
        return p @ self.world2cam[:3, :3].T + self.world2cam[:3, 3]

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixels (N, 2) (pixel centres at integers) and camera depth (N,)."""
        pc = self.to_camera(points)
        z = pc[..., 2]
        zs = np.where(z > NEAR_M, z, np.nan)
        uv = pc[..., :2] / zs[..., None] * np.diag(self.K)[:2] + self.K[:2, 2]
        uv[..., 0] += self.K[0, 1] * pc[..., 1] / zs
        return uv, z

    def rays(self, uv) -> np.ndarray:
        """World directions (N, 3) of the rays through pixels ``uv`` (N, 2), scaled so that one unit
        along a ray is one metre of camera depth."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        d = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ self.Kinv.T
        return d @ self.cam2world[:3, :3].T

    def from_depth(self, uv, depth) -> np.ndarray:
        """World points of pixels ``uv`` (N, 2) at camera depths ``depth`` (N,) (metres)."""
        return self.centre + self.rays(uv) * np.asarray(depth, np.float64).reshape(-1, 1)

    def on_plane(self, uv, z0: float = 0.0, max_depth: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
        """Where the rays of ``uv`` meet the horizontal plane ``z = z0``: world points (N, 3) and
        a validity mask (the plane in front of the camera, within ``max_depth`` of camera depth)."""
        d = self.rays(uv)
        c = self.centre
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z0 - c[2]) / d[:, 2]
        ok = np.isfinite(t) & (t > NEAR_M) & (t < max_depth)
        t = np.where(ok, t, 0.0)
        return c + d * t[:, None], ok

    def horizontal_forward(self) -> np.ndarray:
        """The camera's viewing direction projected on the floor (unit 2-vector)."""
        f = self.cam2world[:3, 2][:2]
        n = np.linalg.norm(f)
        return f / n if n > 1e-9 else np.array([0.0, 1.0])


def render_silhouette(cam: Camera, vertices_world, faces, *, cull: bool = True,
                      out: np.ndarray | None = None) -> np.ndarray:
    """(H, W) uint8 silhouette (1 = mesh) of a mesh given in world coordinates.

    ``cull``: draw only the front-facing triangles (right for closed, consistently wound solids;
    pass False for open or badly wound meshes). Triangles with a corner behind the camera are
    skipped (an object that reaches behind the camera loses those triangles). ``out``: an
    (H, W) uint8 buffer to draw into (zeroed first), saving an allocation per call.
    """
    H, W = cam.height, cam.width
    img = np.zeros((H, W), np.uint8) if out is None else out
    if out is not None:
        img.fill(0)
    faces = np.asarray(faces)
    if len(faces) == 0:
        return img
    pc = cam.to_camera(vertices_world)
    z = pc[:, 2]
    zi = 1.0 / np.maximum(z, NEAR_M)
    uv = pc[:, :2] * zi[:, None] * np.diag(cam.K)[:2] + cam.K[:2, 2]
    uv[:, 0] += cam.K[0, 1] * pc[:, 1] * zi
    tri = uv[faces]                                                  # (F, 3, 2)
    keep = (z[faces] > NEAR_M).all(1)
    if cull:
        # with every corner in front of the camera, the projected triangle's signed area has the
        # sign of the scalar triple product of its corners: negative = facing the camera (and
        # edge-on triangles, area 0, cover nothing)
        e1 = tri[:, 1] - tri[:, 0]
        e2 = tri[:, 2] - tri[:, 0]
        keep &= e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tri = tri[keep]
    if len(tri) == 0:
        return img
    if tri.min() < -1 or tri[..., 0].max() > W or tri[..., 1].max() > H:
        # only triangles that reach the image; far-off corners clipped (the fixed point would
        # overflow); a clipped triangle outside the image draws nothing visible
        lo, hi = tri.min(1), tri.max(1)
        vis = (hi[:, 0] >= -1) & (lo[:, 0] <= W) & (hi[:, 1] >= -1) & (lo[:, 1] <= H)
        tri = np.clip(tri[vis], -4 * max(W, H), 5 * max(W, H))
    pts = list(np.rint(tri * (1 << SHIFT)).astype(np.int32))
    fill = cv2.fillConvexPoly
    for p in pts:                      # see the module doc: fillPoly would cancel overlaps
        fill(img, p, 1, cv2.LINE_8, SHIFT)
    return img


def downscale_mask(mask: np.ndarray, shape: tuple[int, int], threshold: float = 0.5) -> np.ndarray:
    """A boolean mask resized to ``shape`` (H, W) by area averaging, then thresholded."""
    m = np.asarray(mask) > 0
    if m.shape == tuple(shape):
        return m
    a = cv2.resize(m.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return a >= threshold


def visible_iou(pred, mask, ignore=None) -> float:
    """IoU of two boolean images over the pixels not in ``ignore`` (occluded: not held against
    either). 0 when both are empty there."""
    p = np.asarray(pred, bool)
    m = np.asarray(mask, bool)
    if ignore is not None:
        keep = ~np.asarray(ignore, bool)
        p = p & keep
        m = m & keep
    union = np.count_nonzero(p | m)
    return float(np.count_nonzero(p & m)) / union if union else 0.0


def outline(mask: np.ndarray) -> list[np.ndarray]:
    """The outer contours of a mask (for the overlay)."""
    cnt, _ = cv2.findContours((np.asarray(mask) > 0).astype(np.uint8), cv2.RETR_EXTERNAL,
                              cv2.CHAIN_APPROX_SIMPLE)
    return list(cnt)
