"""Placement: furniture around a motion, near the body's path but never through it.

:func:`synthesize_room` -> :class:`~scenemi.data.rooms.spec.RoomSpec`, deterministic for a seed
(and the motion). Objects (2 to 6, the seat included) are drawn by kind (chairs, tables, storage
most often; one item once a room) and placed by rejection sampling with a bounded number of
tries: an anchor on the path (beside it, beyond its start or end, on either side of a turn; around
the body for a motion in place; a table or desk in front of a seated person), a target gap drawn
in 0.12-0.5 m, the object turned with its front to the path (seats, storage, beds, desks; chairs
sometimes side-on) or its long side along it (tables), uniformly scaled by 0.92-1.08, then slid
along the proposal direction until its gap (the grid distance at the object's surface samples)
meets the target. A proposal is kept when its gap lies in [0.10, 0.60] m, its footprint keeps
3 cm from the other objects, and the exact signed distance of the swept points near it (the
object's closed mesh) is at least 3 cm (1.2 cm for a seat under the buttocks). A thinned point
stands for the dropped ones within 0.9 cm, so every body vertex of every frame stays at least
2.1 cm (0.3 cm) clear of the furniture.

**Support.** Where :func:`~scenemi.data.rooms.motion.analyse_motion` finds a sit, a seat (chair,
armchair, sofa, stool or bench, uniformly scaled by 0.8-1.25 so its seat is 2-4 cm under the
buttocks) is placed under them, turned so the body faces the seat's front; a seat that would touch
the body in any frame is rejected and the next one is tried; if none fits the window has no
support (``support.type == "none"`` with the reason).

**Shortcut rooms** (``kind="shortcut"``): rooms where the scene matters. The poses at frames 0,
``key_every``, 2 ``key_every``, ... and the last are interpolated
(:func:`scenemi.core.baselines.interpolate`: slerp of the rotations, lerp of the root) and the
body posed on that in-between. Seen from above (a 2.5 cm map), each trunk or leg vertex of the
interpolated body (not the arms: a shortcut is where the body goes, not a swinging hand) has a
distance to the nearest column holding a true body point, for an object of top height h: the
vertices 5 cm to h - 3 cm high against the true points under h + 3 cm. Where the largest such
distance, for h = 0.45, 0.75 and 1 m, is under 15 cm (a straight walk, a motion on the spot, a
window shorter than two keys), the window has no shortcut and :class:`NoShortcut` says how near
the interpolation stays. Otherwise an item (drawn as above; on the floor, upright, any yaw, scaled
by 0.92-1.08) is put across the shortcut: an anchor is the deepest vertex, for the item's height,
of a frame that leaves the truth by 15 cm or more (drawn in proportion to how much more); the
item's near side goes between the truth and the anchor (3 cm from the truth's column up to 5 cm
short of the anchor), the anchor within its width, and the item slides away from the truth until
the exact signed distance of the true swept points is 3 cm, as for every object. It is kept when
the interpolated body (arms included) has a vertex 2 cm or more inside it in at least 5 frames
(``role: "shortcut"``; the spec's ``motion.shortcut`` gives the keys, the deviation, the frames
the interpolation passes through the object and how deep); after 40 proposals without one
:class:`NoShortcut` is raised too. The rest of the room (seat, other objects, walls) is placed as
in an ``"around"`` room: the true motion touches nothing, the key interpolation walks through
furniture.

**Walls.** Four walls around a rectangle aligned with the path's main direction that holds the
swept volume and the furniture with a margin of 0.15 to 0.8 m a side.

:func:`room_scene_fn` gives the ``scene_fn(motion_window, seed)`` that
:class:`scenemi.data.corpus.CorpusWindows` calls per training window.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenemi.errors import InputError

from .catalogue import SEAT_KINDS, FurnitureItem, FurnitureLibrary
from .motion import _default_body, _posed_vertices, _Swept, _trunk_and_legs, analyse_motion
from .solids import _o3
from .spec import _EPS_GAP, RoomSpec, _rz

PLACEMENT = {
    "clearance_m": 0.03,          # exact signed distance of every swept point to a (non-support) object
    "support_clearance_m": 0.012,  # ... to the seat under the buttocks
    "reach_min_m": 0.10,          # gap between the swept volume and an object: [min, max]
    "reach_max_m": 0.60,
    "target_gap_m": (0.12, 0.50),  # proposals aim at a gap drawn in this range
    "object_gap_m": 0.03,         # between two objects' footprints
    "swept_voxel_m": 0.01,        # thinning of the swept points
    "seat_gap_m": (0.02, 0.04),   # seat top this far under the buttocks
    "seat_scale": (0.8, 1.25),    # uniform scale range of a seat fitted to the buttocks
    "object_scale": (0.92, 1.08),  # uniform scale range of other objects
    "floor_thickness_m": 0.05,
    "wall_thickness_m": 0.10,
    "wall_height_m": 2.5,
    "wall_margin_m": (0.15, 0.8),
    # shortcut rooms
    "shortcut_min_m": 0.15,       # the key interpolation leaves the true motion's columns by this much ...
    "shortcut_heights_m": (0.45, 0.75, 1.0),  # ... for an object of one of these heights
    "shortcut_floor_m": 0.05,     # the interpolated body above this height (not the soles)
    "shortcut_depth_m": 0.02,     # an interpolated frame hits the object: a vertex this deep inside
    "shortcut_min_frames": 5,     # ... in at least this many frames
    "shortcut_cell_m": 0.025,     # the column distance map
    "shortcut_proposals": 40,
}
ROOM_KINDS = ("around", "shortcut")


class NoShortcut(InputError):
    """A window where the key interpolation stays near the true motion (a straight walk, a motion
    on the spot): no shortcut room; build an ``"around"`` room instead."""

    def __init__(self, problem: str):
        super().__init__(None, problem)


# how often a kind is drawn (per kind, shared by its items)
_KIND_WEIGHTS = {"chair": 3.0, "armchair": 1.5, "sofa": 1.5, "stool": 1.0, "bench": 1.0, "table": 2.5,
                 "desk": 1.0, "storage": 2.0, "bed": 0.8, "toilet": 0.3, "other": 0.5}
_TURN_RATE = 0.6          # rad/s of smoothed heading: a turn


@dataclass
class _Placed:
    item: FurnitureItem
    xy: np.ndarray
    yaw: float
    scale: float
    role: str
    gap: float

    def corners(self, pad: float = 0.0) -> np.ndarray:
        hw, hd = self.item.size[0] * self.scale / 2 + pad, self.item.size[1] * self.scale / 2 + pad
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        loc = np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]])
        return loc @ np.array([[c, s], [-s, c]]) + self.xy

    def world_samples(self) -> np.ndarray:
        return (self.item.samples * self.scale) @ _rz(self.yaw).T + np.array([self.xy[0], self.xy[1], _EPS_GAP])

    def aabb(self, pad: float) -> tuple[np.ndarray, np.ndarray]:
        c = self.corners()
        lo = np.array([c[:, 0].min() - pad, c[:, 1].min() - pad, -pad])
        hi = np.array([c[:, 0].max() + pad, c[:, 1].max() + pad, self.item.size[2] * self.scale + pad])
        return lo, hi

    def to_local(self, p: np.ndarray) -> np.ndarray:
        return ((p - np.array([self.xy[0], self.xy[1], _EPS_GAP])) @ _rz(self.yaw)) / self.scale


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quads (4, 2)."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _grid_gap(pl: _Placed, swept: _Swept) -> float:
    return swept.gap(pl.world_samples())


def _exact_gap(pl: _Placed, swept: _Swept, reach: float) -> float:
    """Minimum signed distance of the swept points within ``reach`` of the object's box (inf if none)."""
    lo, hi = pl.aabb(reach)
    pts = swept.crop(lo, hi)
    if len(pts) == 0:
        return math.inf
    return float(pl.item.sdf(pl.to_local(pts)).min() * pl.scale)


