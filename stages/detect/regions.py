"""Class-agnostic objects of a background plate: the floor grown from where the feet touched it,
and the non-floor regions whose lower edge meets the floor.

Why not rest on a detector: the learned detectors that ship here miss most of what a person
interacts with in a real room (on the HuMoR studio clip CenterNet finds a speaker and a box, as
"suitcase", and misses the ladder, the tripod and the panel). Geometry finds them without a
class: whatever stands on the floor interrupts it.

1. **Floor geometry.** Every pixel's ray is cut with the world's floor z = 0 (camera.json's
   cam2world): its depth if it were floor, and the horizon (rays that never meet it, or beyond
   ``MAX_FLOOR_M``) as sure background.
2. **Floor seeds.** The raw motion's foot joints where they stand (low and slow) are put on the
   floor (x, y, 0) and projected: in the background plate those pixels show the floor itself.
3. **Floor mask.** Region growing over superpixels from the seeds: a superpixel joins when its
   colour is close to the floor superpixel it touches, so lighting that changes gradually over
   the floor passes and an object's outline stops it. A tight pass finds the floor's far edge
   (step 4), a looser one then takes the rest of the floor below that edge only.
4. **Where the floor ends.** Per image column the floor's topmost pixel; the floor's far edge
   (where it meets a wall) is the robust upper envelope of those, fitted as up to two lines
   (a room corner). Columns whose floor stops below that edge are occluded by something standing.
5. **Object regions.** The non-floor pixels below the far edge (connected components, cleaned,
   large enough), i.e. the parts of things that hide the floor; each is grown upwards by GrabCut
   in a box above it (the region is sure foreground, the floor sure background), so a speaker
   keeps its top although the wall behind it is not floor either.

6. **Floor lines through a region** (:func:`floor_lines_test`). A dark patch of a textured floor
   (a leaf shadow, a stain) stops the colour growth like an object, but the floor's own straight
   lines (tile joints, a checkerboard's edges, planks) run on through it, while an object hides
   them: a region whose inner segments mostly continue segments of the floor mask, within
   ``FLOOR_LINE_TOL_PX`` and ``FLOOR_LINE_TOL_DEG``, is floor. A region with too few inner
   segments to tell is kept.

All the work is on a copy of the plate scaled to ``WORK_SIDE`` pixels on its longer side; masks
come back at full size.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

WORK_SIDE = 640            # longer side of the working copy (pixels)
MAX_FLOOR_M = 20.0         # floor farther than this along the ray counts as horizon
FLOOR_REACH_FACTOR = 2.0   # the floor mask stops this many times the farthest foot contact's
FLOOR_REACH_MARGIN_M = 1.0  # distance from the camera, plus this (horizontally)
SEED_RADIUS_FRAC = 0.012   # seed disc radius, fraction of the working image's longer side
FOOT_CONTACT_Z_M = 0.08    # a foot joint this close to its lowest ...
FOOT_CONTACT_SPEED = 0.35  # ... and this slow (m/s) stands on the floor
SUPERPIXEL_FRAC = 0.015   # superpixel size, fraction of the working image's longer side
SEED_COLOUR_DELTA = 6.0    # ... or its colour within this of a seed superpixel's (patterned floors)
SEED_HUE_DELTA = 7.0       # a floor superpixel's (a, b) is within this of some seed superpixel's
GROW_DELTA = (6.0, 12.0)    # Lab distance (L halved) between touching floor superpixels: tight, loose pass
SPLIT_DELTA = 25.0         # Lab distance across which a candidate region is cut in two
MIN_REGION_FRAC = 0.0015   # object regions smaller than this fraction of the image are dropped
EDGE_TOLERANCE_FRAC = 0.012  # a column's floor must stop this far below the far edge to count
GROW_UP_FACTOR = 1.5       # an object's box grows upwards by this much of its region's height
FLOOR_LINE_MIN_FRAC = 0.015  # the floor-lines test's segments: at least this fraction of the diagonal
FLOOR_LINE_ON_FLOOR = 0.8    # a segment with this much of its length on the floor mask is a floor line
FLOOR_LINE_INSIDE = 0.3      # a segment with this much inside a region is the region's (and, with as
                             # much on the floor, runs from the floor into it)
FLOOR_LINE_TOL_PX = 1.5      # a segment continues a floor line when both of the line's ends lie this
FLOOR_LINE_TOL_DEG = 3.0     # ... close to its own line (working pixels), within this angle
FLOOR_LINES_EVIDENCE = 1.0   # a region is judged when its segments add up to this many sqrt(area) ...
FLOOR_LINES_FRAC = 0.6       # ... and is floor when this much of their length continues floor lines
BRIDGE_OVERLAP = 0.3         # two regions one above the other, columns overlapping this much of the narrower,
BRIDGE_GAP_FRAC = 1.0        # ... at most this much of the taller one's height apart,
BRIDGE_DELTA = 20.0          # ... and their mean colours this close (Lab), are one object when linked
HIDDEN_FLOOR_FRAC = 0.5      # a detector's box this much on the floor mask, with upright edges inside
HIDDEN_UPRIGHT_FRAC = 0.5    # ... this much of its height in all, is an object the floor grew over
GRABCUT_SEED = 0             # OpenCV's RNG seed for each GrabCut (its colour models start from k-means)


@dataclass
class Region:
    """One class-agnostic object: its full-size mask and box, and how it was found."""

    mask: np.ndarray            # (H, W) bool
    box: tuple[int, int, int, int]   # x0, y0, x1, y1 (x1/y1 exclusive)
    score: float                # fraction of its lower edge that meets the floor (or the frame)
    touches_frame: bool         # cut by the bottom or a side of the picture


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) camera-frame rays with z = 1, one per pixel (pixel centres at integers)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T


def floor_depth(K: np.ndarray, cam2world: np.ndarray, width: int, height: int,
                max_floor_m: float = MAX_FLOOR_M, rays: np.ndarray | None = None) -> np.ndarray:
    """(H, W) camera-z depth (m) of the floor z = 0 at every pixel; NaN where the ray misses it
    (at or above the horizon, or farther than ``max_floor_m`` horizontally from the camera).
    ``rays``: :func:`pixel_rays` of ``K`` when the caller has them already."""
    rays = pixel_rays(K, width, height) if rays is None else rays
    R, C = cam2world[:3, :3], cam2world[:3, 3]
    dz = rays @ R[2]                                                       # world z per unit camera z
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -C[2] / dz
    with np.errstate(invalid="ignore"):
        reach = t * np.linalg.norm((rays @ R.T)[..., :2], axis=-1)
    ok = (dz < -1e-9) & (t > 0) & (reach < max_floor_m)
    return np.where(ok, t, np.nan).astype(np.float32)


def foot_contacts(joints: np.ndarray, fps: float, valid: np.ndarray | None = None) -> np.ndarray:
    """(M, 3) floor points (z = 0) under the feet where they stand: ankle and toe joints low (within
    ``FOOT_CONTACT_Z_M`` of that joint's own lowest tenth, since a raw motion's soles need not sit
    exactly on z = 0) and slow (speed of the 5-frame average, since raw per-frame jitter alone can
    pass the threshold). ``joints`` (T, 22, 3), world frame."""
    from scipy.ndimage import uniform_filter1d

    from scenemi.core.skeleton import JOINT_INDEX

    idx = [JOINT_INDEX[n] for n in ("l_ankle", "r_ankle", "l_foot", "r_foot")]
    F = np.asarray(joints, dtype=np.float64)[:, idx]                      # (T, 4, 3)
    ok = np.ones(len(F), bool) if valid is None else np.asarray(valid, bool)
    if ok.sum() < 1:
        return np.zeros((0, 3))
    Fs = uniform_filter1d(F, size=min(5, len(F)), axis=0, mode="nearest")
    speed = np.zeros(F.shape[:2])
    if len(F) > 1:
        d = np.linalg.norm(np.diff(Fs[..., :2], axis=0), axis=-1) * fps
        speed[1:], speed[0] = d, d[0]
    low_ref = np.percentile(F[ok][..., 2], 10, axis=0)                    # (4,)
    low = (F[..., 2] < low_ref + FOOT_CONTACT_Z_M) & (speed < FOOT_CONTACT_SPEED) & ok[:, None]
    P = F[low].copy()
    P[:, 2] = 0.0
    return P


def _lab(image_rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image_rgb, cv2.COLOR_RGB2LAB)


def superpixels(image_rgb: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SLICO superpixels: labels (H, W), mean Lab per superpixel (n, 3) and the adjacency pairs
    (m, 2) of superpixels that touch (4-neighbourhood)."""
    lab = _lab(image_rgb)
    slic = cv2.ximgproc.createSuperpixelSLIC(lab, cv2.ximgproc.SLICO, int(size))
    slic.iterate(5)
    labels = slic.getLabels()
    n = int(labels.max()) + 1
    counts = np.bincount(labels.ravel(), minlength=n).astype(np.float64)
    mean = np.stack([np.bincount(labels.ravel(), lab[..., c].ravel().astype(np.float64), n) for c in range(3)], 1)
    mean /= np.maximum(counts, 1)[:, None]
    pairs = np.concatenate([np.stack([labels[:, :-1].ravel(), labels[:, 1:].ravel()], 1),
                            np.stack([labels[:-1].ravel(), labels[1:].ravel()], 1)])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    pairs = np.unique(np.sort(pairs, 1), axis=0)
    return labels, mean, pairs


