"""The stored form of a room, :class:`RoomSpec`, and its geometry rebuilt on the fly.

``RoomSpec.to_json()`` is the compact form (object ids, positions, yaws, scales, the floor
rectangle, a motion summary, the placement ``kind``; about 1.5 KB); ``mesh(library)`` and
``scene(library)`` rebuild the geometry, bit for bit. An object's world vertices are
``Rz(yaw) (scale * v) + (x, y, 0.001)``.

**Floor and walls.** A slab (5 cm) with its top at z = 0 under the whole room and, where the spec
has walls, four walls (10 cm, 2.5 m high) around the floor rectangle, outside it. The parts never
overlap or share a face (everything else stands 1 mm above the slab), so the concatenated mesh
keeps a meaningful inside. (Retargeted mocap soles dip up to 2-3 cm under z = 0 in about half the
frames; against the slab those frames count as collisions, so measure body-furniture collisions
with ``floor=False``.)

Spec versions: 2 records ``kind`` and ``key_every`` (:func:`scenemi.data.rooms.synthesize_room`);
a version 1 spec is read as an ``"around"`` room.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from scenemi.errors import InputError

from .catalogue import FurnitureLibrary

log = logging.getLogger("scenemi")

# Parts of a room never share a face: objects and walls stand 1 mm above the floor slab's top
# (z = 0), and the short walls stop 1 mm short of the long ones. The ray-parity inside test of
# open3d (Scene.sdf) restarts a ray just past each hit, so it counts two coincident faces once and
# would call points above such a pair "inside".
_EPS_GAP = 0.001
_SPEC_VERSION = 2
_SPEC_VERSIONS_READ = (1, 2)


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class RoomSpec:
    """A synthetic room in its compact stored form (rebuilt into geometry on the fly).

    ``objects``: dicts ``{id, name, category, kind, position [x, y], yaw, scale, role, gap}``;
    world vertices are ``Rz(yaw) (scale * v) + (x, y, 0)`` of the item's object-frame vertices
    (front +y, base z = 0). ``floor``: ``{center [x, y], size [sx, sy], yaw, thickness}`` (top at
    z = 0). ``walls``: None or ``{height, thickness}`` (around the floor rectangle, outside it).
    ``motion``: the summary of :func:`analyse_motion` plus swept bounds; ``seed`` the seed.
    ``kind``: how the furniture was placed, ``"around"`` the motion or ``"shortcut"`` (an object
    across the key interpolation, keys every ``key_every`` frames; None for ``"around"``).
    """

    objects: list
    floor: dict
    walls: dict | None
    seed: object
    motion: dict = field(default_factory=dict)
    library: str = ""
    kind: str = "around"
    key_every: int | None = None
    version: int = _SPEC_VERSION

    # ---------------------------------------------------------------- stored form
    def to_dict(self) -> dict:
        return {"version": self.version, "seed": self.seed, "library": self.library, "kind": self.kind,
                "key_every": self.key_every, "objects": self.objects, "floor": self.floor, "walls": self.walls,
                "motion": self.motion}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_json(cls, data) -> "RoomSpec":
        """From :meth:`to_json`'s string (or its dict); a version 1 spec is an ``"around"`` room."""
        d = json.loads(data) if isinstance(data, (str, bytes)) else dict(data)
        if d.get("version") not in _SPEC_VERSIONS_READ:
            raise InputError(None, f"room spec version {d.get('version')}, this code reads "
                                   f"{', '.join(map(str, _SPEC_VERSIONS_READ))}")
        return cls(objects=d["objects"], floor=d["floor"], walls=d.get("walls"), seed=d.get("seed"),
                   motion=d.get("motion", {}), library=d.get("library", ""), kind=d.get("kind", "around"),
                   key_every=d.get("key_every"))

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
