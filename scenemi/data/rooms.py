"""Synthetic rooms around a motion: furniture placed near the body's path, never through it.

SceneMI is trained on TRUMANS, where every motion comes with the furniture it was captured in.
Our mocap (Bandai, CMU, HDM05) has no scene, so this module makes one per training window, the
way TRUMANS pairs motion and furniture: objects beside the path, at its ends and beside turns,
within reach of the body (10 to 60 cm from it) but never intersecting it, and a seat under the
buttocks where the motion sits.

**Furniture library** (:class:`FurnitureLibrary`). A folder with an ``INDEX.tsv`` (columns ``id``,
``name``, ``category``, ``obj``, ``width_cm``, ``depth_cm``, ``height_cm``; the Sweet Home 3D
catalogue layout) and the OBJ files it names (centimetres, Y up, the model's front toward +Z,
as in Sweet Home 3D). Each model is loaded as one mesh (all parts merged, materials skipped) and
brought to the **object frame**: metres, Z up, standing on z = 0, its bounding box centred on
x = y = 0, its **front toward +y** (the side a person sits on or takes things from; a chair's
back is at -y), scaled per axis to the catalogue width (x), depth (y) and height (z), as Sweet
Home 3D itself shows it. The catalogue models are open surfaces (no inside), so each one is
rebuilt as a **closed solid**: its surface is rasterised into voxels (pitch 0.8 to 2 cm,
1/120 of its largest side), the shell thickened by one voxel, closed cavities and cells walled
in on 5 of the 6 axis directions filled (a sofa's body, a drawer unit; not the space under a
table or above a seat), the boundary extracted by surface nets and decimated (quadric,
fast-simplification, else open3d) to at most ``max_faces`` triangles, and the result scaled once
more to the catalogue box. Its signed distance is therefore meaningful (every edge is shared by
an even number of faces), which the collision metric and the occupancy grid need; thin parts
come out 1 to 2 cm thicker than modelled. Each item keeps ``id``, ``name``, the catalogue
``category`` (a room), a ``kind`` read from the name (chair, armchair, sofa, stool, bench, table,
desk, bed, storage, toilet, other), the seat height and seat rectangle of seats (the dominant
horizontal surface between 0.18 and 0.9 m, from a height map), and the top height.
Entries that can not be read are skipped and listed in ``library.skipped``.
``save(path)`` / :meth:`FurnitureLibrary.from_cache` keep it in one ``.npz`` (about 40 KB an
item) so training never re-parses OBJ files.

**Rooms** (:func:`synthesize_room` -> :class:`RoomSpec`). Deterministic for a seed (and the
motion). The swept volume is the posed body surface of every frame (the body asset's 4,000
vertices), thinned to one point per 1 cm voxel, plus a 5 cm distance grid of it (Euclidean
distance transform) for fast approximate gaps. Objects (2 to 6, the seat included) are drawn by
kind (chairs, tables, storage most often; one item once a room) and placed by rejection sampling
with a bounded number of tries: an anchor on the path (beside it, beyond its start or end, on
either side of a turn; around the body for a motion in place; a table or desk in front of a
seated person), a target gap drawn in 0.12-0.5 m, the object turned with its front to the path
(seats, storage, beds, desks; chairs sometimes side-on) or its long side along it (tables),
uniformly scaled by 0.92-1.08, then slid along the proposal direction until its gap (the grid
distance at the object's surface samples) meets the target. A proposal is kept when its gap
lies in [0.10, 0.60] m, its footprint keeps 3 cm from the other objects, and the exact signed
distance of the swept points near it (the object's closed mesh) is at least 3 cm (1.2 cm for a
seat under the buttocks). A thinned point stands for the dropped ones within 0.9 cm, so every
body vertex of every frame stays at least 2.1 cm (0.3 cm) clear of the furniture.

**Support.** Frames where the pelvis is 25 cm or more under standing height, the knees are bent
(< 135 deg), both ankles are near the floor (< 0.25 m) and the trunk is upright are *low*; the
longest run of them (at least 0.2 s) is a sit or a crouch. Decision: when the pelvis is at least
25 cm above the ankles and the buttocks (lowest point of the buttock vertices) at least 22 cm
above the floor, a seat (chair, armchair, sofa, stool or bench, uniformly scaled by 0.8-1.25 so
its seat is 2-4 cm under the buttocks) is placed under them, turned so the body faces the seat's
front; a seat that would touch the body in any frame is rejected and the next one is tried; if
none fits the window has no support (``support.type == "none"`` with the reason). A deeper
crouch (pelvis within 25 cm of the ankles) gets nothing: the feet carry the body. Lying (pelvis
under 0.35 m with the trunk near horizontal) has the floor as its support. The motion summary of
the spec says which (``activity``: walk, stand, sit, crouch, lie).

**Floor and walls.** A 5 cm slab with its top at z = 0 under the whole room, and (``walls``)
four 10 cm walls, 2.5 m high, around a rectangle aligned with the path's main direction that
holds the swept volume and the furniture with a margin of 0.15 to 0.8 m a side. The parts never
overlap or share a face (everything else stands 1 mm above the slab), so the concatenated mesh
keeps a meaningful inside. (Retargeted mocap soles dip up to 2-3 cm under z = 0 in about half the
frames; against the slab those frames count as collisions, so measure body-furniture collisions
with ``floor=False``.)

**Stored form.** ``RoomSpec.to_json()`` is the compact form (object ids, positions, yaws,
scales, the floor rectangle, a motion summary; about 1.5 KB); ``mesh(library)`` and
``scene(library)`` rebuild the geometry on the fly, bit for bit. An object's world vertices are
``Rz(yaw) (scale * v) + (x, y, 0.001)``.
:func:`room_scene_fn` gives the ``scene_fn(motion_window, seed)`` that
:class:`scenemi.data.corpus.CorpusWindows` calls per training window, and :func:`render_room` a PNG
(top view and perspective) of what the model learns from.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenemi.errors import InputError

__all__ = [
    "FurnitureItem", "FurnitureLibrary", "RoomSpec", "synthesize_room", "room_scene_fn", "RoomSceneFn",
    "render_room", "analyse_motion", "synthetic_sit_motion", "OBJ_TO_OBJECT", "KINDS", "SEAT_KINDS", "CONSTANTS",
]

log = logging.getLogger("scenemi")

# OBJ model frame (Y up, front +Z, centimetres) -> object frame (Z up, front +y): a rotation
OBJ_TO_OBJECT = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

KINDS = ("chair", "armchair", "sofa", "stool", "bench", "table", "desk", "bed", "storage", "toilet", "other")
SEAT_KINDS = ("chair", "armchair", "sofa", "stool", "bench")
# name keywords -> kind, first match wins (checked in the name, then in the category)
_KIND_WORDS = (
    ("bedside", "table"), ("nightstand", "table"), ("armchair", "armchair"), ("sofa", "sofa"),
    ("couch", "sofa"), ("bench", "bench"), ("stool", "stool"), ("chair", "chair"), ("seat", "chair"),
    ("desk", "desk"), ("table", "table"), ("bed", "bed"), ("bookcase", "storage"), ("shel", "storage"),
    ("cupboard", "storage"), ("wardrobe", "storage"), ("cabinet", "storage"), ("dresser", "storage"),
    ("toilet", "toilet"),
)
# how often a kind is drawn (per kind, shared by its items)
_KIND_WEIGHTS = {"chair": 3.0, "armchair": 1.5, "sofa": 1.5, "stool": 1.0, "bench": 1.0, "table": 2.5,
                 "desk": 1.0, "storage": 2.0, "bed": 0.8, "toilet": 0.3, "other": 0.5}
_FACING_KINDS = ("chair", "armchair", "sofa", "stool", "bench", "desk", "bed", "storage", "toilet", "other")

CONSTANTS = {
    "clearance_m": 0.03,          # exact signed distance of every swept point to a (non-support) object
    "support_clearance_m": 0.012,  # ... to the seat under the buttocks
    "reach_min_m": 0.10,          # gap between the swept volume and an object: [min, max]
    "reach_max_m": 0.60,
    "target_gap_m": (0.12, 0.50),  # proposals aim at a gap drawn in this range
    "object_gap_m": 0.03,         # between two objects' footprints
    "swept_voxel_m": 0.01,        # thinning of the swept points
    "sample_step_m": 0.025,       # object surface samples for the grid gap
    "low_pelvis_drop_m": 0.25,    # a low frame: pelvis this far under standing height ...
    "low_knee_deg": 135.0,        # ... knees bent more than this ...
    "low_ankle_m": 0.25,          # ... ankles under this height, trunk upright
    "crouch_pelvis_ankle_m": 0.25,  # pelvis nearer the ankles than this: a crouch, no seat
    "min_seat_m": 0.22,           # buttocks lower than this: no seat
    "seat_gap_m": (0.02, 0.04),   # seat top this far under the buttocks
    "seat_scale": (0.8, 1.25),    # uniform scale range of a seat fitted to the buttocks
    "object_scale": (0.92, 1.08),  # uniform scale range of other objects
    "lie_pelvis_m": 0.35,         # lying: pelvis under this, trunk near horizontal
    "floor_thickness_m": 0.05,
    "wall_thickness_m": 0.10,
    "wall_height_m": 2.5,
    "wall_margin_m": (0.15, 0.8),
}
# Parts of a room never share a face: objects and walls stand 1 mm above the floor slab's top
# (z = 0), and the short walls stop 1 mm short of the long ones. The ray-parity inside test of
# open3d (Scene.sdf) restarts a ray just past each hit, so it counts two coincident faces once and
# would call points above such a pair "inside".
_EPS_GAP = 0.001
_TURN_RATE = 0.6          # rad/s of smoothed heading: a turn
_CACHE_FORMAT = "scenemi-furniture-cache"
_CACHE_VERSION = 1
_SPEC_VERSION = 1


# ============================================================================ geometry helpers
def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _sample_triangles(tri: np.ndarray, step: float) -> np.ndarray:
    """Deterministic points on triangles (F, 3, 3): a barycentric grid no coarser than ``step``."""
    if len(tri) == 0:
        return np.zeros((0, 3))
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    longest = np.maximum.reduce([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                                 np.linalg.norm(a - c, axis=1)])
    k = np.maximum(1, np.ceil(longest / step).astype(np.int64))
    out = [tri.reshape(-1, 3)]
    for kk in np.unique(k):
        sel = k == kk
        i, j = np.meshgrid(np.arange(kk + 1), np.arange(kk + 1), indexing="ij")
        m = (i + j) <= kk
        u = (i[m] / kk)[None, :, None]
        w = (j[m] / kk)[None, :, None]
        A, B, C = a[sel][:, None], b[sel][:, None], c[sel][:, None]
        out.append((A + u * (B - A) + w * (C - A)).reshape(-1, 3))
    return np.concatenate(out)


def _fill_solid(occ: np.ndarray) -> np.ndarray:
    """Fill closed cavities, and cells walled in along at least 5 of the 6 axis directions."""
    from scipy import ndimage

    hits = np.zeros(occ.shape, np.int8)
    for ax in range(3):
        hits += np.maximum.accumulate(occ, axis=ax).astype(np.int8)
        hits += np.flip(np.maximum.accumulate(np.flip(occ, ax), axis=ax), ax).astype(np.int8)
    return occ | (hits >= 5) | ndimage.binary_fill_holes(occ)


def _surface_nets(occ: np.ndarray, origin: np.ndarray, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface between occupied and empty voxel centres (naive surface nets).

    ``occ[i, j, k]`` is the voxel centred at ``origin + pitch * (i, j, k)``. One vertex per dual cell
    with mixed corners (the mean of its sign-changing edge midpoints), one quad per sign-changing
    edge, wound so the normal points out. The result is closed (every edge has an even number of
    faces), possibly non-manifold where voxels touch along an edge only.
    """
    occ = np.pad(occ, 1)
    origin = np.asarray(origin, float) - pitch
    nx, ny, nz = occ.shape
    o = occ.astype(np.int8)
    corners = sum(o[i:nx - 1 + i, j:ny - 1 + j, k:nz - 1 + k] for i in (0, 1) for j in (0, 1) for k in (0, 1))
    active = (corners > 0) & (corners < 8)
    cid = np.full(active.shape, -1, np.int64)
    cells = np.argwhere(active)
    cid[active] = np.arange(len(cells))
    acc = np.zeros((len(cells), 3))
    cnt = np.zeros(len(cells))
    I, Jc, K = cells.T
    for ax in range(3):
        others = [a for a in range(3) if a != ax]
        for d1 in (0, 1):
            for d2 in (0, 1):
                off0 = [0, 0, 0]
                off0[others[0]], off0[others[1]] = d1, d2
                off1 = list(off0)
                off1[ax] = 1
                ch = occ[I + off0[0], Jc + off0[1], K + off0[2]] != occ[I + off1[0], Jc + off1[1], K + off1[2]]
                mid = cells[ch] + np.asarray(off0, float) + 0.5 * np.eye(3)[ax]
                acc[ch] += mid
                cnt[ch] += 1
    verts = origin + acc / cnt[:, None] * pitch
    faces = []
    for ax in range(3):
        sl0 = [slice(None)] * 3
        sl1 = [slice(None)] * 3
        sl0[ax], sl1[ax] = slice(None, -1), slice(1, None)
        a0, a1 = occ[tuple(sl0)], occ[tuple(sl1)]
        e = np.argwhere(a0 != a1)
        inside_low = a0[tuple(e.T)]
        i, j, k = e.T
        if ax == 0:
            q = [(i, j - 1, k - 1), (i, j, k - 1), (i, j, k), (i, j - 1, k)]
        elif ax == 1:
            q = [(i - 1, j, k - 1), (i - 1, j, k), (i, j, k), (i, j, k - 1)]
        else:
            q = [(i - 1, j - 1, k), (i, j - 1, k), (i, j, k), (i - 1, j, k)]
        q = np.stack([cid[c] for c in q], 1)
        q[~inside_low] = q[~inside_low][:, ::-1]
        faces.append(np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
    return verts, np.concatenate(faces)


def _odd_edges(faces: np.ndarray) -> int:
    """Edges with an odd number of faces (0 for a closed surface: parity inside tests work)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, c = np.unique(e, axis=0, return_counts=True)
    return int((c % 2 == 1).sum())


def _clean(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop degenerate faces, pairs of faces on the same three vertices (decimation folds thin
    parts into such pairs; a parity inside test counts a coincident pair once) and unused vertices.
    Removing a pair keeps every edge's face count even."""
    f = np.asarray(f, np.int64)
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    f = f[ok]
    key = np.sort(f, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if (cnt > 1).any():
        rank = np.zeros(len(f), np.int64)                 # occurrence number of each face in its group
        order = np.argsort(inv, kind="stable")
        starts = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        rank[order] = np.arange(len(f)) - np.repeat(starts, cnt)
        keep = rank >= 2 * (cnt[inv] // 2)                # drop the first 2 * (c // 2) of each group
        f = f[keep]
    used, inv = np.unique(f.reshape(-1), return_inverse=True)
    return np.asarray(v, float)[used], inv.reshape(-1, 3)


def _outside_errors(v: np.ndarray, f: np.ndarray, n: int = 4000) -> int:
    """Points around the bounding box (1 to 30 cm outside it) that the ray-parity inside test of
    open3d calls inside: 0 for a sound closed mesh. A defect (an odd edge, a folded pair of faces)
    shows up along whole lines of rays, so it reaches these points too."""
    lo, hi = v.min(0), v.max(0)
    q = np.random.default_rng(0).uniform(lo - 0.3, hi + 0.3, (n, 3))
    q = q[((q < lo - 0.01) | (q > hi + 0.01)).any(1)]
    d = _raycaster(v, f).compute_signed_distance(_o3(q), nsamples=3).numpy()
    return int((d < 0).sum())


def _decimate(v: np.ndarray, f: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to at most ``max_faces`` (fast-simplification, else open3d), kept closed:
    the first result with no open edge and no inside-test error around it; ValueError if none."""
    tries = []
    if len(f) <= max_faces:
        tries.append(lambda: (v, f))
    try:
        import fast_simplification

        tries.append(lambda: _clean(*fast_simplification.simplify(
            np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.int32), target_count=int(max_faces))))
    except ImportError:
        pass

    def o3d_decimate():
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
        m = m.simplify_quadric_decimation(int(max_faces))
        return _clean(np.asarray(m.vertices), np.asarray(m.triangles))

    tries.append(o3d_decimate)
    why = []
    for make in tries:
        dv, df = make()
        if len(df) == 0 or len(df) > max_faces:
            why.append(f"{len(df)} faces")
        elif _odd_edges(df):
            why.append(f"{_odd_edges(df)} open edges")
        elif _outside_errors(dv, df):
            why.append("inside test fails outside the object")
        else:
            return dv, df
    raise ValueError("no sound closed mesh after decimation (" + "; ".join(why) + ")")


def _solid_proxy(v: np.ndarray, f: np.ndarray, max_faces: int, pitch: float | None = None):
    """A closed, decimated solid around the surface (v, f) in the object frame; see the module doc."""
    from scipy import ndimage

    lo, hi = v.min(0), v.max(0)
    if pitch is None:
        pitch = float(np.clip((hi - lo).max() / 120.0, 0.008, 0.02))
    pts = _sample_triangles(v[f], 0.5 * pitch)
    org = lo - 2 * pitch
    idx = np.floor((pts - org) / pitch).astype(np.int64)
    occ = np.zeros(tuple(idx.max(0) + 3), bool)
    occ[tuple(idx.T)] = True
    occ = ndimage.binary_dilation(occ)
    occ = _fill_solid(occ)
    sv, sf = _surface_nets(occ, org + 0.5 * pitch, pitch)
    return _decimate(sv, sf, max_faces)


def _normalise(v: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Scale per axis to ``size`` (w, d, h), centre x/y on 0, base on z = 0."""
    lo, hi = v.min(0), v.max(0)
    ext = np.maximum(hi - lo, 1e-9)
    out = (v - lo) * (size / ext)
    out[:, :2] -= size[:2] / 2
    return out


def _raycaster(v: np.ndarray, f: np.ndarray):
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
    return rc


def _o3(x):
    import open3d as o3d

    return o3d.core.Tensor(np.ascontiguousarray(x, np.float32))


def _height_map(rc, size: np.ndarray, step: float = 0.02):
    """Top surface height of each (x, y) column (NaN where no surface), and the column centres."""
    xs = np.arange(-size[0] / 2 + step / 2, size[0] / 2, step)
    ys = np.arange(-size[1] / 2 + step / 2, size[1] / 2, step)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    top = size[2] + 1.0
    rays = np.stack([X.ravel(), Y.ravel(), np.full(X.size, top), np.zeros(X.size), np.zeros(X.size),
                     -np.ones(X.size)], 1)
    t = rc.cast_rays(_o3(rays))["t_hit"].numpy().astype(float)
    h = np.where(np.isfinite(t), top - t, np.nan).reshape(X.shape)
    return h, X, Y


def _plateau(h: np.ndarray, lo: float, hi: float, bin_m: float = 0.01):
    """The most common height in [lo, hi] (1 cm bins, 3-bin smoothing), or None."""
    vals = h[np.isfinite(h) & (h >= lo) & (h <= hi)]
    if len(vals) == 0:
        return None
    edges = np.arange(lo, hi + bin_m, bin_m)
    cnt, _ = np.histogram(vals, edges)
    sm = np.convolve(cnt, [1, 1, 1], mode="same")
    i = int(np.argmax(sm))
    sel = vals[(vals >= edges[max(i - 1, 0)]) & (vals < edges[min(i + 2, len(edges) - 1)])]
    return float(np.median(sel)) if len(sel) else None


def _kind_of(name: str, category: str) -> str:
    for text in (name.lower(), category.lower()):
        for word, kind in _KIND_WORDS:
            if word in text:
                return kind
        if text in KINDS:
            return text
    return "other"


# ============================================================================ the library
@dataclass(eq=False)
class FurnitureItem:
    """One furniture model in the object frame (metres, z up, base z = 0, centred, front +y)."""

    id: str
    name: str
    category: str
    kind: str
    vertices: np.ndarray          # (V, 3) float32
    faces: np.ndarray             # (F, 3) int32
    size: np.ndarray              # (3,) width (x), depth (y), height (z) in metres (= catalogue)
    seat_height: float | None = None   # seats: height of the seat surface
    seat_box: tuple | None = None      # seats: (xmin, ymin, xmax, ymax) of the seat surface
    top_height: float | None = None    # dominant horizontal top surface (table top, mattress)
    source: str = ""                   # the OBJ path relative to the library folder
    _rc: object = field(default=None, repr=False)
    _samples: np.ndarray | None = field(default=None, repr=False)

    def meta(self) -> dict:
        return {"id": self.id, "name": self.name, "category": self.category, "kind": self.kind,
                "size": [float(x) for x in self.size],
                "seat_height": None if self.seat_height is None else float(self.seat_height),
                "seat_box": None if self.seat_box is None else [float(x) for x in self.seat_box],
                "top_height": None if self.top_height is None else float(self.top_height),
                "source": self.source, "vertices": int(len(self.vertices)), "faces": int(len(self.faces))}

    def mesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices.astype(np.float64), self.faces, process=False)

    @property
    def raycaster(self):
        """open3d RaycastingScene of the item (object frame), built once."""
        if self._rc is None:
            self._rc = _raycaster(self.vertices, self.faces)
        return self._rc

    def sdf(self, points) -> np.ndarray:
        """Signed distance (object frame, unscaled), negative inside."""
        p = np.asarray(points, float).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros(0)
        return self.raycaster.compute_signed_distance(_o3(p), nsamples=3).numpy().astype(float)

    @property
    def samples(self) -> np.ndarray:
        """Points on the surface, one per 2.5 cm cell (for the approximate gaps)."""
        if self._samples is None:
            step = CONSTANTS["sample_step_m"]
            surf = _sample_triangles(self.vertices.astype(float)[self.faces], step)
            key = np.floor(surf / step).astype(np.int64)
            _, first = np.unique(key, axis=0, return_index=True)
            self._samples = surf[np.sort(first)]
        return self._samples

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_rc"] = None
        return d


def _read_index(root: Path) -> list[dict]:
    path = root / "INDEX.tsv"
    if not path.is_file():
        raise InputError(path, "furniture index not found (a folder with INDEX.tsv and OBJ files)")
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(fh, delimiter="\t") if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(path, "empty index")
    cols = ("id", "name", "category", "obj", "width_cm", "depth_cm", "height_cm")
    header = [c.strip().lower() for c in rows[0]]
    if "id" in header and "obj" in header:
        missing = [c for c in cols if c not in header]
        if missing:
            raise InputError(path, f"index header lacks columns {missing}")
        pos = [header.index(c) for c in cols]
        rows = rows[1:]
    else:
        pos = list(range(len(cols)))
    out = []
    for n, r in enumerate(rows, start=2):
        rec = {c: (r[p].strip() if p < len(r) else "") for c, p in zip(cols, pos)}
        rec["line"] = n
        out.append(rec)
    return out


class FurnitureLibrary:
    """Furniture models for synthetic rooms; :meth:`load` a catalogue folder or :meth:`from_cache`."""

    def __init__(self, items, skipped=(), info: dict | None = None):
        self.items: list[FurnitureItem] = list(items)
        self.skipped: list[tuple[str, str]] = [tuple(s) for s in skipped]
        self.info = dict(info or {})
        self._by_id = {it.id: it for it in self.items}
        if len(self._by_id) != len(self.items):
            raise InputError(None, "furniture ids must be unique")

    # ---------------------------------------------------------------- access
    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self):
        return iter(self.items)

    def __getitem__(self, item_id) -> FurnitureItem:
        try:
            return self._by_id[str(item_id)]
        except KeyError:
            raise KeyError(f"furniture id {item_id!r} is not in this library ({len(self)} items)") from None

    def __contains__(self, item_id) -> bool:
        return str(item_id) in self._by_id

    @functools.cached_property
    def fingerprint(self) -> str:
        """Short hash of the ids and the geometry (a spec records the library it was built on)."""
        h = hashlib.sha1()
        for it in self.items:
            h.update(f"{it.id}|{len(it.vertices)}|{len(it.faces)};".encode())
            h.update(np.ascontiguousarray(it.vertices, np.float32).tobytes())
            h.update(np.ascontiguousarray(it.faces, np.int32).tobytes())
        return h.hexdigest()[:12]

    def __repr__(self) -> str:
        kinds = {}
        for it in self.items:
            kinds[it.kind] = kinds.get(it.kind, 0) + 1
        return f"FurnitureLibrary({len(self)} items {kinds}, {len(self.skipped)} skipped)"

    # ---------------------------------------------------------------- loading
    @classmethod
    def load(cls, root: str | os.PathLike, max_faces: int = 1500, *, pitch: float | None = None,
             ids=None) -> "FurnitureLibrary":
        """Read ``root/INDEX.tsv`` and its OBJ files (see the module doc for the frame and the solids).

        Args:
            root: the catalogue folder.
            max_faces: at most this many triangles per item.
            pitch: voxel size of the solid rebuild (default: 1/120 of the largest side, 0.8-2 cm).
            ids: only these ids (default: all).
        A broken entry (missing or unreadable OBJ, no faces, bad size) is skipped, logged and
        listed in ``skipped`` as ``(id, reason)``.
        """
        import trimesh

        root = Path(root)
        rows = _read_index(root)
        want = None if ids is None else {str(i) for i in ids}
        items, skipped = [], []
        t0 = time.perf_counter()
        for r in rows:
            rid = r["id"] or f"line{r['line']}"
            if want is not None and rid not in want:
                continue
            try:
                size = np.array([float(r["width_cm"]), float(r["depth_cm"]), float(r["height_cm"])]) / 100.0
                if not (np.isfinite(size).all() and (size > 0).all()):
                    raise ValueError(f"bad catalogue size {size * 100} cm")
                if rid in {it.id for it in items}:
                    raise ValueError("duplicate id")
                obj = root / r["obj"]
                if not r["obj"] or not obj.is_file():
                    raise ValueError(f"OBJ file {r['obj']!r} not found")
                m = trimesh.load(str(obj), force="mesh", skip_materials=True, process=False)
                if isinstance(m, trimesh.Scene):
                    geoms = [g for g in m.dump() if isinstance(g, trimesh.Trimesh)]
                    m = trimesh.util.concatenate(geoms) if geoms else None
                if m is None or getattr(m, "faces", None) is None or len(m.faces) == 0:
                    raise ValueError("no faces")
                v = np.asarray(m.vertices, float)
                f = np.asarray(m.faces, np.int64)
                if not np.isfinite(v).all():
                    raise ValueError("non-finite vertices")
                v, f = _clean(v, f)
                if len(f) == 0:
                    raise ValueError("only degenerate faces")
                v = _normalise((v / 100.0) @ OBJ_TO_OBJECT.T, size)
                pv, pf = _solid_proxy(v, f, max_faces, pitch)
                pv = _normalise(pv, size)
                items.append(_make_item(rid, r["name"], r["category"], pv, pf, size, r["obj"]))
            except Exception as exc:  # a broken entry is skipped, never fatal
                reason = f"{type(exc).__name__}: {exc}"
                skipped.append((rid, reason))
                log.warning("furniture %s (%s) skipped: %s", rid, r.get("name", ""), reason)
        if not items:
            raise InputError(root / "INDEX.tsv", f"no usable furniture ({len(skipped)} entries skipped)")
        info = {"max_faces": int(max_faces), "pitch": pitch, "load_s": round(time.perf_counter() - t0, 2)}
        return cls(items, skipped, info)

    # ---------------------------------------------------------------- cache
    def save(self, path: str | os.PathLike) -> None:
        """One compressed ``.npz``: concatenated vertices / faces, offsets, and a JSON ``meta``."""
        from scenemi.core.io.atomic import write_npz

        vo = np.cumsum([0] + [len(it.vertices) for it in self.items])
        fo = np.cumsum([0] + [len(it.faces) for it in self.items])
        meta = {"format": _CACHE_FORMAT, "version": _CACHE_VERSION, "info": self.info,
                "items": [it.meta() for it in self.items], "skipped": [list(s) for s in self.skipped]}
        write_npz(path, meta=meta,
                  vertices=np.concatenate([it.vertices for it in self.items]).astype(np.float32),
                  faces=np.concatenate([it.faces for it in self.items]).astype(np.int32),
                  vertex_offsets=vo.astype(np.int64), face_offsets=fo.astype(np.int64))

    @classmethod
    def open(cls, path: str | os.PathLike) -> "FurnitureLibrary":
        """A cache file (:meth:`from_cache`) or a catalogue folder (:meth:`load`)."""
        return cls.from_cache(path) if Path(path).is_file() else cls.load(path)

    @classmethod
    def from_cache(cls, path: str | os.PathLike) -> "FurnitureLibrary":
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "furniture cache not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                V, F = z["vertices"], z["faces"]
                vo, fo = z["vertex_offsets"], z["face_offsets"]
        except Exception as exc:
            raise InputError(path, f"not a furniture cache ({type(exc).__name__}: {exc})") from None
        if meta.get("format") != _CACHE_FORMAT:
            raise InputError(path, f"not a furniture cache (format {meta.get('format')!r})")
        if meta.get("version") != _CACHE_VERSION:
            raise InputError(path, f"furniture cache version {meta.get('version')}, this code reads {_CACHE_VERSION}")
        if len(vo) != len(meta["items"]) + 1 or len(fo) != len(vo):
            raise InputError(path, "furniture cache offsets do not match its items")
        items = []
        for i, m in enumerate(meta["items"]):
            items.append(FurnitureItem(
                id=m["id"], name=m["name"], category=m["category"], kind=m["kind"],
                vertices=np.array(V[vo[i]:vo[i + 1]], np.float32), faces=np.array(F[fo[i]:fo[i + 1]], np.int32),
                size=np.array(m["size"], float), seat_height=m["seat_height"],
                seat_box=None if m["seat_box"] is None else tuple(m["seat_box"]), top_height=m["top_height"],
                source=m.get("source", "")))
        return cls(items, [tuple(s) for s in meta.get("skipped", [])], meta.get("info", {}))


def _make_item(rid, name, category, v, f, size, source) -> FurnitureItem:
    kind = _kind_of(name, category)
    item = FurnitureItem(id=str(rid), name=name, category=category, kind=kind,
                         vertices=np.asarray(v, np.float32), faces=np.asarray(f, np.int32),
                         size=np.asarray(size, float), source=source)
    h, X, Y = _height_map(item.raycaster, item.size)
    item.top_height = _plateau(h, 0.3 * item.size[2], item.size[2] + 1e-6)
    if kind in SEAT_KINDS:
        seat = _plateau(h, 0.18, 0.9)
        if seat is not None:
            sel = np.isfinite(h) & (np.abs(h - seat) < 0.025)
            if sel.sum() * 0.02 * 0.02 >= 0.03:          # at least 0.03 m^2 of seat
                item.seat_height = seat
                item.seat_box = (float(X[sel].min() - 0.01), float(Y[sel].min() - 0.01),
                                 float(X[sel].max() + 0.01), float(Y[sel].max() + 0.01))
    return item


# ============================================================================ the motion
@functools.lru_cache(maxsize=1)
def _default_body():
    from scenemi.core.body import BodyModel

    return BodyModel.load()


def _buttocks(body) -> np.ndarray:
    """The buttock vertices: on the rest mesh (pelvis at the origin, y up, facing +z) those behind
    the pelvis (z < -1 cm), 2 to 25 cm under it, within 17 cm of the mid-plane."""
    key = "rooms_buttocks"
    m = body._cache.get(key)
    if m is None:
        v = body.vertices.cpu().numpy()
        m = (v[:, 1] > -0.25) & (v[:, 1] < -0.02) & (v[:, 2] < -0.01) & (np.abs(v[:, 0]) < 0.17)
        body._cache[key] = m
    return m


def _posed_vertices(motion, body) -> np.ndarray:
    return body.pose(motion.local_rotmats.astype(np.float32), motion.transl.astype(np.float32), motion.skeleton)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _knee_angles(j: np.ndarray) -> np.ndarray:
    from scenemi.core.skeleton import JOINT_INDEX as J

    out = []
    for h, k, a in (("l_hip", "l_knee", "l_ankle"), ("r_hip", "r_knee", "r_ankle")):
        u = j[:, J[h]] - j[:, J[k]]
        v = j[:, J[a]] - j[:, J[k]]
        c = (u * v).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-9)
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return np.mean(out, 0)


def _smooth(x: np.ndarray, k: int = 9) -> np.ndarray:
    if len(x) < 3:
        return x.copy()
    k = max(1, min(k, len(x)) // 2 * 2 + 1)
    pad = np.concatenate([np.repeat(x[:1], k // 2, 0), x, np.repeat(x[-1:], k // 2, 0)])
    ker = np.ones(k) / k
    return np.stack([np.convolve(pad[:, i], ker, mode="valid") for i in range(x.shape[1])], 1)


def analyse_motion(motion, vertices: np.ndarray, body) -> dict:
    """Path, facing, turns and the support the motion implies (see the module doc).

    Returns a dict with JSON-able ``summary`` and numpy arrays for placement (``path``, ``tangent``,
    ``turn_rate``, ``facing``).
    """
    from scenemi.core.skeleton import JOINT_INDEX as J

    j = motion.joints
    T = len(j)
    fps = float(motion.fps)
    pel = j[:, 0]
    off = motion.skeleton.offsets
    stand = abs(off[J["l_hip"], 1]) + np.linalg.norm(off[J["l_knee"]]) + np.linalg.norm(off[J["l_ankle"]]) + 0.075
    # facing: the pelvis' canonical +z (forward) in the world
    fwd = motion.local_rotmats[:, 0] @ np.array([0.0, 0.0, 1.0])
    facing = fwd[:, :2] / np.maximum(np.linalg.norm(fwd[:, :2], axis=1, keepdims=True), 1e-9)
    path = pel[:, :2]
    sp = _smooth(path)
    vel = np.gradient(sp, axis=0) * fps if T > 1 else np.zeros((T, 2))
    speed = np.linalg.norm(vel, axis=1)
    moving = speed > 0.2
    tangent = np.where(moving[:, None], vel / np.maximum(speed[:, None], 1e-9), facing)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    # turning: the heading smoothed over half a second (steps sway it), in rad/s
    turn_rate = np.gradient(_smooth(heading[:, None], int(0.5 * fps))[:, 0]) * fps if T > 1 else np.zeros(T)
    turn_rate = np.where(moving, turn_rate, 0.0)
    path_len = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if T > 1 else 0.0

    knee = _knee_angles(j)
    ankles = j[:, [J["l_ankle"], J["r_ankle"]], 2].max(1)
    trunk = j[:, J["spine3"]] - pel
    upright = trunk[:, 2] / np.maximum(np.linalg.norm(trunk, axis=1), 1e-9)
    C = CONSTANTS
    min_run = max(3, int(round(0.2 * fps)))
    low = (pel[:, 2] < stand - C["low_pelvis_drop_m"]) & (knee < C["low_knee_deg"]) & \
          (ankles < C["low_ankle_m"]) & (upright > 0.6)
    lying = (pel[:, 2] < C["lie_pelvis_m"]) & (upright < 0.5)
    summary = {"frames": int(T), "fps": fps, "path_length_m": round(path_len, 3),
               "pelvis_z": [round(float(pel[:, 2].min()), 3), round(float(pel[:, 2].max()), 3)],
               "standing_pelvis_m": round(float(stand), 3)}
    support = {"type": "none"}
    activity = "walk" if path_len > 0.5 else "stand"
    lie_runs = [r for r in _runs(lying) if r[1] - r[0] >= min_run]
    low_runs = [r for r in _runs(low) if r[1] - r[0] >= min_run]
    if lie_runs:
        a, b = max(lie_runs, key=lambda r: r[1] - r[0])
        activity = "lie"
        support = {"type": "floor", "frames": [int(a), int(b - 1)]}
    elif low_runs:
        a, b = max(low_runs, key=lambda r: (r[1] - r[0], -pel[r[0]:r[1], 2].min()))
        seg = np.arange(a, b)
        zmin = pel[seg, 2].min()
        frames = seg[pel[seg, 2] <= zmin + 0.05]
        hv = vertices[frames][:, _buttocks(body)]                        # (n, B, 3)
        bz = float(hv[..., 2].min())
        # contact patch: buttock points within 4 cm of each frame's lowest one
        lowest = hv[..., 2].min(1, keepdims=True)
        patch = hv[hv[..., 2] <= lowest + 0.04]
        bxy = patch[:, :2].mean(0)
        above_ankles = float((pel[frames, 2] - j[frames][:, [J["l_ankle"], J["r_ankle"]], 2].mean(1)).min())
        f = facing[frames].mean(0)
        f = f / max(np.linalg.norm(f), 1e-9)
        support = {"frames": [int(frames[0]), int(frames[-1])], "buttock_z": round(bz, 4),
                   "buttock_xy": [round(float(x), 4) for x in bxy],
                   "facing_yaw": round(float(math.atan2(-f[0], f[1])), 4),
                   "pelvis_above_ankles_m": round(above_ankles, 3)}
        if above_ankles < C["crouch_pelvis_ankle_m"]:
            activity = "crouch"
            support.update(type="none", reason="deep crouch: the feet carry the body")
        elif bz < C["min_seat_m"]:
            activity = "crouch"
            support.update(type="none", reason=f"buttocks {bz:.2f} m above the floor: too low for a seat")
        else:
            activity = "sit"
            support["type"] = "seat"
    summary["activity"] = activity
    summary["support"] = support
    return {"summary": summary, "path": path, "tangent": tangent, "turn_rate": turn_rate, "facing": facing,
            "moving": moving, "path_length": path_len}


class _Swept:
    """The swept body surface: the points thinned to one per ``voxel`` (exact checks) and a coarse
    distance grid (5 cm cells, Euclidean distance transform) for fast approximate gaps."""

    def __init__(self, vertices: np.ndarray, voxel: float, grid: float = 0.05, reach: float = 1.2):
        from scipy import ndimage

        p = np.asarray(vertices, np.float64).reshape(-1, 3)
        key = np.floor(p / voxel).astype(np.int64)
        key -= key.min(0)
        dims = key.max(0) + 1
        flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
        _, first = np.unique(flat, return_index=True)
        self.points = p[np.sort(first)]
        self.lo, self.hi = self.points.min(0), self.points.max(0)
        self.grid = grid
        self.origin = np.array([self.lo[0] - reach, self.lo[1] - reach, min(self.lo[2], 0.0) - grid])
        top = max(self.hi[2], 0.5) + 0.6
        shape = np.ceil((np.array([self.hi[0] + reach, self.hi[1] + reach, top]) - self.origin) / grid).astype(int) + 1
        idx = np.floor((self.points - self.origin) / grid).astype(np.int64)
        occ = np.zeros(tuple(shape), bool)
        occ[tuple(idx.T)] = True
        self.dist = ndimage.distance_transform_edt(~occ, sampling=grid).astype(np.float32)
        self.shape = np.array(shape)

    def gap(self, points: np.ndarray) -> float:
        """Approximate smallest distance of ``points`` to the swept surface (about +-3 cm)."""
        idx = np.floor((points - self.origin) / self.grid).astype(np.int64)
        inside = ((idx >= 0) & (idx < self.shape)).all(1)
        if not inside.any():
            return math.inf
        idx = idx[inside]
        return max(float(self.dist[idx[:, 0], idx[:, 1], idx[:, 2]].min()) - 0.5 * self.grid, 0.0)

    def crop(self, lo, hi) -> np.ndarray:
        p = self.points
        m = (p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0]) & (p[:, 1] >= lo[1]) & (p[:, 1] <= hi[1]) & (p[:, 2] <= hi[2])
        return p[m]


# ============================================================================ placement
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
    C = CONSTANTS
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
    C = CONSTANTS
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


# ============================================================================ the spec
@dataclass
class RoomSpec:
    """A synthetic room in its compact stored form (rebuilt into geometry on the fly).

    ``objects``: dicts ``{id, name, category, kind, position [x, y], yaw, scale, role, gap}``;
    world vertices are ``Rz(yaw) (scale * v) + (x, y, 0)`` of the item's object-frame vertices
    (front +y, base z = 0). ``floor``: ``{center [x, y], size [sx, sy], yaw, thickness}`` (top at
    z = 0). ``walls``: None or ``{height, thickness}`` (around the floor rectangle, outside it).
    ``motion``: the summary of :func:`analyse_motion` plus swept bounds; ``seed`` the seed.
    """

    objects: list
    floor: dict
    walls: dict | None
    seed: object
    motion: dict = field(default_factory=dict)
    library: str = ""
    version: int = _SPEC_VERSION

    # ---------------------------------------------------------------- stored form
    def to_dict(self) -> dict:
        return {"version": self.version, "seed": self.seed, "library": self.library, "objects": self.objects,
                "floor": self.floor, "walls": self.walls, "motion": self.motion}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_json(cls, data) -> "RoomSpec":
        """From :meth:`to_json`'s string (or its dict)."""
        d = json.loads(data) if isinstance(data, (str, bytes)) else dict(data)
        if d.get("version") != _SPEC_VERSION:
            raise InputError(None, f"room spec version {d.get('version')}, this code reads {_SPEC_VERSION}")
        return cls(objects=d["objects"], floor=d["floor"], walls=d.get("walls"), seed=d.get("seed"),
                   motion=d.get("motion", {}), library=d.get("library", ""), version=d["version"])

    def __eq__(self, other) -> bool:
        return isinstance(other, RoomSpec) and self.to_json() == other.to_json()

    # ---------------------------------------------------------------- geometry
    def parts(self, library: FurnitureLibrary, floor: bool = True, walls: bool = True) -> list[tuple]:
        """``(label, kind, vertices (V, 3) float64, faces (F, 3))`` per part, in the world frame."""
        if self.library and library.fingerprint != self.library:
            log.warning("room spec was built on furniture library %s, rebuilding it with %s",
                        self.library, library.fingerprint)
        out = []
        for o in self.objects:
            it = library[o["id"]]
            v = (it.vertices.astype(np.float64) * float(o["scale"])) @ _rz(float(o["yaw"])).T
            v = v + np.array([o["position"][0], o["position"][1], _EPS_GAP])
            out.append((o["name"], o["kind"], v, it.faces.astype(np.int64)))
        boxes = []
        if floor:
            boxes.append(("floor", "floor", self._floor_box()))
        if walls and self.walls:
            boxes.extend(("wall", "wall", b) for b in self._wall_boxes())
        for label, kind, (ext, tf) in boxes:
            v, f = _box(ext, tf)
            out.append((label, kind, v, f))
        return out

    def mesh(self, library: FurnitureLibrary, floor: bool = True, walls: bool = True):
        """All parts concatenated into one ``trimesh.Trimesh`` (world frame, closed parts)."""
        import trimesh

        vs, fs, n = [], [], 0
        for _, _, v, f in self.parts(library, floor, walls):
            vs.append(v)
            fs.append(f + n)
            n += len(v)
        if not vs:
            return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
        return trimesh.Trimesh(np.concatenate(vs), np.concatenate(fs), process=False)

    def scene(self, library: FurnitureLibrary, floor: bool = True, walls: bool = True):
        """A :class:`scenemi.core.scene.Scene` of the room (signed: every part is closed)."""
        from scenemi.core.scene import Scene

        m = self.mesh(library, floor, walls)
        if len(m.faces) == 0:
            return Scene.empty()
        s = Scene.from_mesh(m)
        s.source = f"room(seed={self.seed})"
        return s

    def _floor_box(self):
        fl = self.floor
        th = float(fl["thickness"])
        tf = np.eye(4)
        tf[:3, :3] = _rz(float(fl["yaw"]))
        tf[:3, 3] = [fl["center"][0], fl["center"][1], -th / 2]
        return np.array([fl["size"][0], fl["size"][1], th]), tf

    def _wall_boxes(self):
        fl, w = self.floor, self.walls
        sx, sy = float(fl["size"][0]), float(fl["size"][1])
        t, h = float(w["thickness"]), float(w["height"])
        R = _rz(float(fl["yaw"]))
        c = np.array([fl["center"][0], fl["center"][1], 0.0])
        out = []
        g = _EPS_GAP               # no two faces coincide (see _EPS_GAP)
        for ext, off in (((sx + 2 * t, t, h), (0, sy / 2 + t / 2)), ((sx + 2 * t, t, h), (0, -sy / 2 - t / 2)),
                         ((t, sy - 2 * g, h - g), (sx / 2 + t / 2, 0)), ((t, sy - 2 * g, h - g), (-sx / 2 - t / 2, 0))):
            tf = np.eye(4)
            tf[:3, :3] = R
            tf[:3, 3] = c + R @ np.array([off[0], off[1], g + ext[2] / 2])
            out.append((np.array(ext, float), tf))
        return out


def _box(ext, tf) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    b = trimesh.creation.box(extents=ext, transform=tf)
    return np.asarray(b.vertices, float), np.asarray(b.faces, np.int64)


# ============================================================================ the room
def synthesize_room(motion_window, library: FurnitureLibrary, seed, body=None, *, n_objects=(2, 6),
                    walls: bool = True, vertices: np.ndarray | None = None, max_tries: int = 10) -> RoomSpec:
    """Furniture around a motion (world frame, z up, floor z = 0); deterministic for ``seed``.

    Args:
        motion_window: a :class:`scenemi.core.motion.Motion`.
        library: a :class:`FurnitureLibrary`.
        seed: anything ``numpy.random.default_rng`` takes (an int); stored in the spec.
        body: the :class:`scenemi.core.body.BodyModel` of the swept volume (default: the shipped asset).
        n_objects: (min, max) furniture count, the support seat included; the count is drawn in
            this range, and fewer are placed where no proposal passes in ``max_tries`` per object.
        walls: add four walls around the room.
        vertices: the posed body vertices (T, V, 3) if already at hand.
    """
    C = CONSTANTS
    body = _default_body() if body is None else body
    if len(library) == 0:
        raise InputError(None, "the furniture library is empty")
    rng = np.random.default_rng(seed)
    verts = _posed_vertices(motion_window, body) if vertices is None else np.asarray(vertices)
    info = analyse_motion(motion_window, verts, body)
    swept = _Swept(verts, C["swept_voxel_m"])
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
    # roles for the rest
    has_turns = bool((np.abs(info["turn_rate"]) > _TURN_RATE).any())
    static = info["path_length"] < 0.5
    used = {p.item.id for p in placed}
    want_front = bool(placed) and rng.random() < 0.6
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
                    library=library.fingerprint)


def synthetic_sit_motion(n_stand: int = 10, n_down: int = 20, n_hold: int = 30, knee_deg: float = 90.0,
                         skeleton=None, fps: float = 30.0):
    """A person facing +y sits down and stays seated (hips and knees bent to 90 deg, the feet
    planted at the origin): no mocap of ours sits, so tests and the room renders use this."""
    from scenemi.core import rotations as rot
    from scenemi.core.motion import Motion
    from scenemi.core.skeleton import JOINT_INDEX as J, Skeleton, fk_numpy
    from scenemi.data.synthetic import UPRIGHT_FACING_Y

    T = n_stand + n_down + n_hold
    s = np.concatenate([np.zeros(n_stand), 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n_down)), np.ones(n_hold)])
    aa = np.zeros((T, 22, 3))
    for j in ("l_hip", "r_hip"):
        aa[:, J[j], 0] = -np.radians(90.0) * s          # thighs forward
    for j in ("l_knee", "r_knee"):
        aa[:, J[j], 0] = np.radians(knee_deg) * s       # shins down
    aa[:, J["spine1"], 0] = 0.15 * s                    # a slight forward lean
    for j, sign in (("l_shoulder", -1), ("r_shoulder", 1)):
        aa[:, J[j], 2] = sign * np.radians(70.0)        # arms down
    R = rot.axis_angle_to_matrix(aa)
    R[:, 0] = UPRIGHT_FACING_Y @ R[:, 0]
    sk = skeleton or Skeleton.default()
    j0 = fk_numpy(R, np.zeros((T, 3)), sk)
    ankles = j0[:, [J["l_ankle"], J["r_ankle"]]].mean(1)
    transl = np.array([0.0, 0.0, 0.085]) - ankles
    return Motion(R, transl, sk, fps, meta={"source": "synthetic_sit_motion"})


class RoomSceneFn:
    """``(motion_window, seed) -> Scene``: a synthetic room per training window (picklable)."""

    def __init__(self, library: FurnitureLibrary, body=None, **kw):
        self.library = library
        self.body = body
        self.kw = kw

    def spec(self, motion_window, seed) -> RoomSpec:
        return synthesize_room(motion_window, self.library, seed, self.body, **self.kw)

    def __call__(self, motion_window, seed):
        return self.spec(motion_window, seed).scene(self.library)


def room_scene_fn(library: FurnitureLibrary, body=None, **kw) -> RoomSceneFn:
    """The ``scene_fn(motion_window, seed)`` for :class:`scenemi.data.corpus.CorpusWindows`;
    ``kw`` goes to :func:`synthesize_room` (``n_objects``, ``walls``)."""
    return RoomSceneFn(library, body, **kw)


# ============================================================================ rendering
_KIND_COLORS = {"chair": "#d9822b", "armchair": "#c4572f", "sofa": "#a34a6b", "stool": "#e0a93b",
                "bench": "#b88b4a", "table": "#4a7fb5", "desk": "#3f6d8f", "bed": "#7a6bb0",
                "storage": "#5e9c6b", "toilet": "#8aa0a8", "other": "#999999", "floor": "#e9e6df",
                "wall": "#b9b4aa"}


def _mid_support(spec) -> int | None:
    sup = spec.motion.get("support", {})
    return int(round((sup["frames"][0] + sup["frames"][1]) / 2)) if "frames" in sup else None


def _camera_azimuth(spec, parts, bodies) -> float:
    """The azimuth (degrees, matplotlib's) that looks at the bodies past the least furniture;
    for a seated motion, from in front of the body (45 deg to either side)."""
    b = bodies.reshape(-1, 3)[:, :2].mean(0)
    best, best_az = math.inf, -60.0
    sup = spec.motion.get("support", {})
    if sup.get("type") == "seat" and "facing_yaw" in sup:
        front = math.degrees(sup["facing_yaw"]) + 90.0
        candidates = [front + d for d in (-45.0, 45.0, -70.0, 70.0, -100.0, 100.0)]
    else:
        candidates = np.arange(-60.0, 300.0, 15.0)
    for az in candidates:
        cam = np.array([math.cos(math.radians(az)), math.sin(math.radians(az))])
        score = 0.0
        for label, kind, v, f in parts:
            if kind in ("floor", "wall"):
                continue
            rel = v[:, :2].mean(0) - b
            ahead = rel @ cam
            if ahead > 0:
                side = abs(rel @ np.array([-cam[1], cam[0]]))
                width = np.ptp(v[:, :2] @ np.array([-cam[1], cam[0]]))
                score += v[:, 2].max() ** 2 * width * math.exp(-max(side - width / 2, 0) / 0.5) / (1 + ahead)
        score += 1e-3 * abs(math.remainder(math.radians(az + 60), 2 * math.pi))   # prefer the default
        if score < best:
            best, best_az = score, float(az)
    return best_az


def render_room(spec: RoomSpec, library: FurnitureLibrary, motion_window, path, body=None, *,
                n_bodies: int = 4, title: str | None = None, dpi: int = 80) -> None:
    """PNG: top view (footprints, labels with heights, pelvis path, body silhouettes) and a
    perspective view (furniture and bodies at a few frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    body = _default_body() if body is None else body
    verts = _posed_vertices(motion_window, body)
    T = len(verts)
    frames = np.unique(np.linspace(0, T - 1, n_bodies).round().astype(int))
    sup = spec.motion.get("support", {})
    if "frames" in sup and n_bodies >= 3:          # first, last, the middle of the support run
        mid = _mid_support(spec)
        rest = np.linspace(0, T - 1, n_bodies).round().astype(int)[1:-1]
        rest = rest[np.argsort(np.abs(rest - mid))][1:] if len(rest) > 1 else rest[:0]
        frames = np.unique(np.concatenate([[0, T - 1, mid], rest]))
    bfaces = body.faces.cpu().numpy()
    parts = spec.parts(library, floor=True, walls=True)
    fig = plt.figure(figsize=(13, 6.2), dpi=dpi)
    ax = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d", computed_zorder=False)
    # ---- top view
    for label, kind, v, f in parts:
        if kind == "floor":
            ax.add_collection(PolyCollection(v[f][:, :, :2], facecolors=_KIND_COLORS["floor"], edgecolors="none",
                                             zorder=0))
    for label, kind, v, f in parts:
        if kind == "floor":
            continue
        ax.add_collection(PolyCollection(v[f][:, :, :2], facecolors=_KIND_COLORS.get(kind, "#999"),
                                         edgecolors="none", alpha=0.9, zorder=2))
    for o, (label, kind, v, f) in zip(spec.objects, parts):
        c = v[:, :2].mean(0)
        ax.text(c[0], c[1], f"{o['name']}\n{v[:, 2].max():.2f} m", fontsize=7, ha="center", va="center", zorder=5,
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
        fwd = _rz(o["yaw"])[:2, 1] * 0.25
        ax.annotate("", xy=c + fwd, xytext=c, arrowprops=dict(arrowstyle="->", color="k", lw=0.8), zorder=5)
    cmap = plt.get_cmap("viridis")
    for i, t in enumerate(frames):
        col = cmap(i / max(len(frames) - 1, 1))
        ax.add_collection(PolyCollection(verts[t][bfaces][:, :, :2], facecolors=[col], edgecolors="none",
                                         alpha=0.35, zorder=3))
        ax.plot([], [], "s", color=col, alpha=0.6, label=f"body, frame {t}")
    pel = motion_window.joints[:, 0]
    ax.plot(pel[:, 0], pel[:, 1], "-", color="#c0392b", lw=1.5, zorder=4, label="pelvis path")
    ax.plot(pel[0, 0], pel[0, 1], "o", color="#c0392b", ms=5, zorder=4)
    ax.plot(pel[-1, 0], pel[-1, 1], "s", color="#c0392b", ms=5, zorder=4)
    allv = np.concatenate([p[2] for p in parts])
    lo, hi = allv.min(0), allv.max(0)
    ax.set_xlim(lo[0] - 0.1, hi[0] + 0.1)
    ax.set_ylim(lo[1] - 0.1, hi[1] + 0.1)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title("top view: furniture (label: top height; arrow: front), bodies, pelvis path (o start, [] end)",
                 fontsize=8)
    # ---- perspective view (walls left out so the inside is visible)
    light = np.array([0.3, -0.5, 0.8])
    light /= np.linalg.norm(light)

    def shaded(v, f, color, alpha=1.0):
        tri = v[f]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        k = 0.45 + 0.55 * np.abs(nrm @ light)
        rgb = np.array(matplotlib.colors.to_rgb(color))
        return tri, np.clip(rgb[None] * k[:, None], 0, 1), alpha

    polys = []
    for label, kind, v, f in parts:
        if kind == "floor":      # drawn first, under everything (one depth sort would misplace it)
            top = v[f][:, :, 2].min(1) > -1e-6
            ax3.add_collection3d(Poly3DCollection(v[f][top], facecolors=_KIND_COLORS["floor"], edgecolors="none",
                                                  zorder=0))
        elif kind != "wall":
            polys.append(shaded(v, f, _KIND_COLORS.get(kind, "#999")))
    # bodies in 3-D: the support frame first, then others at least 0.5 m from those drawn
    order = sorted(range(len(frames)), key=lambda i: (frames[i] != _mid_support(spec), i))
    shown = []
    for i in order:
        p = motion_window.joints[frames[i], 0, :2]
        if all(np.linalg.norm(p - q) > 0.5 for q in shown):
            shown.append(p)
            polys.append(shaded(verts[frames[i]], bfaces, cmap(i / max(len(frames) - 1, 1))[:3]))
    tri = np.concatenate([p[0] for p in polys])
    cols = np.concatenate([p[1] for p in polys])
    ax3.add_collection3d(Poly3DCollection(tri, facecolors=cols, edgecolors="none", linewidths=0, zorder=1))
    ax3.plot(pel[:, 0], pel[:, 1], np.zeros(T) + 0.005, color="#c0392b", lw=1.2, zorder=0.5)
    ext = hi - lo
    ext[2] = max(2.0, float(np.concatenate([verts[frames].reshape(-1, 3)[:, 2], [allv[:, 2].max()]]).max()))
    ax3.set_xlim(lo[0], hi[0])
    ax3.set_ylim(lo[1], hi[1])
    ax3.set_zlim(0, ext[2])
    ax3.set_box_aspect((ext[0], ext[1], ext[2]))
    ax3.view_init(elev=30, azim=_camera_azimuth(spec, parts, verts[frames]))
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax3.tick_params(labelsize=6)
    ax3.set_title("perspective (walls hidden)", fontsize=8)
    m = spec.motion
    sup_txt = m.get("support", {}).get("type", "none")
    fig.suptitle(title or f"room seed {spec.seed}: {m.get('activity')} ({m.get('frames')} frames, "
                 f"path {m.get('path_length_m')} m), support: {sup_txt}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    _save_png(fig, path, dpi)
    plt.close(fig)


def _save_png(fig, path, dpi: int) -> None:
    """Save as a 256-colour PNG (a third of the size of matplotlib's RGBA one); atomic."""
    import io

    from scenemi.core.io.atomic import atomic_path

    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    with atomic_path(path) as tmp:
        try:
            from PIL import Image

            buf.seek(0)
            img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
            img.save(tmp, format="PNG", optimize=True)
        except ImportError:
            tmp.write_bytes(buf.getvalue())