def _lab_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # lightness counts a third: shading changes it across one surface more than its hue
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64)) * np.array([0.35, 1.0, 1.0])
    return np.linalg.norm(d, axis=-1)


def _grow_floor(image_rgb: np.ndarray, allowed: np.ndarray, seed: np.ndarray, local_delta: float) -> np.ndarray:
    """Region growing over superpixels from the seeds: a neighbour joins when its mean colour is
    within ``local_delta`` of the floor superpixel it touches, or within ``SEED_COLOUR_DELTA`` of
    a seed superpixel's. Lighting that changes gradually over the floor passes from neighbour to
    neighbour, a tiled floor's other colour passes because the feet stood on it too; the sudden
    change at an object's outline stops it."""
    H, W = allowed.shape
    labels, mean, pairs = superpixels(image_rgb, max(6, round(SUPERPIXEL_FRAC * max(H, W))))
    n = len(mean)
    ok = np.bincount(labels.ravel(), allowed.ravel().astype(np.float64), n) \
        / np.maximum(np.bincount(labels.ravel(), minlength=n), 1) > 0.5
    seeds_sp = np.unique(labels[seed.astype(bool) & allowed])
    seeds_sp = seeds_sp[ok[seeds_sp]]
    if not len(seeds_sp):
        return np.zeros((H, W), bool)
    # and its hue near one the seeds have: chains of superpixels that straddle an outline would
    # otherwise lead from dark wood into a black speaker step by small step
    hue_d = np.linalg.norm(mean[:, None, 1:] - mean[None, seeds_sp, 1:], axis=-1).min(1)
    ok &= hue_d < SEED_HUE_DELTA
    # a superpixel whose colour is one the seeds have joins any floor neighbour too: a
    # patterned floor (tiles, a checkerboard) changes colour abruptly between its own parts
    like_seed = _lab_distance(mean[:, None], mean[None, seeds_sp]).min(1) < SEED_COLOUR_DELTA
    pairs = pairs[ok[pairs[:, 0]] & ok[pairs[:, 1]]]
    d = _lab_distance(mean[pairs[:, 0]], mean[pairs[:, 1]])
    a, b, near = pairs[:, 0], pairs[:, 1], d < local_delta
    floor_sp = np.zeros(n, bool)
    floor_sp[seeds_sp] = True
    for _ in range(n):   # breadth-first over the superpixel graph, one ring per pass
        grow = np.zeros(n, bool)
        e1 = floor_sp[a] & ~floor_sp[b] & (near | like_seed[b])
        e2 = floor_sp[b] & ~floor_sp[a] & (near | like_seed[a])
        grow[b[e1]] = True
        grow[a[e2]] = True
        if not grow.any():
            break
        floor_sp |= grow
    return floor_sp[labels] & allowed


