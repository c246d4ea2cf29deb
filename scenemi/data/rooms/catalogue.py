"""The furniture catalogue: :class:`FurnitureItem`, :class:`FurnitureLibrary` and its cache.

A catalogue is a folder with an ``INDEX.tsv`` (columns ``id``, ``name``, ``category``, ``obj``,
``width_cm``, ``depth_cm``, ``height_cm``; the Sweet Home 3D catalogue layout) and the OBJ files
it names (centimetres, Y up, the model's front toward +Z, as in Sweet Home 3D). Each model is
loaded as one mesh (all parts merged, materials skipped) and brought to the **object frame**:
metres, Z up, standing on z = 0, its bounding box centred on x = y = 0, its **front toward +y**
(the side a person sits on or takes things from; a chair's back is at -y), scaled per axis to the
catalogue width (x), depth (y) and height (z), as Sweet Home 3D itself shows it. The open surface
is rebuilt as a closed solid (:mod:`scenemi.data.rooms.solids`) and the result scaled once more to
the catalogue box. Each item keeps ``id``, ``name``, the catalogue ``category`` (a room), a
``kind`` read from the name (chair, armchair, sofa, stool, bench, table, desk, bed, storage,
toilet, other), the seat height and seat rectangle of seats (the dominant horizontal surface
between 0.18 and 0.9 m, from a height map), and the top height. Entries that can not be read are
skipped and listed in ``library.skipped``. ``save(path)`` / :meth:`FurnitureLibrary.from_cache`
keep it in one ``.npz`` (about 40 KB an item) so training never re-parses OBJ files.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenemi.errors import InputError

from .solids import _clean, _o3, _raycaster, _sample_triangles, _solid_proxy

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
SAMPLE_STEP_M = 0.025     # an item's surface samples (the placement's approximate gaps): one per cell
_CACHE_FORMAT = "scenemi-furniture-cache"
#: The catalogue that ships with the package: the 46 CC0 meshes of Sweet Home 3D's BlendSwap-CC-0
#: catalogue as a cache (``scripts/build_furniture_asset.py`` rebuilds it).
SHIPPED_CATALOGUE = Path(__file__).resolve().parents[2] / "assets" / "furniture_cc0.npz"
_CACHE_VERSION = 1


def _normalise(v: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Scale per axis to ``size`` (w, d, h), centre x/y on 0, base on z = 0."""
    lo, hi = v.min(0), v.max(0)
    ext = np.maximum(hi - lo, 1e-9)
    out = (v - lo) * (size / ext)
    out[:, :2] -= size[:2] / 2
    return out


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
            step = SAMPLE_STEP_M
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
    def open(cls, path: str | os.PathLike | None = None) -> "FurnitureLibrary":
        """A cache file (:meth:`from_cache`) or a catalogue folder (:meth:`load`); None: the
        shipped catalogue (:data:`SHIPPED_CATALOGUE`)."""
        path = SHIPPED_CATALOGUE if path is None else path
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
