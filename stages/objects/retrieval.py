"""Catalogue retrieval and alignment by silhouette fitting (the Mask2CAD / ROCA idea, without
their learned embeddings: every candidate mesh is placed and its projection compared with the
detector's mask).

For one detected object the search fits, per candidate :class:`~.shapes.Shape`, a pose on the
floor: yaw about the vertical, a uniform scale (bounded, ``scale_bounds`` around the catalogue
size) and the floor position (x, y); the object stands on ``z = base_z`` (the floor). It
maximises

    score = IoU(projection, mask | visible pixels) - collision_weight * collision

where the IoU leaves out the pixels the person (or a nearer object) hides (a projection may
extend under them) and ``collision`` is the fraction of the object's volume inside the body's
swept volume (:class:`~.shapes.FreeSpace`). Steps:

1. **Contact and box.** The mask's lowest pixels (the columns reaching within 10% of its bottom,
   where nothing hides what is under them) are cast onto the floor plane: the near edge of the
   footprint. Where the bottom is hidden, the depth map's median point of the mask does instead.
   The sides of the mask's bounding box that touch the image border or a hidden region are not
   trusted.
2. **Coarse yaw grid.** For each of ``yaw_steps`` yaws, x, y and the scale are solved so the
   projected bounding box (from the convex hull's vertices alone: no drawing) meets the trusted
   sides of the mask's box (a few Levenberg-Marquardt steps, a weak prior pulls the scale to the
   catalogue's); then one silhouette is drawn and scored.
3. **Refinement.** The best (shape, yaw) pairs (the ``refine_top`` best shapes, each with its
   ``refine_yaws`` = 8 best yaws at least ``refine_yaw_gap_deg`` = 40 degrees apart, so about one
   start per eighth of the turn) are refined by a pattern search over (yaw, x, y, log scale) on
   the drawn silhouettes, halving the steps until they are small. The coarse grid's one
   silhouette per yaw hardly predicts where a refinement ends: on the rendered rooms the refined
   optimum often grew from a yaw that ranked fifth or lower, and with only the two best yaws
   refined the search missed its own objective's best pose (``scene_room``'s chair 0.22 m from
   its true centre instead of 0.03, ``scene_side``'s desk 6.7 deg turned instead of 1.1).
4. **Shading.** With the plate in the target, the refined fits within ``shading_band`` of the
   best score are told apart by how well their normals explain the colours in the mask
   (:mod:`.shading`, :func:`shading_choice`): a silhouette often cannot tell a seat seen from
   behind from the same seat facing the camera.

All silhouettes are drawn on the image scaled to ``max_side`` pixels (default 320), with each
shape decimated to at most 800 triangles (:meth:`~.shapes.Shape.search_mesh`); the final pose's
``mask_iou`` is measured at full resolution with the full mesh by the stage. Cost (this 2-core CPU,
one thread, the 46-item CC0 catalogue, 1280x720 frames): 0.6 ms a scored silhouette, 0.9 ms a box
fit; on the rendered rooms a seat (chair / armchair / sofa / stool / bench candidates) 2,500-2,900
silhouettes and 2.9-4.6 s, a table 2,300-2,500 and 2.0-2.5 s (with two yaws refined: 1,050-1,100
and 2.0-3.5 s, 650-700 and 0.8-1.1 s).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .shading import ShadingTarget, make_shading_target, shading_r2
from .shapes import FreeSpace, Shape
from .silhouette import Camera, downscale_mask, render_silhouette

#: Detector labels -> catalogue kinds (our category names and the COCO / Objectron spellings).
LABEL_TO_KIND = {
    "chair": "chair", "armchair": "armchair", "sofa": "sofa", "couch": "sofa", "stool": "stool",
    "bench": "bench", "table": "table", "dining table": "table", "dining_table": "table",
    "coffee table": "table", "desk": "desk", "bed": "bed", "storage": "storage", "shelf": "storage",
    "bookcase": "storage", "cabinet": "storage", "cupboard": "storage", "wardrobe": "storage",
    "toilet": "toilet",
}
#: Kinds searched for each kind (the first is the detector's; the others are near enough that a
#: detector confuses them).
# every seat is near every other: the detectors cannot tell them apart (Objectron's OpenImages
# classes have no sofa, and it calls a sofa "Chair"), the silhouette can
_SEATS = ("chair", "armchair", "sofa", "stool", "bench")
NEAR_KINDS = {
    **{k: (k,) + tuple(x for x in _SEATS if x != k) for k in _SEATS},
    "table": ("table", "desk"), "desk": ("desk", "table"),
    "bed": ("bed",), "storage": ("storage",), "toilet": ("toilet",),
}

#: The kind of an object no detector named: every kind of the catalogue is searched, none preferred.
ANY_KIND = "any"

SEARCH = {
    "yaw_steps": 24,            # coarse yaw grid
    "scale_bounds": (0.7, 1.4),  # uniform scale around the shape's own size
    "collision_weight": 1.0,    # score penalty per unit fraction of the volume in the body
    "near_kind_penalty": 0.03,  # score penalty of a near kind (not the detector's)
    "refine_top": 3,            # shapes refined after the coarse grid
    "refine_yaws": 8,           # yaws of each refined shape refined (the coarse grid's best, spread out)
    "refine_yaw_gap_deg": 40.0,  # ... at least this far apart
    "max_refine_evals": 120,    # silhouettes per refinement at most
    "max_side": 320,            # longest side of the search image
    "scale_prior": 0.1,         # weight of log(scale) in the box fit (pulls to the catalogue size)
    "max_candidates": 24,       # shapes of the candidate kinds tried at most (the detector's kind first)
    "shading_band": 0.02,       # refined fits this close to the best score are told apart by shading,
    "shading_min_r2": 0.3,      # ... when the other explains at least this much of the colours' variance
    "shading_margin": 0.1,      # ... and this much more than the silhouette's best
}


def catalogue_kind(label: str | None) -> str | None:
    """The catalogue kind of a detector label (``couch`` -> ``sofa``), or None (no catalogue mesh)."""
    if not label:
        return None
    return LABEL_TO_KIND.get(str(label).strip().lower())


def pose_matrix(yaw: float, x: float, y: float, z: float = 0.0) -> np.ndarray:
    """Object frame -> world: a turn by ``yaw`` (radians) about z, then the translation."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def place(vertices: np.ndarray, params, base_z: float = 0.0) -> np.ndarray:
    """Object-frame vertices -> world for ``params`` = (yaw, x, y, log scale)."""
    yaw, x, y, ls = params
    c, s = math.cos(yaw), math.sin(yaw)
    k = math.exp(ls)
    R = np.array([[c * k, -s * k, 0.0], [s * k, c * k, 0.0], [0.0, 0.0, k]])
    return vertices @ R.T + np.array([x, y, base_z])