def floor_mask(image_rgb: np.ndarray, fdepth: np.ndarray, seeds_uv: np.ndarray, *,
               seed_radius: int | None = None) -> tuple[np.ndarray, dict]:
    """The floor's pixels (bool (H, W)) of a working-size image, grown from seed pixels.

    ``fdepth``: :func:`floor_depth` at the same size (NaN: sure not floor). Two passes: a tight
    one finds the floor's far edge (where it meets a wall: a straight edge in the picture), a
    looser one then takes the floor's unevenly lit rest below that edge only (above it, a grey
    wall beside a glare-whitened far floor would pass). Returns the mask and a record
    of how it was found."""
    H, W = fdepth.shape
    below = np.isfinite(fdepth)
    r = seed_radius or max(3, round(SEED_RADIUS_FRAC * max(H, W)))
    seed = np.zeros((H, W), np.uint8)
    uv = np.asarray(seeds_uv, dtype=np.float64).reshape(-1, 2)
    inside = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    uv = uv[inside]
    for x, y in np.round(uv).astype(int):
        cv2.circle(seed, (int(x), int(y)), r, 1, -1)
    seed &= below.astype(np.uint8)
    info = {"seeds": int(len(uv)), "seed_source": "feet"}
    if seed.sum() < 20:
        # no usable contact in view: the bottom middle of the picture, where floor usually is
        seed[:] = 0
        seed[int(0.85 * H):H - 2, int(0.4 * W):int(0.6 * W)] = 1
        seed &= below.astype(np.uint8)
        info["seed_source"] = "bottom_centre"
    if seed.sum() < 20:
        info["seed_source"] = "none"
        return np.zeros((H, W), bool), info
    tight = _grow_floor(image_rgb, below, seed, GROW_DELTA[0])
    edge, einfo = far_edge(tight)
    allowed = below.copy()
    if np.isfinite(edge).any():
        rows = np.arange(H, dtype=np.float64)[:, None]
        tol = max(2.0, EDGE_TOLERANCE_FRAC * max(H, W))
        allowed &= rows >= edge[None, :] - tol
    mask = _grow_floor(image_rgb, allowed, seed, GROW_DELTA[1]) | tight & allowed
    info["fraction"] = float(mask.mean())
    info["far_edge"] = einfo
    return mask, info