def _clear_of(pl: _Placed, placed: list[_Placed], pad: float) -> bool:
    mine = pl.corners(pad)
    return not any(_overlap(mine, q.corners()) for q in placed)


def _r4(x: float) -> float:
    return float(round(float(x), 4))


def _propose(rng, item, role, info, swept, placed, target_gap):
    """One proposal for ``item`` in ``role``: returns a _Placed that passed every check, or None."""
    C = PLACEMENT
    path, tangent, turn = info["path"], info["tangent"], info["turn_rate"]
    T = len(path)
    static = info["path_length"] < 0.5
    if role == "end":
        k = 0 if rng.random() < 0.5 else T - 1
        n = -tangent[0] if k == 0 else tangent[-1]
    elif role == "turn":
        cand = np.flatnonzero(np.abs(turn) > _TURN_RATE)
        k = int(cand[rng.integers(len(cand))])
        left = np.array([-tangent[k, 1], tangent[k, 0]])
        inner = left if turn[k] > 0 else -left
        n = inner if rng.random() < 0.6 else -inner
    elif role == "front":
        sup = info["summary"]["support"]
        k = int(sup["frames"][0])
        yaw_f = sup["facing_yaw"]
        n = np.array([-math.sin(yaw_f), math.cos(yaw_f)])
    elif static or role == "around":
        k = int(rng.integers(T))
        a = rng.uniform(0, 2 * math.pi)
        n = np.array([math.cos(a), math.sin(a)])
    else:                                                           # side
        k = int(rng.integers(T))
        left = np.array([-tangent[k, 1], tangent[k, 0]])
        n = left if rng.random() < 0.5 else -left
    n = n / max(np.linalg.norm(n), 1e-9)
    # orientation
    if item.kind in ("table",):
        t = tangent[k]
        yaw = math.atan2(t[1], t[0]) + (math.pi / 2 if rng.random() < 0.5 else 0.0) + rng.normal(0, 0.1)
    else:
        yaw = math.atan2(n[0], -n[1])                               # front (+y) toward the path
        if item.kind in ("chair", "armchair", "stool") and rng.random() < 0.25:
            yaw += math.pi / 2 * (1 if rng.random() < 0.5 else -1)  # side-on
        yaw += rng.normal(0, 0.25 if item.kind in ("chair", "armchair", "stool") else 0.05)
    yaw = _r4(math.remainder(yaw, 2 * math.pi))
    scale = _r4(rng.uniform(*C["object_scale"]))
    # half extent of the footprint along n, then slide along n to the target gap
    loc_n = _rz(yaw)[:2, :2].T @ n
    e_n = abs(loc_n[0]) * item.size[0] * scale / 2 + abs(loc_n[1]) * item.size[1] * scale / 2
    xy = path[k] + n * (0.35 + target_gap + e_n)
    pl = _Placed(item, np.round(xy, 4), yaw, scale, role, 0.0)
    for _ in range(4):
        d = min(_grid_gap(pl, swept), 1.2)
        if abs(d - target_gap) < 0.03:
            break
        pl.xy = np.round(pl.xy + n * (target_gap - d), 4)
    d = _grid_gap(pl, swept)
    if not (C["reach_min_m"] <= d <= C["reach_max_m"]):
        return None
    if not _clear_of(pl, placed, C["object_gap_m"]):
        return None
    exact = _exact_gap(pl, swept, 0.06)
    if exact < C["clearance_m"]:
        return None
    pl.gap = _r4(min(exact, d))
    return pl