# ----------------------------------------------------------------------------------------------
# The target: one object's mask, what hides it, the contact
# ----------------------------------------------------------------------------------------------

@dataclass
class Target:
    """One object's silhouette problem at search resolution (see :func:`make_target`)."""

    cam: Camera                      # the search-resolution camera
    mask: np.ndarray                 # (h, w) bool
    keep: np.ndarray                 # (h, w) bool: pixels not hidden (IoU is counted on these)
    box: np.ndarray                  # mask bounding box (u0, u1, v0, v1), pixel edges
    trusted: np.ndarray              # (4,) bool: which of the box's sides to fit
    contact: np.ndarray              # (2,) floor point at the mask's near (bottom) edge
    contact_method: str
    base_z: float = 0.0
    free: FreeSpace | None = None
    collision_weight: float = 1.0
    yaw_prior: tuple[float, float] | None = None   # (yaw rad, weight): a soft pull (Objectron's chair box)
    shading: ShadingTarget | None = None           # the plate's colours in the mask (:mod:`.shading`)
    evals: int = 0
    _mask_keep: np.ndarray = field(default=None, repr=False)
    _buf: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        self._mask_keep = self.mask & self.keep
        self._buf = np.zeros(self.mask.shape, np.uint8)
        self.mask_area = int(self._mask_keep.sum())

    def iou(self, sil: np.ndarray) -> float:
        """Visible IoU of a drawn silhouette (uint8 0/1) with the mask."""
        p = sil.view(bool)
        inter = np.count_nonzero(p & self._mask_keep)
        union = np.count_nonzero((p & self.keep) | self._mask_keep)
        return inter / union if union else 0.0