def _fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    A = np.stack([x, np.ones_like(x)], 1)
    a, b = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(a), float(b)


def far_edge(floor: np.ndarray, *, seed: int = 0, tol: float | None = None) -> tuple[np.ndarray, dict]:
    """Per column, the image row where the floor's far edge (its meeting with a wall) lies:
    (W,) float over every column (the lines go on where no floor is seen: behind an object),
    NaN everywhere when no edge is found. Robust upper envelope of the columns' topmost floor pixels,
    up to two lines (RANSAC: a line that most columns' top lies on or below)."""
    H, W = floor.shape
    has = floor.any(0)
    top = np.where(has, floor.argmax(0), -1).astype(np.float64)
    xs = np.nonzero(has)[0].astype(np.float64)
    ys = top[has]
    tol = tol or max(2.0, EDGE_TOLERANCE_FRAC * max(H, W))
    out = np.full(W, np.nan)
    info = {"lines": []}
    if len(xs) < 10:
        return out, info
    rng = np.random.default_rng(seed)
    remaining = np.ones(len(xs), bool)
    lines = []
    for _ in range(2):
        idx = np.nonzero(remaining)[0]
        if len(idx) < max(10, 0.15 * len(xs)):
            break
        best, best_score = None, 0
        for _ in range(300):
            i, j = rng.choice(idx, 2, replace=False)
            if abs(xs[i] - xs[j]) < 0.05 * W:
                continue
            a = (ys[j] - ys[i]) / (xs[j] - xs[i])
            b = ys[i] - a * xs[i]
            res = ys[idx] - (a * xs[idx] + b)
            # on the line, or below it (occluded by a thing standing) but never above it
            on = np.abs(res) < tol
            above = res < -tol
            score = on.sum() - 3 * above.sum()
            if score > best_score:
                best, best_score = (a, b), score
        if best is None:
            break
        a, b = best
        on = idx[np.abs(ys[idx] - (a * xs[idx] + b)) < tol]
        if len(on) < max(10, 0.1 * len(xs)):
            break
        a, b = _fit_line(xs[on], ys[on])
        if lines:   # a second wall meets the first at the corner, or it is not one
            a1, b1, x01, x11, _ = lines[0]
            xc = x11 if xs[on].min() > x11 else x01
            if abs((a * xc + b) - (a1 * xc + b1)) > 3 * tol:
                break
        lines.append((a, b, float(xs[on].min()), float(xs[on].max()), int(len(on))))
        remaining[on] = False
        # the columns this line explains: between its ends
        remaining &= ~((xs >= xs[on].min()) & (xs <= xs[on].max()))
    if not lines:
        return out, info
    cols = np.arange(W, dtype=np.float64)
    if len(lines) == 1:
        a, b = lines[0][:2]
        out = a * cols + b
    else:   # two walls: each line over its side of their crossing (the corner), the upper of the two
        L = np.stack([a * cols + b for a, b, *_ in lines])
        out = L.max(0) if _corner_is_convex(lines) else L.min(0)
    info["lines"] = [{"slope": a, "intercept": b, "x_min": x0, "x_max": x1, "columns": n} for a, b, x0, x1, n in lines]
    info["tolerance_px"] = float(tol)
    return out, info