def _place_support(rng, library, info, swept, max_checks: int = 48):
    """A seat under the buttocks (see the module doc), or (None, reason)."""
    C = PLACEMENT
    sup = info["summary"]["support"]
    bz = sup["buttock_z"]
    bxy = np.array(sup["buttock_xy"])
    gap = rng.uniform(*C["seat_gap_m"])
    target = bz - gap
    seats = [it for it in library if it.kind in SEAT_KINDS and it.seat_height and it.seat_box]
    cands = []
    for it in seats:
        s = target / it.seat_height
        if C["seat_scale"][0] <= s <= C["seat_scale"][1]:
            w = _KIND_WEIGHTS[it.kind]
            cands.append((it, s, w))
    if not cands:
        return None, f"no seat scales to a {target:.2f} m seat"
    # weighted order without replacement (Efraimidis-Spirakis keys)
    keys = np.array([rng.random() ** (1.0 / w) for _, _, w in cands])
    order = np.argsort(-keys)
    checks = 0
    for oi in order:
        it, s, _ = cands[oi]
        x0, y0, x1, y1 = it.seat_box
        wide = (x1 - x0) * s > 0.9
        for dyaw in (0.0, 0.12, -0.12):
            for v in (0.3, 0.45, 0.2, 0.6):
                u = rng.uniform(-0.3, 0.3) if wide else 0.0
                if checks >= max_checks:
                    return None, "no seat fits under the buttocks clear of the body"
                checks += 1
                yaw = _r4(math.remainder(sup["facing_yaw"] + dyaw, 2 * math.pi))
                sc = _r4(s)
                local = np.array([(x0 + x1) / 2 + u * (x1 - x0), y0 + v * (y1 - y0)]) * sc
                xy = np.round(bxy - _rz(yaw)[:2, :2] @ local, 4)
                pl = _Placed(it, xy, yaw, sc, "support", 0.0)
                # the seat must be under the contact patch
                hit = _support_hit(pl, bxy, bz)
                if hit is None or not (target - 0.04 <= hit <= bz - C["support_clearance_m"]):
                    continue
                exact = _exact_gap(pl, swept, 0.05)
                if exact < C["support_clearance_m"]:
                    continue
                pl.gap = _r4(min(exact, bz - hit))
                return pl, None
    return None, "no seat fits under the buttocks clear of the body"


