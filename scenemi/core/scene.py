"""A static 3-D scene that answers signed-distance and closest-point queries.

World frame: z up, floor at z = 0, metres. Three backends, one interface (:class:`Scene`):

* **mesh** (:meth:`Scene.from_mesh`): exact distances to the triangles via open3d's
  ``RaycastingScene``. The *sign* (negative inside) is decided by ray parity and is only
  meaningful for closed (watertight) meshes; for an open mesh (a scanned room, a single wall)
  the magnitude is right but the sign of points "behind" a surface is arbitrary.
* **SDF grid** (:meth:`Scene.from_sdf_grid`): a precomputed signed-distance volume (the PROX
  ``sdf/<Scene>.json`` + ``<Scene>_sdf.npy`` layout), trilinearly interpolated.
* **point cloud** (:meth:`Scene.from_points`): *unsigned* distance to the nearest point; its
  ``sdf`` is never negative, so penetration can not be detected against a point cloud.

:func:`load_scene` picks the backend from the file extension.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from scenemi.errors import InputError

__all__ = ["Scene", "load_scene", "MESH_EXTENSIONS", "QUERY_CHUNK"]

# mesh formats read through trimesh
MESH_EXTENSIONS = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
# of those, the y-up ones (glTF's convention): load_scene turns them to our z up
GLTF_EXTENSIONS = (".glb", ".gltf")
# points per backend call; bounds the temporary memory of a query (about 100 bytes a point)
QUERY_CHUNK = 1_000_000


def _as_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(None, f"query points must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise InputError(None, "query points contain NaN or infinite values")
    return p


def _chunked(fn, p: np.ndarray, n_out: int):
    """Apply ``fn`` (points -> tuple of arrays) chunk by chunk and concatenate."""
    if len(p) <= QUERY_CHUNK:
        return fn(p)
    parts = [fn(p[i:i + QUERY_CHUNK]) for i in range(0, len(p), QUERY_CHUNK)]
    return tuple(np.concatenate([q[k] for q in parts]) for k in range(n_out))


class _MeshBackend:
    def __init__(self, vertices: np.ndarray, faces: np.ndarray, nsamples: int):
        import open3d as o3d

        self._o3d = o3d
        self.nsamples = nsamples
        self.rc = o3d.t.geometry.RaycastingScene()
        self.rc.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
        )

    def _t(self, p):
        return self._o3d.core.Tensor(np.ascontiguousarray(p, dtype=np.float32))

    def sdf(self, p):
        d = self.rc.compute_signed_distance(self._t(p), nsamples=self.nsamples).numpy()
        return (d.astype(np.float64),)

    def nearest(self, p):
        c = self.rc.compute_closest_points(self._t(p))["points"].numpy().astype(np.float64)
        return c, np.linalg.norm(c - p, axis=1)


class _GridBackend:
    def __init__(self, grid: np.ndarray, bmin: np.ndarray, bmax: np.ndarray):
        self.grid = grid
        self.bmin = bmin
        self.bmax = bmax
        self.shape = np.array(grid.shape)
        self.step = (bmax - bmin) / (self.shape - 1)

    def _interp(self, p):
        """Trilinear interpolation at points already clamped into the box; also the gradient."""
        g = self.grid
        u = (p - self.bmin) / self.step                      # continuous index
        i0 = np.clip(np.floor(u).astype(np.int64), 0, self.shape - 2)
        f = np.clip(u - i0, 0.0, 1.0)
        x0, y0, z0 = i0.T
        x1, y1, z1 = x0 + 1, y0 + 1, z0 + 1
        fx, fy, fz = f.T
        c000, c100 = g[x0, y0, z0], g[x1, y0, z0]
        c010, c110 = g[x0, y1, z0], g[x1, y1, z0]
        c001, c101 = g[x0, y0, z1], g[x1, y0, z1]
        c011, c111 = g[x0, y1, z1], g[x1, y1, z1]
        c00 = c000 + (c100 - c000) * fx
        c10 = c010 + (c110 - c010) * fx
        c01 = c001 + (c101 - c001) * fx
        c11 = c011 + (c111 - c011) * fx
        c0 = c00 + (c10 - c00) * fy
        c1 = c01 + (c11 - c01) * fy
        val = c0 + (c1 - c0) * fz
        # analytic gradient of the trilinear cell
        gx = ((1 - fy) * (1 - fz) * (c100 - c000) + fy * (1 - fz) * (c110 - c010)
              + (1 - fy) * fz * (c101 - c001) + fy * fz * (c111 - c011)) / self.step[0]
        gy = (c10 - c00) * (1 - fz) + (c11 - c01) * fz
        gy = gy / self.step[1]
        gz = (c1 - c0) / self.step[2]
        return val, np.stack([gx, gy, gz], axis=1)

    def _query(self, p):
        q = np.clip(p, self.bmin, self.bmax)
        outside = np.linalg.norm(p - q, axis=1)
        val, grad = self._interp(q)
        return val + outside, grad, q, outside

    def sdf(self, p):
        return (self._query(p)[0],)

    def nearest(self, p):
        d, grad, q, outside = self._query(p)
        n = np.linalg.norm(grad, axis=1, keepdims=True)
        n = np.where(n > 1e-12, n, 1.0)
        # one projection step along the SDF gradient: approximate closest surface point
        c = q - (d - outside)[:, None] * grad / n
        return c, np.linalg.norm(c - p, axis=1)


class _PointsBackend:
    def __init__(self, points: np.ndarray):
        from scipy.spatial import cKDTree

        self.points = points
        self.tree = cKDTree(points)

    def sdf(self, p):
        d, _ = self.tree.query(p, workers=-1)
        return (np.asarray(d, dtype=np.float64),)

    def nearest(self, p):
        d, i = self.tree.query(p, workers=-1)
        return self.points[i], np.asarray(d, dtype=np.float64)


class Scene:
    """Signed-distance queries against a static scene (z up, metres).

    Build one with :meth:`from_mesh`, :meth:`from_sdf_grid`, :meth:`from_points`,
    :meth:`empty` or :func:`load_scene`.

    * ``sdf(points)`` -> ``(N,)`` signed distance, negative inside geometry (mesh: closed meshes
      only; point cloud: never negative; empty scene: ``+inf``).
    * ``nearest(points)`` -> ``(closest (N, 3), distance (N,))``: unsigned distance to the
      surface. For an SDF grid the closest point is approximate (one step along the
      interpolated gradient) and ``distance = |sdf|``-like; for an empty scene the closest
      points are NaN and the distances ``+inf``.
    * ``bounds``: ``(2, 3)`` array ``[min, max]`` of the geometry (NaN for an empty scene).
    * ``is_empty``: True when there is no geometry.
    * ``kind``: ``"mesh"``, ``"sdf_grid"``, ``"points"`` or ``"empty"``.
    """

    def __init__(self, backend, bounds: np.ndarray, kind: str, source: str | None = None):
        self._backend = backend
        self._bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        self.kind = kind
        self.source = source

    # ----------------------------------------------------------------- constructors
    @classmethod
    def empty(cls) -> "Scene":
        """A scene with no geometry: every point is infinitely far from it."""
        return cls(None, np.full((2, 3), np.nan), "empty")

    @classmethod
    def from_mesh(cls, mesh, nsamples: int = 3) -> "Scene":
        """From a ``trimesh.Trimesh`` or a ``(vertices (V, 3), faces (F, 3))`` pair.

        Exact distances via open3d ``RaycastingScene``. The sign is only meaningful for a
        closed (watertight) mesh: it comes from counting ray crossings, ``nsamples`` (odd) rays
        per point, majority vote (more rays = fewer sign flips at edges and vertices).
        """
        if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
            v, f = mesh.vertices, mesh.faces
        else:
            try:
                v, f = mesh
            except (TypeError, ValueError):
                raise InputError(None, "mesh must be a trimesh.Trimesh or a (vertices, faces) pair") from None
        v = np.asarray(v, dtype=np.float64)
        f = np.asarray(f)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise InputError(None, f"mesh vertices must have shape (V, 3) with V > 0, got {v.shape}")
        if f.size == 0:
            raise InputError(None, "mesh has no faces")
        if f.ndim != 2 or f.shape[1] != 3:
            raise InputError(None, f"mesh faces must be triangles, shape (F, 3), got {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            raise InputError(None, f"mesh faces must be integer indices, got {f.dtype}")
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(None, f"mesh face indices out of range [0, {len(v)})")
        if not np.isfinite(v).all():
            raise InputError(None, "mesh vertices contain NaN or infinite values")
        if nsamples < 1 or nsamples % 2 == 0:
            raise ValueError(f"nsamples must be a positive odd number, got {nsamples}")
        used = v[np.unique(f)]
        return cls(_MeshBackend(v, f, nsamples), np.stack([used.min(0), used.max(0)]), "mesh")

    @classmethod
    def from_sdf_grid(cls, grid, bmin, bmax) -> "Scene":
        """From a signed-distance volume ``grid`` (X, Y, Z) indexed ``[x, y, z]``.

        Sample ``(i, j, k)`` lies at ``bmin + (i, j, k) * (bmax - bmin) / (shape - 1)``, i.e. the
        samples span ``bmin..bmax`` inclusive (the PROX convention). Inside the box: trilinear
        interpolation. Outside: distance to the box plus the value at the clamped point (the
        nearest point of the box), which is positive for any scene whose geometry stays inside
        the box.
        """
        g = np.asarray(grid, dtype=np.float64)
        if g.ndim != 3 or min(g.shape) < 2:
            raise InputError(None, f"sdf grid must have shape (X, Y, Z) with every size >= 2, got {g.shape}")
        if not np.isfinite(g).all():
            raise InputError(None, f"sdf grid contains {int((~np.isfinite(g)).sum())} NaN or infinite values")
        lo = np.asarray(bmin, dtype=np.float64).reshape(-1)
        hi = np.asarray(bmax, dtype=np.float64).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,):
            raise InputError(None, f"sdf grid min/max must have 3 values each, got {lo.shape} and {hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all()):
            raise InputError(None, f"sdf grid needs finite min < max, got min={lo.tolist()} max={hi.tolist()}")
        return cls(_GridBackend(g, lo, hi), np.stack([lo, hi]), "sdf_grid")

    @classmethod
    def from_points(cls, points) -> "Scene":
        """From a point cloud (N, 3). **Unsigned**: ``sdf`` is the distance to the nearest point
        and never negative (no inside), so no penetration can be measured against it."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(None, f"point cloud must have shape (N, 3), got {p.shape}")
        if len(p) == 0:
            return cls.empty()
        if not np.isfinite(p).all():
            raise InputError(None, "point cloud contains NaN or infinite values")
        return cls(_PointsBackend(p), np.stack([p.min(0), p.max(0)]), "points")

    # ----------------------------------------------------------------- queries
    @property
    def bounds(self) -> np.ndarray:
        return self._bounds.copy()

    @property
    def is_empty(self) -> bool:
        return self._backend is None

    def sdf(self, points) -> np.ndarray:
        """Signed distance (N,) in metres, negative inside geometry."""
        p = _as_points(points)
        if self.is_empty:
            return np.full(len(p), np.inf)
        if len(p) == 0:
            return np.zeros(0)
        return _chunked(self._backend.sdf, p, 1)[0]

    def nearest(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points (N, 3) and the unsigned distances (N,) to them."""
        p = _as_points(points)
        if self.is_empty:
            return np.full((len(p), 3), np.nan), np.full(len(p), np.inf)
        if len(p) == 0:
            return np.zeros((0, 3)), np.zeros(0)
        return _chunked(self._backend.nearest, p, 2)

    def __repr__(self) -> str:
        src = f", source={self.source!r}" if self.source else ""
        return f"Scene(kind={self.kind!r}{src})"


# --------------------------------------------------------------------- loading
def _load_mesh(path: Path) -> Scene:
    """A mesh file as a mesh scene, world frame (z up). A ``.glb``/``.gltf`` is y up, as glTF
    requires (our scene.glb among them): its parts, each through its node transforms, are turned
    to z up, (x, y, z) -> (x, -z, y). Other formats (our scene.ply) are taken as z up as stored."""
    import trimesh

    try:
        m = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for a broken file
        raise InputError(path, f"cannot read mesh: {type(e).__name__}: {e}") from None
    if isinstance(m, trimesh.Scene):
        geoms = [g for g in m.dump() if isinstance(g, trimesh.Trimesh)]
        m = trimesh.util.concatenate(geoms) if geoms else None
    faces = getattr(m, "faces", None)
    if m is None or faces is None or len(faces) == 0:
        raise InputError(path, "mesh has no faces (a point cloud? build it with Scene.from_points)")
    if path.suffix.lower() in GLTF_EXTENSIONS:
        from scenemi.core.retarget import Y_UP_TO_Z_UP

        m = (np.asarray(m.vertices, np.float64) @ Y_UP_TO_Z_UP.T, np.asarray(faces))
    try:
        s = Scene.from_mesh(m)
    except InputError as e:
        raise InputError(path, e.problem) from None
    s.source = str(path)
    return s


def _grid_scene(path: Path, grid, bmin, bmax) -> Scene:
    try:
        s = Scene.from_sdf_grid(grid, bmin, bmax)
    except InputError as e:
        raise InputError(path, e.problem) from None
    s.source = str(path)
    return s


def _load_npz(path: Path) -> Scene:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("sdf", "min", "max") if k not in z.files]
            if missing:
                raise InputError(path, f"missing key(s) {missing}; an sdf .npz needs 'sdf', 'min', 'max' "
                                       f"(found {sorted(z.files)})")
            grid, lo, hi = z["sdf"], z["min"], z["max"]
    except InputError:
        raise
    except Exception as e:
        raise InputError(path, f"cannot read npz: {type(e).__name__}: {e}") from None
    return _grid_scene(path, grid, lo, hi)


def _load_prox_json(path: Path) -> Scene:
    try:
        meta = json.loads(path.read_text())
    except Exception as e:
        raise InputError(path, f"cannot read sdf json: {type(e).__name__}: {e}") from None
    if not isinstance(meta, dict) or not all(k in meta for k in ("min", "max", "dim")):
        raise InputError(path, "PROX sdf json needs keys 'min', 'max', 'dim'")
    npy = path.with_name(f"{path.stem}_sdf.npy")
    if not npy.is_file():
        raise InputError(path, f"sdf volume {npy.name} not found beside the json")
    try:
        grid = np.load(npy, allow_pickle=False)
    except Exception as e:
        raise InputError(npy, f"cannot read sdf volume: {type(e).__name__}: {e}") from None
    try:
        dim = np.asarray(meta["dim"], dtype=np.int64).reshape(-1)
        dim = np.repeat(dim, 3) if dim.size == 1 else dim
    except (TypeError, ValueError):
        raise InputError(path, f"'dim' must be an int or 3 ints, got {meta['dim']!r}") from None
    if dim.shape != (3,) or grid.size != int(np.prod(dim)):
        raise InputError(npy, f"sdf volume has {grid.size} values, json 'dim' {dim.tolist()} needs "
                              f"{int(np.prod(dim)) if dim.shape == (3,) else '?'}")
    return _grid_scene(npy, grid.reshape(tuple(dim)), meta["min"], meta["max"])


def load_scene(path: str | os.PathLike) -> Scene:
    """Load a scene by extension.

    * ``.ply .obj .glb .gltf .off .stl``: a mesh through trimesh (multi-part files are
      concatenated into one mesh, each part through its node transforms); see
      :meth:`Scene.from_mesh` about the sign. A ``.glb``/``.gltf`` is y up by the glTF spec and is
      turned to our z up, (x, y, z) -> (x, -z, y), so stages.assemble's scene.glb (or a user's
      own glTF room) loads upright; the other formats are taken as z-up world as stored.
    * ``.npz``: our SDF grid format, keys ``sdf`` (X, Y, Z), ``min`` (3,), ``max`` (3,).
    * ``.json``: a PROX ``sdf/<Scene>.json`` ``{"min", "max", "dim"}`` with ``<Scene>_sdf.npy``
      beside it.

    Raises :class:`InputError` naming the file when it is missing, unreadable, a mesh without
    faces, a grid with NaN or a wrong shape, or of an unknown extension.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(p, "scene file not found")
    if not p.is_file():
        raise InputError(p, "scene path is not a file")
    ext = p.suffix.lower()
    if ext in MESH_EXTENSIONS:
        return _load_mesh(p)
    if ext == ".npz":
        return _load_npz(p)
    if ext == ".json":
        return _load_prox_json(p)
    raise InputError(p, f"unknown scene extension {ext or '(none)'!r}; expected one of "
                        f"{', '.join(MESH_EXTENSIONS + ('.npz', '.json'))}")