def _corner_is_convex(lines) -> bool:
    # a room corner seen from inside is a "V" opening downwards in the image (floor edge highest
    # at the sides' far ends ... lowest at the corner): the edge is the lower (max row) of the two
    (a1, b1, x01, x11, _), (a2, b2, x02, x12, _) = lines
    left, right = ((a1, b1), (a2, b2)) if x01 < x02 else ((a2, b2), (a1, b1))
    return left[0] > right[0]


def _split_by_colour(image_rgb: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """Cut a candidate mask along colour outlines (superpixels whose colours differ by more than
    ``SPLIT_DELTA`` are not joined), so that two things side by side (a red box beside a black
    speaker) come out as two regions. Returns a uint8 mask with the cuts as gaps."""
    H, W = cand.shape
    labels, mean, pairs = superpixels(image_rgb, max(6, round(SUPERPIXEL_FRAC * max(H, W))))
    d = np.linalg.norm(mean[pairs[:, 0]] - mean[pairs[:, 1]], axis=1)
    cut = pairs[d >= SPLIT_DELTA]
    # a superpixel's border pixels that face a very different neighbour become a gap
    edge = np.zeros((H, W), bool)
    diff = set(map(tuple, cut.tolist()))
    if diff:
        a, b = labels[:, :-1], labels[:, 1:]
        key = np.minimum(a, b) * (labels.max() + 1) + np.maximum(a, b)
        cut_keys = np.array([min(x, y) * (labels.max() + 1) + max(x, y) for x, y in diff])
        hit = np.isin(key, cut_keys)
        edge[:, :-1] |= hit
        a, b = labels[:-1], labels[1:]
        key = np.minimum(a, b) * (labels.max() + 1) + np.maximum(a, b)
        edge[:-1] |= np.isin(key, cut_keys)
    return (cand & ~edge).astype(np.uint8)


def object_regions(floor: np.ndarray, edge: np.ndarray, fdepth: np.ndarray, image_rgb: np.ndarray | None = None, *,
                   min_frac: float = MIN_REGION_FRAC) -> list[tuple[np.ndarray, float, bool]]:
    """Non-floor regions below the floor's far edge (working size): (mask, score, touches_frame)
    per region; score is the fraction of the region's lower edge that meets floor or the frame.
    With ``image_rgb`` the regions are also cut along strong colour outlines."""
    H, W = floor.shape
    rows = np.arange(H, dtype=np.float64)[:, None]
    ok_edge = np.isfinite(edge)
    below_edge = (rows > edge[None, :] + max(2.0, EDGE_TOLERANCE_FRAC * max(H, W))) & ok_edge[None, :]
    cand = below_edge & ~floor & np.isfinite(fdepth)
    cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    if image_rgb is not None:
        cand = _split_by_colour(image_rgb, cand.astype(bool))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=8)
    out = []
    min_area = min_frac * H * W
    for k in range(1, n):
        x, y, w, h, area = stats[k]
        if area < min_area:
            continue
        m = lab == k
        # its lower edge: the lowest pixel of each of its columns; what is just below it
        cols = np.nonzero(m.any(0))[0]
        bottom = H - 1 - np.argmax(m[::-1, cols], axis=0)
        below_px = np.minimum(bottom + 3, H - 1)
        meets = floor[below_px, cols] | (bottom >= H - 3)
        touches = bool(bottom.max() >= H - 3 or x <= 1 or x + w >= W - 1)
        score = float(meets.mean())
        if score < 0.3:   # hangs in front of the floor without standing on it: not ours
            continue
        out.append((m, score, touches))
    return out


def _sample_points(seg: np.ndarray) -> np.ndarray:
    """Points every pixel along each segment: (N, K, 2) for N segments (K: the longest's length)."""
    L = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    t = np.linspace(0.0, 1.0, max(2, int(np.ceil(L.max())) if len(L) else 2))
    return seg[:, None, :2] + t[None, :, None] * (seg[:, None, 2:4] - seg[:, None, :2])


