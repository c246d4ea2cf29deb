"""Candidate meshes in the object frame, and the body's free space.

A :class:`Shape` is a mesh in the **object frame** (metres, z up, base on z = 0, its bounding box
centred on x = y = 0, front toward +y): a catalogue item (:func:`from_item`), an external
generator's mesh (:func:`from_mesh`, normalised) or an extruded solid. It carries the triangles the
silhouette search draws (decimated to at most ``max_faces``, winding checked so back faces can be
culled) and, lazily, points filling its volume for the collision test.

:class:`FreeSpace` is the space the person's body swept through (the raw motion's posed surface on
a subsample of the frames, voxelised at 4 cm, closed, hole-filled, then eroded by one voxel as a
contact tolerance): an object there is wrong, the body must be free space. :meth:`FreeSpace.fraction_inside` is a lookup per point, so a candidate pose
costs microseconds to check.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("stages.objects")

#: Volume samples of a shape: about this many at most (grid step grows with the size) ...
INTERIOR_POINTS = 6000
#: ... and never finer than this step (m).
INTERIOR_MIN_STEP = 0.02
#: Free-space voxel (m) and how many posed frames of the motion it is built from at most.
FREE_VOXEL = 0.04
FREE_FRAMES = 60
#: ... and how many voxels of its surface are given up as contact tolerance.
FREE_ERODE = 1


@dataclass(eq=False)
class Shape:
    """A mesh in the object frame (see the module doc) and what the search needs of it."""

    id: str
    kind: str
    vertices: np.ndarray              # (V, 3) float64, object frame, metres
    faces: np.ndarray                 # (F, 3) int64
    source: str = "catalogue"         # catalogue | external | extruded | support
    catalogue_id: str | None = None
    name: str = ""
    max_faces: int = 800
    top_height: float | None = None   # the top surface things stand on (s = 1); None: the height
    _search: tuple | None = field(default=None, repr=False)
    _interior: np.ndarray | None = field(default=None, repr=False)
    _hull: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, np.int64).reshape(-1, 3)

    @property
    def size(self) -> np.ndarray:
        """Extents (w, d, h) of the vertices (m)."""
        return self.vertices.max(0) - self.vertices.min(0) if len(self.vertices) else np.zeros(3)

    def search_mesh(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """(vertices, faces, cull): the mesh the silhouette search draws: decimated to at most
        ``max_faces`` triangles, faces turned outward where the winding is consistent (then back
        faces can be culled; ``cull`` False otherwise)."""
        if self._search is None:
            self._search = _search_mesh(self.vertices, self.faces, self.max_faces)
        return self._search

    def hull_vertices(self) -> np.ndarray:
        """The convex hull's vertices (the projection's bounding box comes from these alone)."""
        if self._hull is None:
            import trimesh

            try:
                self._hull = np.asarray(trimesh.convex.convex_hull(self.vertices).vertices, np.float64)
            except Exception:  # degenerate (flat) shapes: all vertices
                self._hull = self.vertices
        return self._hull

    def interior(self) -> np.ndarray:
        """Points filling the shape's volume (object frame, s = 1): a regular grid in its
        bounding box kept where the mesh's occupancy says inside (3 ray votes, robust to small
        holes); the surface vertices where the mesh encloses nothing."""
        if self._interior is None:
            self._interior = _interior_points(self.vertices, self.faces)
        return self._interior

    def scaled(self, s: float) -> "Shape":
        """A copy scaled uniformly (the object frame stays: base on z = 0, centred)."""
        top = None if self.top_height is None else self.top_height * float(s)
        return Shape(self.id, self.kind, self.vertices * float(s), self.faces, self.source, self.catalogue_id,
                     self.name, self.max_faces, top)


def from_item(item) -> Shape:
    """A catalogue :class:`~scenemi.data.rooms.FurnitureItem` as a :class:`Shape`."""
    return Shape(id=str(item.id), kind=item.kind, vertices=item.vertices, faces=item.faces, source="catalogue",
                 catalogue_id=str(item.id), name=item.name,
                 top_height=None if item.top_height is None else float(item.top_height))


def to_object_frame(vertices: np.ndarray) -> np.ndarray:
    """Base on z = 0, bounding box centred on x = y = 0 (no rotation, no scale)."""
    v = np.asarray(vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    return v - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


def from_mesh(mesh, shape_id: str, kind: str = "other", *, up: str = "y", height: float | None = None,
              source: str = "external") -> Shape:
    """Any mesh -> a :class:`Shape`: turned so ``up`` is z (``"y"``: a y-up, +z-front model, as
    glTF / OBJ generators write them, gets the catalogue's turn; ``"z"``: kept), base on z = 0,
    centred, and scaled to ``height`` metres when given (generated meshes have no metric size)."""
    from scenemi.data.rooms import OBJ_TO_OBJECT

    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    if len(v) == 0 or len(f) == 0:
        raise ValueError("the mesh has no triangles")
    if not np.isfinite(v).all():
        raise ValueError("the mesh has non-finite vertices")
    if up == "y":
        v = v @ OBJ_TO_OBJECT.T
    elif up != "z":
        raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")
    v = to_object_frame(v)
    h = float(v[:, 2].max())
    if h <= 1e-9:
        raise ValueError("the mesh is flat (no height)")
    if height is not None:
        v = v * (float(height) / h)
    return Shape(id=shape_id, kind=kind, vertices=v, faces=f, source=source)


def box_shape(shape_id: str, size, kind: str = "other", source: str = "extruded") -> Shape:
    """A closed box of extents ``size`` (w, d, h) in the object frame."""
    import trimesh

    size = np.asarray(size, float)
    m = trimesh.creation.box(extents=size)
    v = np.asarray(m.vertices, float) + [0.0, 0.0, size[2] / 2]
    return Shape(id=shape_id, kind=kind, vertices=v, faces=np.asarray(m.faces), source=source)


def _search_mesh(v: np.ndarray, f: np.ndarray, max_faces: int):
    import trimesh

    m = trimesh.Trimesh(v, f, process=True)          # merges duplicate vertices: winding checks work
    if len(m.faces) > max_faces:
        try:
            import fast_simplification

            vv, ff = fast_simplification.simplify(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32),
                                                  target_reduction=1.0 - max_faces / len(m.faces))
            m = trimesh.Trimesh(np.asarray(vv, np.float64), np.asarray(ff, np.int64), process=True)
        except Exception as exc:  # keep the full mesh: slower, still right
            log.debug("decimation failed (%s); searching with %d faces", exc, len(m.faces))
    cull = bool(m.is_winding_consistent) and len(m.faces) > 0
    if cull:
        try:
            vol = float(m.volume)
        except Exception:
            vol = 0.0
        if vol < 0:
            m.invert()
        cull = abs(vol) > 1e-9 and _encloses(m)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), cull


def _encloses(m) -> bool:
    """True when culled rendering is safe: the mesh has no open boundary (every edge shared by
    an even number of faces). An open surface seen from behind would lose its back faces."""
    e = np.sort(m.edges, axis=1)
    _, cnt = np.unique(e, axis=0, return_counts=True)
    return bool((cnt % 2 == 0).all())


def _interior_points(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    from scenemi.data.rooms.solids import _o3, _raycaster

    lo, hi = v.min(0), v.max(0)
    ext = np.maximum(hi - lo, 1e-6)
    step = max(INTERIOR_MIN_STEP, float(np.prod(ext) / INTERIOR_POINTS) ** (1 / 3))
    axes = [np.arange(lo[i] + step / 2, hi[i], step) if ext[i] > step else np.array([(lo[i] + hi[i]) / 2])
            for i in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    try:
        rc = _raycaster(v, f)
        occ = rc.compute_occupancy(_o3(g), nsamples=3).numpy() > 0.5
    except Exception as exc:  # no open3d occupancy: the surface alone
        log.debug("occupancy failed (%s): collision on the surface vertices", exc)
        occ = np.zeros(len(g), bool)
    pts = g[occ]
    return pts if len(pts) >= 8 else v.copy()


class FreeSpace:
    """The body's swept volume as a boolean voxel grid (see the module doc)."""

    def __init__(self, points: np.ndarray, voxel: float = FREE_VOXEL, erode: int = FREE_ERODE):
        from scipy import ndimage

        p = np.asarray(points, np.float64).reshape(-1, 3)
        self.voxel = float(voxel)
        self.origin = p.min(0) - 2 * voxel
        idx = np.floor((p - self.origin) / voxel).astype(np.int64)
        self.shape = idx.max(0) + 3
        occ = np.zeros(tuple(self.shape), bool)
        occ[tuple(idx.T)] = True
        # the surface samples leave gaps between voxels: close them, then fill each body's inside
        occ = ndimage.binary_closing(occ, iterations=1)
        occ = ndimage.binary_fill_holes(occ)
        if erode > 0:
            # a contact tolerance: a raw (video) motion sinks its buttocks and feet a few cm into
            # what carries them; only the body's core is held against the objects
            occ = ndimage.binary_erosion(occ, iterations=erode)
        self.occ = occ
        self.n_voxels = int(occ.sum())

    @classmethod
    def from_motion(cls, motion, body=None, frames: int = FREE_FRAMES, voxel: float = FREE_VOXEL,
                    erode: int = FREE_ERODE) -> "FreeSpace":
        """Posed body surface of at most ``frames`` evenly spaced valid frames of ``motion``."""
        from scenemi.core.body import BodyModel

        body = body or BodyModel.load()
        valid = np.flatnonzero(motion.valid) if motion.valid is not None else np.arange(len(motion))
        if len(valid) == 0:
            raise ValueError("the motion has no valid frame")
        idx = valid[np.unique(np.linspace(0, len(valid) - 1, min(frames, len(valid))).round().astype(int))]
        verts = body.pose(motion.local_rotmats[idx].astype(np.float32), motion.transl[idx].astype(np.float32),
                          motion.skeleton)
        return cls(np.asarray(verts).reshape(-1, 3), voxel, erode)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Boolean (N,): the points that lie in the swept volume."""
        idx = np.floor((np.asarray(points) - self.origin) / self.voxel).astype(np.int64)
        ok = ((idx >= 0) & (idx < self.shape)).all(1)
        out = np.zeros(len(idx), bool)
        i = idx[ok]
        out[ok] = self.occ[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def fraction_inside(self, points: np.ndarray) -> float:
        """Fraction of ``points`` (an object's volume samples, world) inside the swept volume."""
        if len(points) == 0:
            return 0.0
        return float(np.count_nonzero(self.inside(points))) / len(points)