def _sides_trusted(mask: np.ndarray, blocked: np.ndarray, box_idx, band: int = 2, frac: float = 0.1):
    """Which sides (left, right, top, bottom) of the mask's box are its own outline, not a cut by
    the image border or a hidden region (``blocked``, dilated)."""
    c0, c1, r0, r1 = box_idx
    out = []
    for sl in ((np.s_[:, c0:c0 + band + 1]), (np.s_[:, max(c1 - band, 0):c1 + 1]),
               (np.s_[r0:r0 + band + 1, :]), (np.s_[max(r1 - band, 0):r1 + 1, :])):
        m = mask[sl]
        n = np.count_nonzero(m)
        out.append(n > 0 and np.count_nonzero(m & blocked[sl]) <= frac * n)
    return np.array(out, bool)


def blocked_pixels(mask_shape, ignore: np.ndarray | None, radius: int) -> np.ndarray:
    """The hidden pixels grown by ``radius`` plus a ``radius``-wide frame at the image border."""
    import cv2

    h, w = mask_shape
    b = np.zeros((h, w), np.uint8) if ignore is None else ignore.astype(np.uint8)
    if radius > 0 and b.any():
        b = cv2.dilate(b, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)))
    b = b.astype(bool)
    r = max(radius, 1)
    b[:r], b[-r:], b[:, :r], b[:, -r:] = True, True, True, True
    return b