def _fraction_on(mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
    H, W = mask.shape
    u = np.clip(np.round(pts[..., 0]).astype(int), 0, W - 1)
    v = np.clip(np.round(pts[..., 1]).astype(int), 0, H - 1)
    return mask[v, u].mean(-1)


def join_bridged(masks: list[np.ndarray], image_rgb: np.ndarray) -> tuple[list[np.ndarray], list[list[int]]]:
    """Regions that are one object cut by a thin part: a bar stool's seat above its base, the pole
    between them thinner than the cleaning keeps (or taken for floor). Two regions one above the
    other (their columns overlapping by ``BRIDGE_OVERLAP`` of the narrower, at most
    ``BRIDGE_GAP_FRAC`` of the taller's height apart) of alike colours (mean Lab distance,
    lightness counting a third as for the floor, under ``BRIDGE_DELTA``) are joined when pixels of that colour link them across the gap (one
    connected piece). Returns the masks, joined ones first merged in place, and the groups of
    input indices each output mask came from."""
    lab = _lab(image_rgb).astype(np.float64)
    groups = [[k] for k in range(len(masks))]
    masks = [m.copy() for m in masks]
    changed = True
    while changed:
        changed = False
        boxes = [(np.nonzero(m.any(0))[0], np.nonzero(m.any(1))[0]) for m in masks]
        for i in range(len(masks)):
            for j in range(len(masks)):
                if i == j or not len(boxes[i][0]) or not len(boxes[j][0]):
                    continue
                (xi, yi), (xj, yj) = boxes[i], boxes[j]
                top_gap = yj[0] - yi[-1]            # j below i
                lo, hi = max(xi[0], xj[0]), min(xi[-1], xj[-1])
                narrow = min(xi[-1] - xi[0], xj[-1] - xj[0]) + 1
                if hi - lo + 1 < BRIDGE_OVERLAP * narrow or top_gap < 0 \
                        or top_gap > max(4, BRIDGE_GAP_FRAC * max(len(yi), len(yj))):
                    continue
                ci, cj = lab[masks[i]].mean(0), lab[masks[j]].mean(0)
                if _lab_distance(ci, cj) >= BRIDGE_DELTA:
                    continue
                y0, y1 = yi[-1] - 1, yj[0] + 2
                like = np.zeros(masks[i].shape, bool)
                like[y0:y1, lo:hi + 1] = _lab_distance(lab[y0:y1, lo:hi + 1], 0.5 * (ci + cj)) < BRIDGE_DELTA
                both = like | masks[i] | masks[j]
                n, comp = cv2.connectedComponents(both.astype(np.uint8), connectivity=8)
                shared = np.intersect1d(np.unique(comp[masks[i]]), np.unique(comp[masks[j]]))
                shared = shared[shared > 0]
                if not len(shared):
                    continue
                masks[i] = masks[i] | masks[j] | (like & np.isin(comp, shared))
                groups[i] += groups[j]
                del masks[j], groups[j]
                changed = True
                break
            if changed:
                break
    return masks, groups


def floor_lines_test(image_rgb: np.ndarray, floor: np.ndarray, masks: list[np.ndarray],
                     segments: np.ndarray | None = None) -> list[dict]:
    """Does the floor's texture run on through each region (working size)? See step 6 above.

    Segments (``FLOOR_LINE_MIN_FRAC`` of the diagonal) are floor lines when ``FLOOR_LINE_ON_FLOOR``
    of their length lies on ``floor``, and a region's own when as much lies inside it (eroded by
    2 px, so that its outline is not counted). An inner segment continues the floor when some floor
    line lies on its line. Returns per mask ``{"inner_px", "continued_px", "verdict"}``, verdict
    ``floor`` (at least ``FLOOR_LINES_FRAC`` of the inner length continues), ``standing`` or
    ``undecided`` (inner segments shorter than ``FLOOR_LINES_EVIDENCE`` sqrt(area) in all)."""
    from stages.geometry import detect_segments

    H, W = floor.shape
    if segments is None:
        # the RGB image taken for BGR, as the stage does: the FLOOR_LINES_* values were set on that grey
        segments = detect_segments(image_rgb, min_length=FLOOR_LINE_MIN_FRAC * np.hypot(H, W))
    seg = np.asarray(segments, np.float64).reshape(-1, 4)
    pts = _sample_points(seg) if len(seg) else np.zeros((0, 2, 2))
    floor_frac = _fraction_on(floor, pts) if len(seg) else np.zeros(0)
    F = seg[floor_frac >= FLOOR_LINE_ON_FLOOR]
    fdir = F[:, 2:] - F[:, :2]
    fdir /= np.maximum(np.linalg.norm(fdir, axis=1, keepdims=True), 1e-9)
    cos_tol = np.cos(np.radians(FLOOR_LINE_TOL_DEG))
    out = []
    for m in masks:
        er = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        in_frac = _fraction_on(er, pts) if len(seg) else np.zeros(0)
        inner = np.flatnonzero(in_frac >= FLOOR_LINE_INSIDE)
        inner_px = continued_px = 0.0
        for i in inner:
            p0, p1 = seg[i, :2], seg[i, 2:]
            L = float(np.linalg.norm(p1 - p0))
            d = (p1 - p0) / max(L, 1e-9)
            n = np.array([-d[1], d[0]])
            inner_px += L * in_frac[i]
            # one segment running from the floor into the region, or one on the line of a floor line
            crosses = floor_frac[i] >= FLOOR_LINE_INSIDE
            if not crosses and len(F):
                near = (np.abs((F[:, :2] - p0) @ n) < FLOOR_LINE_TOL_PX) & (np.abs((F[:, 2:] - p0) @ n) < FLOOR_LINE_TOL_PX)
                crosses = bool((near & (np.abs(fdir @ d) >= cos_tol)).any())
            if crosses:
                continued_px += L * in_frac[i]
        if inner_px < FLOOR_LINES_EVIDENCE * np.sqrt(max(m.sum(), 1)):
            verdict = "undecided"
        else:
            verdict = "floor" if continued_px >= FLOOR_LINES_FRAC * inner_px else "standing"
        out.append({"inner_px": round(float(inner_px), 1), "continued_px": round(float(continued_px), 1),
                    "verdict": verdict})
    return out


def _grabcut(image_rgb: np.ndarray, gc: np.ndarray, box, iterations: int) -> bool:
    """GrabCut with mask ``gc`` (changed in place) on a crop: ``box`` (x0, y0, x1, y1, the part
    that is not sure background) plus half its size around it for the background's colours.
    Outside the crop every pixel stays sure background. False when GrabCut cannot run (one
    class empty)."""
    H, W = gc.shape
    x0, y0, x1, y1 = box
    mx, my = max(8, (x1 - x0) // 2), max(8, (y1 - y0) // 2)
    cx0, cy0, cx1, cy1 = max(0, x0 - mx), max(0, y0 - my), min(W, x1 + mx), min(H, y1 + my)
    sub = np.ascontiguousarray(gc[cy0:cy1, cx0:cx1])
    img = np.ascontiguousarray(cv2.cvtColor(image_rgb[cy0:cy1, cx0:cx1], cv2.COLOR_RGB2BGR))
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    # GrabCut's k-means draws from OpenCV's process-wide RNG: seeded here, a mask does not depend
    # on what ran before it in the process (it moved a few pixels between runs)
    cv2.setRNGSeed(GRABCUT_SEED)
    try:
        cv2.grabCut(img, sub, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return False
    gc[cy0:cy1, cx0:cx1] = sub
    return True


def grow_region(image_rgb: np.ndarray, region: np.ndarray, floor: np.ndarray, *,
                grow_up: float = GROW_UP_FACTOR, iterations: int = 4) -> np.ndarray:
    """An object's whole mask from its part below the floor's edge: GrabCut in a box grown
    upwards (and a little sideways); the region is sure object, the floor sure not."""
    H, W = region.shape
    ys, xs = np.nonzero(region)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    h, w = y1 - y0, x1 - x0
    bx0, bx1 = max(0, int(x0 - 0.15 * w)), min(W, int(x1 + 0.15 * w))
    by0 = max(0, int(y0 - grow_up * max(h, 0.5 * w)))
    gc = np.full((H, W), cv2.GC_BGD, np.uint8)
    # above the region: probably not object, so that only what looks like the region joins it
    # (starting from "probably object" there, a white wall joins a box with white print on it)
    gc[by0:y1, bx0:bx1] = cv2.GC_PR_BGD
    gc[floor] = cv2.GC_BGD
    er = cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    gc[er if er.any() else region] = cv2.GC_FGD
    if not _grabcut(image_rgb, gc, (bx0, by0, bx1, y1), iterations):
        return region.copy()
    m = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    # the piece that holds the region
    n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    keep = np.unique(lab[region & m])
    m = np.isin(lab, keep[keep > 0]) | region
    # thin protrusions (a pole or a pipe of the same colour behind it) are not the object
    k = max(3, int(0.12 * w) | 1)
    m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8)).astype(bool) | region
    n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    keep = np.unique(lab[region])
    m = np.isin(lab, keep[keep > 0])
    return cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)).astype(bool)