def _support_hit(pl: _Placed, xy, z_from: float) -> float | None:
    """Height of the first surface of the placed object under (x, y) below ``z_from``."""
    o = pl.to_local(np.array([[xy[0], xy[1], z_from]]))[0]
    ray = np.array([[o[0], o[1], o[2], 0.0, 0.0, -1.0]])
    t = float(pl.item.raycaster.cast_rays(_o3(ray))["t_hit"].numpy()[0])
    if not np.isfinite(t):
        return None
    return z_from - t * pl.scale


def _pick_items(rng, library, n, exclude=()):
    pool = [it for it in library if it.id not in exclude]
    counts = {}
    for it in pool:
        counts[it.kind] = counts.get(it.kind, 0) + 1
    w = np.array([_KIND_WEIGHTS.get(it.kind, 0.5) / counts[it.kind] for it in pool])
    keys = rng.random(len(pool)) ** (1.0 / w)
    return [pool[i] for i in np.argsort(-keys)[:n]]


# ============================================================================ shortcut rooms
def _key_indices(T: int, key_every: int) -> list[int]:
    """Frames 0, key_every, 2 key_every, ... and the last one."""
    return sorted(set(range(0, T, key_every)) | {T - 1})


class _Shortcut:
    """Where the key interpolation's body leaves the true motion, seen from above.

    ``vertices`` (T, V, 3) is the interpolated body, ``core`` its trunk and legs (no arms: a
    shortcut is where the body goes, not a swinging hand). For an object of top height ``top``
    (taken down to 5 cm steps), :meth:`depth` gives per frame and core vertex between 5 cm and
    ``top`` - 3 cm high the 2-D distance (2.5 cm map) to the nearest column holding a true body
    point under ``top`` + 3 cm; :meth:`nearest` that column's centre (x, y).
    """

    def __init__(self, vertices: np.ndarray, core: np.ndarray, keys, swept: _Swept):
        C = PLACEMENT
        self.vertices = np.asarray(vertices, np.float64)
        self.core = self.vertices[:, core]
        self.keys = list(keys)
        self.truth = swept.points
        self.cell = C["shortcut_cell_m"]
        flat = self.core.reshape(-1, 3)[:, :2]
        self.lo = np.minimum(self.truth[:, :2].min(0), flat.min(0)) - 0.1
        self.shape = tuple(np.ceil((np.maximum(self.truth[:, :2].max(0), flat.max(0)) + 0.1 - self.lo)
                                   / self.cell).astype(int) + 1)
        self._ij = np.floor((self.core[..., :2] - self.lo) / self.cell).astype(np.int64)
        self._maps = {}

    def _map(self, top: float):
        from scipy import ndimage

        C = PLACEMENT
        key = int(math.floor(top / 0.05 + 1e-9))
        if key not in self._maps:
            top = 0.05 * key
            truth = self.truth[self.truth[:, 2] < top + C["clearance_m"], :2]
            occ = np.zeros(self.shape, bool)
            occ[tuple(np.floor((truth - self.lo) / self.cell).astype(np.int64).T)] = True
            dist, ind = ndimage.distance_transform_edt(~occ, sampling=self.cell, return_indices=True)
            z = self.core[..., 2]
            band = (z >= C["shortcut_floor_m"]) & (z <= top - 0.03)
            depth = np.where(band, dist[self._ij[..., 0], self._ij[..., 1]], 0.0).astype(np.float32)
            self._maps[key] = (depth, ind.astype(np.int32))
        return self._maps[key]

    def depth(self, top: float) -> np.ndarray:
        return self._map(top)[0]

    def nearest(self, top: float, t: int, v: int) -> np.ndarray:
        ind = self._map(top)[1]
        i, j = self._ij[t, v]
        return self.lo + (np.array([ind[0, i, j], ind[1, i, j]]) + 0.5) * self.cell

    @property
    def deviation(self) -> float:
        """How far the interpolation leaves the truth: the largest depth for objects of the
        heights ``shortcut_heights_m``."""
        return max(float(self.depth(h).max()) for h in PLACEMENT["shortcut_heights_m"])