def contact_points(cam: Camera, mask: np.ndarray, blocked: np.ndarray | None = None, base_z: float = 0.0,
                   band: float = 0.1, min_free: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """The mask's floor contact: for each column, its lowest pixel, kept where it lies within
    ``band`` of the mask's height above the mask's bottom (a chair's leg tips, not the underside
    of its seat) and nothing hides the pixel below it (``blocked``); cast onto ``z = base_z``.

    Returns (points (N, 3) world, pixels (N, 2)); empty when the bottom is hidden or cut by the
    border (fewer than ``min_free`` of those columns free) or above the horizon."""
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    h = mask.shape[0]
    bottom = np.full(mask.shape[1], -1)
    np.maximum.at(bottom, cols, rows)
    c = np.flatnonzero(bottom >= 0)
    b = bottom[c]
    r0, r1 = rows.min(), rows.max()
    near = b >= r1 - max(1.0, band * (r1 - r0 + 1))
    if blocked is not None:
        below = np.minimum(b + 1, h - 1)
        free = ~blocked[below, c]
        # mostly hidden or cut by the border: the few columns that show through are not the contact
        if np.count_nonzero(near & free) < min_free * np.count_nonzero(near):
            return np.zeros((0, 3)), np.zeros((0, 2))
        near &= free
    c, b = c[near], b[near]
    if len(c) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    uv = np.stack([c, b + 0.5], 1).astype(float)        # the pixel's lower edge touches the floor
    pts, ok = cam.on_plane(uv, base_z)
    return pts[ok], uv[ok]


def depth_centroid(cam: Camera, mask: np.ndarray, depth: np.ndarray | None) -> np.ndarray | None:
    """Median world point of the mask's pixels with a depth (None when none has one)."""
    if depth is None:
        return None
    rows, cols = np.nonzero(mask & np.isfinite(depth) & (depth > 0))
    if len(rows) < 5:
        return None
    P = cam.from_depth(np.stack([cols, rows], 1), depth[rows, cols])
    return np.median(P, 0)


def make_target(cam_full: Camera, mask_full: np.ndarray, ignore_full: np.ndarray | None = None,
                depth: np.ndarray | None = None, free: FreeSpace | None = None, *, base_z: float = 0.0,
                max_side: int = SEARCH["max_side"], collision_weight: float = SEARCH["collision_weight"],
                plate: np.ndarray | None = None) -> Target:
    """The search-resolution :class:`Target` of one object: its mask and visible pixels scaled
    down, the trusted sides of its box and its floor contact (see the module doc); with the
    full-resolution ``plate`` (BGR) also its shading test pixels.

    Raises ValueError when the mask is empty or its contact can be found neither on the floor
    nor in the depth map."""
    cam = cam_full.scaled(max_side)
    mask = downscale_mask(mask_full, cam.shape)
    ign = None if ignore_full is None else downscale_mask(ignore_full, cam.shape, 0.25) & ~mask
    if not mask.any():
        raise ValueError("empty mask at the search resolution")
    rows, cols = np.nonzero(mask)
    box_idx = (cols.min(), cols.max(), rows.min(), rows.max())
    blocked = blocked_pixels(cam.shape, ign, 2)
    trusted = _sides_trusted(mask, blocked, box_idx)
    box = np.array([box_idx[0] - 0.5, box_idx[1] + 0.5, box_idx[2] - 0.5, box_idx[3] + 0.5])
    method = "floor_contact"
    pts = np.zeros((0, 3))
    if trusted[3]:
        pts, _ = contact_points(cam, mask, blocked, base_z)
    if len(pts):
        contact = np.median(pts[:, :2], 0)
    else:
        full_depth = depth
        if depth is not None and depth.shape != mask_full.shape:
            full_depth = None
        c = depth_centroid(cam_full, mask_full > 0, full_depth)
        if c is not None:
            contact, method = c[:2], "depth"
        else:
            pts, _ = contact_points(cam, mask, None, base_z)        # the bottom, hidden or not
            if not len(pts):
                raise ValueError("the mask's bottom is above the horizon and it has no depth")
            contact, method = np.median(pts[:, :2], 0), "floor_contact_untrusted"
    keep = np.ones(cam.shape, bool) if ign is None else ~ign
    shading = None
    if plate is not None and plate.shape[:2] == mask_full.shape:
        # the plate is inpainted where the person or a nearer object hid it: not its colours
        shading = make_shading_target(cam_full, plate, mask_full > 0, None if ignore_full is None else ignore_full > 0)
    return Target(cam, mask, keep, box, trusted, np.asarray(contact, float), method, float(base_z), free,
                  float(collision_weight), shading=shading)


# ----------------------------------------------------------------------------------------------
# Scoring, the box fit, the refinement
# ----------------------------------------------------------------------------------------------

@dataclass
class Fit:
    """The best pose of one shape: ``params`` = (yaw, x, y, log scale) and its scores."""

    shape: Shape
    params: np.ndarray
    score: float
    iou: float
    collision: float
    evals: int = 0
    seconds: float = 0.0
    penalty: float = 0.0            # the near-kind penalty in ``score``
    shading: dict | None = None     # the shading tie-break: its R^2 and the silhouette-best's (see retrieve)

    @property
    def yaw(self) -> float:
        """Yaw (radians) of the object frame about the world z axis."""
        return float(self.params[0])

    @property
    def scale(self) -> float:
        """Uniform scale relative to the shape's own size."""
        return float(math.exp(self.params[3]))


def evaluate(target: Target, shape: Shape, params) -> tuple[float, float, float]:
    """(score, iou, collision) of ``shape`` at ``params`` (one silhouette drawn)."""
    V, F, cull = shape.search_mesh()
    sil = render_silhouette(target.cam, place(V, params, target.base_z), F, cull=cull, out=target._buf)
    target.evals += 1
    iou = target.iou(sil)
    col = collision(target, shape, params)
    score = iou - target.collision_weight * col
    if target.yaw_prior is not None:
        # soft: front and back silhouettes differ by only 0.02-0.05 IoU, and the prior itself can
        # be turned front to back (chairs seen from behind), so it only tips near-ties
        yaw0, w = target.yaw_prior
        score -= w * (1.0 - math.cos(params[0] - yaw0)) / 2.0
    return score, iou, col


def collision(target: Target, shape: Shape, params) -> float:
    """Fraction of the shape's volume inside the body's swept volume (0 without a motion)."""
    fs = target.free
    if fs is None or target.collision_weight <= 0:
        return 0.0
    # the volume samples are only built for shapes that come near the body at all
    hull = place(shape.hull_vertices(), params, target.base_z)
    lo, hi = hull.min(0), hull.max(0)
    flo, fhi = fs.origin, fs.origin + fs.shape * fs.voxel
    if (hi < flo).any() or (lo > fhi).any():
        return 0.0
    return fs.fraction_inside(place(shape.interior(), params, target.base_z))


def _boxes(target: Target, hull: np.ndarray, yaw: float, Q: np.ndarray) -> np.ndarray:
    """Projected bounding boxes (k, 4) of the hull for k parameter rows (x, y, log scale) at one
    yaw, in one vectorised projection; NaN rows where a corner is behind the camera."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = hull @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])        # (N, 3) turned
    k = np.exp(Q[:, 2])
    P = rot[None] * k[:, None, None]
    P[..., 0] += Q[:, 0, None]
    P[..., 1] += Q[:, 1, None]
    P[..., 2] += target.base_z
    uv, z = target.cam.project(P.reshape(-1, 3))
    uv = uv.reshape(len(Q), -1, 2)
    out = np.stack([uv[..., 0].min(1), uv[..., 0].max(1), uv[..., 1].min(1), uv[..., 1].max(1)], 1)
    return out          # NaN propagates from points behind the camera


def fit_box(target: Target, shape: Shape, yaw: float, ls0: float = 0.0, ls_bounds=(math.log(0.7), math.log(1.4)),
            iters: int = 6, scale_prior: float = SEARCH["scale_prior"]) -> np.ndarray:
    """(yaw, x, y, log scale) whose projected bounding box best meets the trusted sides of the
    mask's box at this ``yaw`` (Levenberg-Marquardt on x, y, log scale; forward-difference
    Jacobian, the base point and its three steps projected together)."""
    hull = shape.hull_vertices()
    cam = target.cam
    # start: the footprint's near edge on the contact point, i.e. the centre half its extent behind
    fwd = target.contact - cam.centre[:2]
    n = np.linalg.norm(fwd)
    fwd = fwd / n if n > 1e-6 else cam.horizontal_forward()
    c, s = math.cos(yaw), math.sin(yaw)
    foot = hull[:, :2] @ np.array([[c, s], [-s, c]]) * math.exp(ls0)
    back = -float((foot @ fwd).min())
    p = np.array([target.contact[0] + fwd[0] * back, target.contact[1] + fwd[1] * back, ls0])
    ref = max(target.box[1] - target.box[0], target.box[3] - target.box[2], 1.0)
    tr = target.trusted
    h = 0.01
    steps = np.eye(3) * h

    def resid(Q):
        """Residuals (k, m) of k parameter rows: trusted box sides (in box sizes) + the scale prior."""
        b = _boxes(target, hull, yaw, Q)
        r = ((b - target.box) / ref)[:, tr]
        return np.concatenate([r, scale_prior * (Q[:, 2:3] - ls0)], 1)

    R0 = resid(np.vstack([p, p + steps]))
    if not np.isfinite(R0).all():
        return np.array([yaw, p[0], p[1], p[2]])
    lam = 1e-2
    for _ in range(iters):
        r = R0[0]
        J = (R0[1:] - r).T / h                                         # (m, 3)
        A = J.T @ J
        g = J.T @ r
        D = np.diag(np.diag(A) + 1e-9)
        # three damping levels tried at once; the best that improves is taken
        lams = lam * np.array([1.0, 10.0, 100.0])
        try:
            dps = np.stack([-np.linalg.solve(A + l * D, g) for l in lams])
        except np.linalg.LinAlgError:
            break
        Q = p + dps
        Q[:, 2] = np.clip(Q[:, 2], ls_bounds[0], ls_bounds[1])
        RQ = resid(Q)
        cost = np.where(np.isfinite(RQ).all(1), (RQ ** 2).sum(1), np.inf)
        i = int(np.argmin(cost))
        if not cost[i] < r @ r:
            break
        step = Q[i] - p
        p, lam = Q[i], lams[i] * 0.3
        if np.abs(step).max() < 1e-4:
            break
        R0 = resid(np.vstack([p, p + steps]))
        if not np.isfinite(R0).all():
            break
    return np.array([yaw, p[0], p[1], p[2]])


def refine(target: Target, shape: Shape, params, ls_bounds=(math.log(0.7), math.log(1.4)),
           max_evals: int = SEARCH["max_refine_evals"], first: tuple | None = None) -> tuple[np.ndarray, tuple]:
    """Pattern search over (yaw, x, y, log scale) from ``params`` on the drawn silhouettes:
    try each coordinate up and down, keep what improves, halve the steps when nothing does.
    Returns (params, (score, iou, collision))."""
    p = np.asarray(params, float).copy()
    best = first or evaluate(target, shape, p)
    dist = float(np.linalg.norm(p[1:3] - target.cam.centre[:2]))
    step = np.array([math.radians(7.5), 0.02 * max(dist, 1.0), 0.02 * max(dist, 1.0), 0.05])
    tiny = np.array([math.radians(0.5), 0.003, 0.003, 0.003])
    n = 0
    while n < max_evals and (step > tiny).any():
        moved = False
        for k in range(4):
            if step[k] <= tiny[k]:
                continue
            for sgn in (1.0, -1.0):
                q = p.copy()
                q[k] += sgn * step[k]
                if k == 3:
                    q[3] = min(max(q[3], ls_bounds[0]), ls_bounds[1])
                    if q[3] == p[3]:
                        continue
                val = evaluate(target, shape, q)
                n += 1
                if val[0] > best[0] + 1e-6:
                    p, best, moved = q, val, True
                    break
            if n >= max_evals:
                break
        if not moved:
            step = step / 2
    p[0] = (p[0] + math.pi) % (2 * math.pi) - math.pi
    return p, best


def coarse(target: Target, shape: Shape, yaw_steps: int = SEARCH["yaw_steps"], ls0: float = 0.0,
           ls_bounds=(math.log(0.7), math.log(1.4))) -> list[tuple[tuple, np.ndarray]]:
    """The coarse yaw grid of one shape: for each yaw, the box fit and one scored silhouette.
    Returns [((score, iou, collision), params)], best first."""
    out = []
    for yaw in np.arange(yaw_steps) * (2 * math.pi / yaw_steps):
        p = fit_box(target, shape, float(yaw), ls0, ls_bounds)
        out.append((evaluate(target, shape, p), p))
    out.sort(key=lambda t: -t[0][0])
    return out


def _distinct_yaws(ranked, k: int = 2, min_deg: float = 30.0):
    """The best ``k`` coarse results whose yaws are at least ``min_deg`` apart."""
    out = []
    for val, p in ranked:
        if all(abs((p[0] - q[0] + math.pi) % (2 * math.pi) - math.pi) >= math.radians(min_deg) for _, q in out):
            out.append((val, p))
        if len(out) == k:
            break
    return out


def align(target: Target, shape: Shape, *, yaw_steps: int = SEARCH["yaw_steps"],
          scale_bounds=SEARCH["scale_bounds"], ls0: float = 0.0, yaws_refined: int = SEARCH["refine_yaws"],
          max_refine_evals: int = SEARCH["max_refine_evals"]) -> Fit:
    """The best pose of one shape (an external generator's mesh): the coarse yaw grid, the
    refinement of its best yaws, the shading tie-break among them (:func:`shading_choice`)."""
    t0, e0 = time.perf_counter(), target.evals
    lb = (math.log(scale_bounds[0]), math.log(scale_bounds[1]))
    ranked = coarse(target, shape, yaw_steps, ls0, lb)
    best = shading_choice(target, _refine_starts(target, shape, ranked, lb, yaws_refined, max_refine_evals))
    best.evals, best.seconds = target.evals - e0, time.perf_counter() - t0
    return best


def _refine_starts(target, shape, ranked, lb, yaws_refined, max_evals,
                   gap_deg: float = SEARCH["refine_yaw_gap_deg"]) -> list[Fit]:
    """One refined :class:`Fit` from each of the ``yaws_refined`` spread-out best coarse yaws."""
    out = []
    for val, p in _distinct_yaws(ranked, yaws_refined, gap_deg):
        q, (score, iou, col) = refine(target, shape, p, lb, max_evals, first=val)
        out.append(Fit(shape, q, score, iou, col))
    return out


def shading_choice(target: Target, fits: list[Fit], band: float = SEARCH["shading_band"],
                   min_r2: float = SEARCH["shading_min_r2"], margin: float = SEARCH["shading_margin"]) -> Fit:
    """The best-scoring fit, unless another within ``band`` of its score explains the shading in the
    mask (:func:`.shading.shading_r2`) at least ``min_r2`` and ``margin`` better. A low R^2 says the
    first-order model does not explain the object's colours (a texture, cast shadows): then it
    does not decide (on the default-stature rooms an armchair at 0.17 against 0.12 would have
    turned 34 deg the wrong way). The returned fit's ``shading`` records both R^2."""
    best = max(fits, key=lambda f: f.score)
    if target.shading is None or band <= 0:
        return best
    near = [f for f in fits if f.score >= best.score - band]
    if len(near) < 2:
        return best
    r2 = {}
    for f in near:
        V, F, _ = f.shape.search_mesh()
        r2[id(f)] = shading_r2(target.shading, place(V, f.params, target.base_z), F)
    scored = [f for f in near if r2[id(f)] is not None]
    if not scored or r2[id(best)] is None:
        return best
    top = max(scored, key=lambda f: r2[id(f)])
    pick = top if r2[id(top)] >= max(min_r2, r2[id(best)] + margin) else best
    pick.shading = {"r2": round(r2[id(pick)], 4), "r2_silhouette_best": round(r2[id(best)], 4),
                    "r2_max": round(r2[id(top)], 4), "candidates": len(near), "changed": pick is not best,
                    "silhouette_best_yaw_deg": round(math.degrees(best.yaw), 2)}
    return pick


def _size_order(shapes, kinds, target: Target) -> list:
    """Candidates of the wanted kinds, the detector's kind first (stable), at most as listed."""
    rank = {k: i for i, k in enumerate(kinds)}
    return sorted((s for s in shapes if s.kind in rank), key=lambda s: rank[s.kind])


def retrieve(target: Target, shapes, kind: str, *, yaw_steps: int = SEARCH["yaw_steps"],
             scale_bounds=SEARCH["scale_bounds"], refine_top: int = SEARCH["refine_top"],
             near_kind_penalty: float = SEARCH["near_kind_penalty"],
             max_candidates: int = SEARCH["max_candidates"],
             max_refine_evals: int = SEARCH["max_refine_evals"]) -> tuple[Fit | None, list[dict]]:
    """The best catalogue shape and pose for an object of ``kind`` (see the module doc).

    ``shapes``: every catalogue :class:`Shape`; those of ``NEAR_KINDS[kind]`` are tried (a near
    kind's score is lowered by ``near_kind_penalty``), or all of them for :data:`ANY_KIND`
    (``max_candidates`` does not cut them).
    Among the refined fits within ``SEARCH["shading_band"]`` of the best score, the one whose
    normals best explain the shading in the mask wins (:func:`shading_choice`; only with a plate in
    the target). Returns (best :class:`Fit` or None when no shape is of those kinds, a ranking of
    the coarse stage: ``[{id, kind, score}]``)."""
    if kind == ANY_KIND:        # the kind is what is sought: every shape, none preferred
        cands, preferred = list(shapes), None
    else:
        kinds = NEAR_KINDS.get(kind, (kind,))
        cands, preferred = _size_order(shapes, kinds, target)[:max_candidates], kinds[0]
    if not cands:
        return None, []
    t0, e0 = time.perf_counter(), target.evals
    lb = (math.log(scale_bounds[0]), math.log(scale_bounds[1]))
    coarse_res = []
    for s in cands:
        pen = 0.0 if preferred is None or s.kind == preferred else near_kind_penalty
        ranked = coarse(target, s, yaw_steps, 0.0, lb)
        coarse_res.append((ranked[0][0][0] - pen, pen, s, ranked))
    coarse_res.sort(key=lambda t: -t[0])
    fits = []
    for _, pen, s, ranked in coarse_res[:max(1, refine_top)]:
        for f in _refine_starts(target, s, ranked, lb, SEARCH["refine_yaws"], max_refine_evals,
                                SEARCH["refine_yaw_gap_deg"]):
            f.penalty = pen
            f.score -= pen
            fits.append(f)
    best = shading_choice(target, fits)
    best.evals = target.evals - e0
    best.seconds = time.perf_counter() - t0
    ranking = [{"id": s.id, "kind": s.kind, "score": round(float(sc), 4)} for sc, _, s, _ in coarse_res]
    return best, ranking