def box_mask(image_rgb: np.ndarray, box, floor: np.ndarray, iterations: int = 4, *,
             trust_floor: bool = True) -> np.ndarray:
    """A detector's box -> the object's mask (GrabCut from the rectangle; the floor sure not, or
    only outside the box with ``trust_floor=False``: see :func:`floor_hides`)."""
    H, W = floor.shape
    x0, y0, x1, y1 = [int(round(v)) for v in box]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(W, x1), min(H, y1)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return np.zeros((H, W), bool)
    gc = np.full((H, W), cv2.GC_BGD, np.uint8)
    gc[y0:y1, x0:x1] = cv2.GC_PR_FGD
    if trust_floor:
        gc[floor] = cv2.GC_BGD
    else:
        outside = floor.copy()
        outside[y0:y1, x0:x1] = False
        gc[outside] = cv2.GC_BGD
    cx, cy, hw, hh = (x0 + x1) // 2, (y0 + y1) // 2, max(1, (x1 - x0) // 8), max(1, (y1 - y0) // 8)
    if not floor[cy, cx]:
        gc[cy - hh:cy + hh + 1, cx - hw:cx + hw + 1] = cv2.GC_FGD
    if not _grabcut(image_rgb, gc, (x0, y0, x1, y1), iterations):
        m = np.zeros((H, W), bool)
        m[y0:y1, x0:x1] = True
        return m & ~floor
    m = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    if n <= 1:
        return m
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return lab == k