def _interp_hits(pl: _Placed, vertices: np.ndarray, depth: float) -> tuple[int, float]:
    """Frames of ``vertices`` (T, V, 3) with a vertex ``depth`` or more inside the object, and the
    deepest penetration (m)."""
    lo, hi = pl.aabb(0.0)
    p = vertices.reshape(-1, 3)
    m = np.flatnonzero((p >= lo).all(1) & (p <= hi).all(1))
    if len(m) == 0:
        return 0, 0.0
    sdf = pl.item.sdf(pl.to_local(p[m])) * pl.scale
    frames = np.unique(m[sdf < -depth] // vertices.shape[1])
    return int(len(frames)), float(max(-sdf.min(), 0.0))


def _place_shortcut(rng, library, shortcut: _Shortcut, swept, placed):
    """An object across the key interpolation, clear of the true motion (see the module doc):
    ``(_Placed, frames hit, depth)``, or None when no proposal passes."""
    C = PLACEMENT
    used = {p.item.id for p in placed}
    item = None
    for i in range(C["shortcut_proposals"]):
        if i % 2 == 0:                                              # a new item every two proposals
            item = (_pick_items(rng, library, 1, exclude=used) or _pick_items(rng, library, 1))[0]
        scale = _r4(rng.uniform(*C["object_scale"]))
        # an anchor: the deepest point of a frame where the interpolation leaves the truth (deeper
        # frames more often), at a height the object reaches
        top = item.size[2] * scale
        d = shortcut.depth(top)
        best = d.max(1)
        frames = np.flatnonzero(best >= C["shortcut_min_m"])
        if len(frames) == 0:
            continue
        w = best[frames] - C["shortcut_min_m"] + 0.01
        t = int(frames[rng.choice(len(frames), p=w / w.sum())])
        v = int(np.argmax(d[t]))
        p, q, da = shortcut.core[t, v, :2], shortcut.nearest(top, t, v), float(d[t, v])
        n = (p - q) / max(float(np.linalg.norm(p - q)), 1e-9)       # away from the true body
        side = np.array([-n[1], n[0]])
        yaw = _r4(rng.uniform(-math.pi, math.pi))
        R2 = _rz(yaw)[:2, :2]
        half = item.size[:2] * scale / 2
        e_n = float(np.abs(R2.T @ n) @ half)
        e_s = float(np.abs(R2.T @ side) @ half)
        # the near face between the truth and the anchor, the anchor within the footprint sideways
        g = rng.uniform(C["clearance_m"] + 0.03, max(C["clearance_m"] + 0.03, da - 0.05))
        u = rng.uniform(-1.0, 1.0) * max(e_s - 0.1, 0.0)
        pl = _Placed(item, np.round(q + n * (g + e_n) + side * u, 4), yaw, scale, "shortcut", 0.0)
        exact = _exact_gap(pl, swept, 0.06)
        for _ in range(3):                                          # slide away until clear
            if exact >= C["clearance_m"]:
                break
            pl.xy = np.round(pl.xy + n * (C["clearance_m"] + 0.01 - exact), 4)
            exact = _exact_gap(pl, swept, 0.06)
        if exact < C["clearance_m"] or not _clear_of(pl, placed, C["object_gap_m"]):
            continue
        hits, depth = _interp_hits(pl, shortcut.vertices, C["shortcut_depth_m"])
        if hits >= C["shortcut_min_frames"]:
            pl.gap = _r4(exact if math.isfinite(exact) else _grid_gap(pl, swept))   # to the true motion
            return pl, hits, depth
    return None


def synthesize_room(motion_window, library: FurnitureLibrary, seed, body=None, *, n_objects=(2, 6),
                    walls: bool = True, vertices: np.ndarray | None = None, max_tries: int = 10,
                    kind: str = "around", key_every: int = 60) -> RoomSpec:
    """Furniture around a motion (world frame, z up, floor z = 0); deterministic for ``seed``.

    Args:
        motion_window: a :class:`scenemi.core.motion.Motion`.
        library: a :class:`FurnitureLibrary`.
        seed: anything ``numpy.random.default_rng`` takes (an int); stored in the spec.
        body: the :class:`scenemi.core.body.BodyModel` of the swept volume (default: the shipped asset).
        n_objects: (min, max) furniture count, the support seat included; the count is drawn in
            this range, and fewer are placed where no proposal passes in ``max_tries`` per object
            (a shortcut room has its shortcut object even beyond the count).
        walls: add four walls around the room.
        vertices: the posed body vertices (T, V, 3) if already at hand.
        kind: ``"around"`` (objects near the path, never through it) or ``"shortcut"`` (one
            object, more where it fits, across the interpolation of the poses at every
            ``key_every``-th frame and the last, clear of the true motion; see the module doc).
        key_every: frames between the keys of a ``"shortcut"`` room.

    Raises:
        NoShortcut: a ``"shortcut"`` room where the key interpolation stays within
            ``shortcut_min_m`` of the true motion or no object fits across it.
    """
    C = PLACEMENT
    _check_kind(kind, key_every)
    body = _default_body() if body is None else body
    if len(library) == 0:
        raise InputError(None, "the furniture library is empty")
    rng = np.random.default_rng(seed)
    verts = _posed_vertices(motion_window, body) if vertices is None else np.asarray(vertices)
    info = analyse_motion(motion_window, verts, body)
    swept = _Swept(verts, C["swept_voxel_m"])
    shortcut = _shortcut_of(motion_window, key_every, body, swept) if kind == "shortcut" else None
    lo_n, hi_n = int(n_objects[0]), int(n_objects[1])
    n_target = int(rng.integers(lo_n, hi_n + 1)) if hi_n > lo_n else lo_n
    placed: list[_Placed] = []
    summary = info["summary"]
    if summary["support"]["type"] == "seat":
        pl, reason = _place_support(rng, library, info, swept)
        if pl is not None:
            placed.append(pl)
        else:
            summary["support"].update(type="none", reason=reason)
            summary["activity"] = "crouch"
    seated = bool(placed)
    if shortcut is not None:
        found = _place_shortcut(rng, library, shortcut, swept, placed)
        if found is None:
            raise NoShortcut(f"no furniture fits across the key interpolation (keys every {key_every} frames) "
                             f"clear of the true motion in {C['shortcut_proposals']} proposals")
        pl, hits, depth = found
        placed.append(pl)
        summary["shortcut"] = {"keys": shortcut.keys, "deviation_m": _r4(shortcut.deviation),
                               "frames_hit": hits, "depth_m": _r4(depth)}
    # roles for the rest
    has_turns = bool((np.abs(info["turn_rate"]) > _TURN_RATE).any())
    static = info["path_length"] < 0.5
    used = {p.item.id for p in placed}
    want_front = seated and rng.random() < 0.6
    tries = 0
    while len(placed) < n_target and tries < max_tries * max(n_target, 1):
        tries += 1
        if want_front:
            role = "front"
            pool = [it for it in library if it.kind in ("table", "desk") and it.id not in used]
            want_front = False
            if not pool:
                continue
            item = pool[int(rng.integers(len(pool)))]
            n_try = 4
        else:
            if static:
                role = "around"
            else:
                r = rng.random()
                role = "side" if r < 0.5 else "end" if r < 0.75 or not has_turns else "turn"
            cand = _pick_items(rng, library, 1, exclude=used) or _pick_items(rng, library, 1)
            item = cand[0]
            n_try = 2
        for _ in range(n_try):
            pl = _propose(rng, item, role, info, swept, placed, rng.uniform(*C["target_gap_m"]))
            if pl is not None:
                placed.append(pl)
                used.add(item.id)
                break
    # floor and walls: a rectangle aligned with the path's main direction (the 4-fold circular
    # mean of the walking headings, so both legs of an L-shaped path run along walls)
    if not static and info["moving"].any():
        th = np.arctan2(info["tangent"][info["moving"], 1], info["tangent"][info["moving"], 0])
        d4 = np.array([np.cos(4 * th).sum(), np.sin(4 * th).sum()])
        a = math.atan2(d4[1], d4[0]) / 4 if np.linalg.norm(d4) > 1e-6 else float(th[0])
        d = np.array([math.cos(a), math.sin(a)])
    else:
        d = info["facing"][0]
    ryaw = _r4(math.remainder(math.atan2(d[1], d[0]), math.pi))
    R2 = _rz(ryaw)[:2, :2]
    pts = [swept.points[:, :2]] + [p.corners() for p in placed]
    loc = np.concatenate(pts) @ R2                                   # room frame coordinates
    lo, hi = loc.min(0), loc.max(0)
    m = rng.uniform(*C["wall_margin_m"], size=4) if walls else np.full(4, 0.5)
    lo = lo - m[:2]
    hi = hi + m[2:]
    centre = R2 @ ((lo + hi) / 2)
    floor = {"center": [_r4(centre[0]), _r4(centre[1])], "size": [_r4(hi[0] - lo[0]), _r4(hi[1] - lo[1])],
             "yaw": ryaw, "thickness": C["floor_thickness_m"]}
    wall = {"height": C["wall_height_m"], "thickness": C["wall_thickness_m"]} if walls else None
    summary["swept_bounds"] = [[_r4(x) for x in swept.lo], [_r4(x) for x in swept.hi]]
    summary["objects_requested"] = n_target
    objects = [{"id": p.item.id, "name": p.item.name, "category": p.item.category, "kind": p.item.kind,
                "position": [float(p.xy[0]), float(p.xy[1])], "yaw": float(p.yaw), "scale": float(p.scale),
                "role": p.role, "gap": float(p.gap)} for p in placed]
    seed_j = seed if isinstance(seed, (int, str)) or seed is None else np.asarray(seed).tolist()
    if isinstance(seed_j, (np.integer,)):
        seed_j = int(seed_j)
    return RoomSpec(objects=objects, floor=floor, walls=wall, seed=seed_j, motion=summary,
                    library=library.fingerprint, kind=kind, key_every=key_every if kind == "shortcut" else None)


def _check_kind(kind, key_every) -> None:
    if kind not in ROOM_KINDS:
        raise InputError(None, f"room kind {kind!r}: one of {', '.join(ROOM_KINDS)}")
    if isinstance(key_every, bool) or not isinstance(key_every, (int, np.integer)) or key_every < 1:
        raise InputError(None, f"key_every must be a positive number of frames, got {key_every!r}")


def _shortcut_of(motion_window, key_every: int, body, swept) -> _Shortcut:
    """The key interpolation's shortcut map, or NoShortcut where it stays near the truth."""
    from scenemi.core.baselines import interpolate

    C = PLACEMENT
    T = len(motion_window)
    keys = _key_indices(T, int(key_every))
    if len(keys) < 2:
        raise NoShortcut(f"a window of {T} frame has no in-between")
    shortcut = _Shortcut(_posed_vertices(interpolate(motion_window, keys), body), _trunk_and_legs(body), keys, swept)
    if shortcut.deviation < C["shortcut_min_m"]:
        raise NoShortcut(f"the key interpolation (keys every {key_every} frames: {keys}) stays within "
                         f"{shortcut.deviation:.2f} m of the true motion (a shortcut room needs "
                         f"{C['shortcut_min_m']:.2f} m)")
    return shortcut


class RoomSceneFn:
    """``(motion_window, seed) -> Scene``: a synthetic room per training window (picklable).

    ``kind`` and ``key_every`` go to :func:`synthesize_room`; a ``"shortcut"`` one raises
    :class:`NoShortcut` for a window without a shortcut (catch it to fall back to ``"around"``).
    """

    def __init__(self, library: FurnitureLibrary, body=None, *, kind: str = "around", key_every: int = 60, **kw):
        _check_kind(kind, key_every)
        self.library = library
        self.body = body
        self.kind = kind
        self.key_every = key_every
        self.kw = kw

    def spec(self, motion_window, seed) -> RoomSpec:
        return synthesize_room(motion_window, self.library, seed, self.body, kind=self.kind,
                               key_every=self.key_every, **self.kw)

    def __call__(self, motion_window, seed):
        return self.spec(motion_window, seed).scene(self.library)


def room_scene_fn(library: FurnitureLibrary, body=None, *, kind: str = "around", key_every: int = 60,
                  **kw) -> RoomSceneFn:
    """The ``scene_fn(motion_window, seed)`` for :class:`scenemi.data.corpus.CorpusWindows`;
    ``kind``, ``key_every`` and ``kw`` go to :func:`synthesize_room` (``n_objects``, ``walls``)."""
    return RoomSceneFn(library, body, kind=kind, key_every=key_every, **kw)