def floor_hides(box, floor: np.ndarray, segments: np.ndarray, vertical: np.ndarray) -> bool:
    """Has the floor mask taken in a detected object? True when the detector's ``box`` (working
    pixels) lies at least ``HIDDEN_FLOOR_FRAC`` on the floor mask and upright edges run inside it
    over the floor mask (``vertical``: :func:`stages.geometry.vertical_segments` of ``segments``),
    ``HIDDEN_UPRIGHT_FRAC`` of the box's height in all. A floor whose colours an object shares
    (beige squares, a beige cabinet) grows over it, but the floor has no upright edges: only a
    line passing right under the camera points at the vertical vanishing point."""
    H, W = floor.shape
    x0, y0, x1, y1 = [int(round(v)) for v in box]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(W, x1), min(H, y1)
    if x1 - x0 < 3 or y1 - y0 < 3 or floor[y0:y1, x0:x1].mean() < HIDDEN_FLOOR_FRAC:
        return False
    seg = np.asarray(segments, np.float64).reshape(-1, 4)[np.asarray(vertical, bool)]
    if not len(seg):
        return False
    inb = np.zeros_like(floor)
    inb[y0:y1, x0:x1] = True
    pts = _sample_points(seg)
    inside = _fraction_on(inb & floor, pts) >= 0.7
    L = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    return bool(L[inside].sum() >= HIDDEN_UPRIGHT_FRAC * (y1 - y0))


def working_scale(width: int, height: int, side: int = WORK_SIDE) -> float:
    """The factor from full size to the working copy (<= 1)."""
    return min(1.0, side / max(width, height))


def to_work(image: np.ndarray, s: float, nearest: bool = False) -> np.ndarray:
    if s >= 1.0:
        return image
    H, W = image.shape[:2]
    size = (max(1, round(W * s)), max(1, round(H * s)))
    return cv2.resize(image, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def to_full(mask: np.ndarray, width: int, height: int) -> np.ndarray:
    if mask.shape == (height, width):
        return mask.astype(bool)
    return cv2.resize(mask.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST).astype(bool)


def scaled_K(K: np.ndarray, s: float) -> np.ndarray:
    """K for an image scaled by ``s`` (pixel centres at integer coordinates)."""
    K = np.array(K, dtype=np.float64)
    S = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1.0]])
    return S @ K
