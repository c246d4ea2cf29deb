"""The reconstructed scene and one animated body in a single binary glTF (``.glb``), for Blender.

Layout of the file (glTF 2.0, written here with numpy and struct: trimesh writes no skins or
animations)::

    scenemi_world                 root node; rotation -90 deg about x: our world (z up) -> glTF (y up)
    ├── <part> ...                one mesh node per scene part (scene.glb's object ids and "floor",
    │                             or one "scene" node for a .ply), vertices in world metres
    └── <name>                    the armature node; rotation +90 deg about x (SMPL's canonical
        │                         y-up rest frame -> our z-up world), so the rest pose stands upright
        └── pelvis -> l_hip ...   22 joint nodes in SMPL order and hierarchy; each carries its rest
                                  offset as translation and an animated rotation; the pelvis also an
                                  animated translation
    <name>_body                   a second root: the skinned body surface (the subject's T-pose) with
                                  the 22-joint skin (a skinned mesh ignores its node's transforms)

Every coordinate inside ``scenemi_world`` is our world frame (z up, metres, floor z = 0), so a joint
node's world position, taken back through the root's rotation, is ``motion.joints`` exactly (up to
float32). Blender's importer turns glTF's y up into its own z up, which undoes the root's rotation:
in Blender the room and the body appear in our world coordinates.

The animation (one, named after the motion) has one LINEAR sampler per channel with key times
``frame / fps``; rotations are unit quaternions kept sign-continuous from frame to frame so that
per-component interpolation (Blender's F-curves) never takes the long way round.
"""
from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenemi.core import rotations as rot
from scenemi.core.io.atomic import atomic_path
from scenemi.core.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from scenemi.errors import InputError

PRODUCER = "stages.gltf_export"
# our world (z up) -> glTF (y up): a rotation of -90 deg about x, (x, y, z) -> (x, z, -y)
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# SMPL's canonical rest frame (y up, facing +z) -> our world (z up): +90 deg about x
CANONICAL_TO_WORLD = Z_UP_TO_Y_UP.T
FLOOR_RGBA = (200, 200, 200, 255)
DEFAULT_RGBA = (196, 176, 150, 255)   # a part without colours: light wood
BODY_RGBA = (228, 120, 80, 255)

_F32, _U32, _U16, _U8 = 5126, 5125, 5123, 5121
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENT = {np.dtype(np.float32): _F32, np.dtype(np.uint32): _U32, np.dtype(np.uint16): _U16,
              np.dtype(np.uint8): _U8}
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


# ---------------------------------------------------------------------------------- scene input

@dataclass
class ScenePart:
    """One named mesh of a scene, in the world frame (z up, metres)."""

    name: str
    vertices: np.ndarray   # (N, 3) float64
    faces: np.ndarray      # (F, 3) int64
    rgba: tuple            # 4 ints 0..255


def _main_colour(mesh) -> tuple | None:
    """The dominant colour of a trimesh's visual, or None where it has none of its own."""
    vis = mesh.visual
    try:
        if vis.kind == "face":
            c = np.asarray(vis.face_colors)
        elif vis.kind == "vertex":
            c = np.asarray(vis.vertex_colors)
        elif vis.kind == "texture" and vis.material is not None:
            c = np.asarray(vis.material.main_color)[None]
        else:
            return None
    except Exception:  # trimesh visuals raise many kinds on odd inputs; colour is cosmetic
        return None
    if c.ndim != 2 or c.shape[1] < 3 or not len(c):
        return None
    c = np.median(c[:, :4] if c.shape[1] >= 4 else np.c_[c[:, :3], np.full(len(c), 255)], 0)
    return tuple(int(round(x)) for x in c)


def read_scene_parts(path: str | os.PathLike) -> list[ScenePart]:
    """The named meshes of a scene file, world frame (z up).

    A ``.glb``/``.gltf`` is y up, as glTF requires (``stages.assemble``'s scene.glb: a root node
    ``scenemi_world`` rotating our world by ``Z_UP_TO_Y_UP``): it gives one part per node with
    geometry, its node name kept, its vertices taken through its world transform (all the node
    transforms above it) and then from glTF's y up back to our z up, (x, y, z) -> (x, -z, y).
    Any other mesh file trimesh reads (``.ply``, ``.obj`` ...) gives one part named after the file,
    its vertices as stored: our .ply files (scene.ply) are z-up world already. A part named
    ``floor`` is grey.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such scene mesh")
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as e:  # trimesh raises many kinds on bad files
        raise InputError(path, f"not a readable mesh ({type(e).__name__}: {e})") from None
    parts: list[ScenePart] = []
    # glTF (y up) -> our world (z up); other formats are read as they are
    to_z_up = Z_UP_TO_Y_UP.T if path.suffix.lower() in (".glb", ".gltf") else np.eye(3)
    if isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            tf, gname = loaded.graph[node]
            g = loaded.geometry.get(gname)
            if not isinstance(g, trimesh.Trimesh) or not len(g.faces):
                continue
            V = trimesh.transform_points(np.asarray(g.vertices, np.float64), tf) @ to_z_up.T
            parts.append(ScenePart(str(node), V, np.asarray(g.faces, np.int64), _main_colour(g) or DEFAULT_RGBA))
    elif isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
        parts.append(ScenePart(path.stem, np.asarray(loaded.vertices, np.float64) @ to_z_up.T,
                               np.asarray(loaded.faces, np.int64),
                               _main_colour(loaded) or DEFAULT_RGBA))
    if not parts:
        raise InputError(path, "the scene has no triangles")
    for p in parts:
        if not np.isfinite(p.vertices).all():
            raise InputError(path, f"part {p.name!r} has non-finite vertices")
        if p.name == "floor":
            p.rgba = FLOOR_RGBA
    return parts


# ---------------------------------------------------------------------------------- glb writer

class _GLBWriter:
    """Accumulates buffer views and accessors into one binary buffer."""

    def __init__(self):
        self.bin = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def accessor(self, arr: np.ndarray, target: int | None = None, minmax: bool = False) -> int:
        arr = np.ascontiguousarray(arr)
        if arr.dtype == np.float64:
            arr = arr.astype(np.float32)
        n = arr.shape[0]
        width = int(np.prod(arr.shape[1:])) if arr.ndim > 1 else 1
        self.bin.extend(b"\0" * (-len(self.bin) % 4))       # every view starts 4-byte aligned
        view = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": arr.nbytes}
        if target is not None:
            view["target"] = target
        self.bin.extend(arr.tobytes())
        self.views.append(view)
        acc = {"bufferView": len(self.views) - 1, "componentType": _COMPONENT[arr.dtype], "count": n,
               "type": _TYPE[width]}
        if minmax:   # required on POSITION and animation inputs
            flat = arr.reshape(n, width)
            acc["min"] = [float(x) for x in flat.min(0)]
            acc["max"] = [float(x) for x in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def glb(self, gltf: dict) -> bytes:
        self.bin.extend(b"\0" * (-len(self.bin) % 4))
        gltf = dict(gltf, buffers=[{"byteLength": len(self.bin)}], bufferViews=self.views, accessors=self.accessors)
        js = json.dumps(gltf, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + 8 + len(self.bin)
        return b"".join([struct.pack("<III", 0x46546C67, 2, total), struct.pack("<II", len(js), 0x4E4F534A), js,
                         struct.pack("<II", len(self.bin), 0x004E4942), bytes(self.bin)])


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations -> (T, 4) glTF quaternions (x, y, z, w), sign-continuous over T."""
    q = rot.matrix_to_quaternion(np.asarray(R, np.float64))          # (w, x, y, z)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    for t in range(1, len(q)):
        if np.dot(q[t], q[t - 1]) < 0:
            q[t] = -q[t]
    return np.ascontiguousarray(q[:, [1, 2, 3, 0]])


def _quat_of(R: np.ndarray) -> list[float]:
    return [float(x) for x in _quat_xyzw(R[None])[0]]


def _material(rgba, name: str, double_sided: bool) -> dict:
    c = np.asarray(rgba[:3], np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)  # baseColorFactor is linear
    return {"name": name, "doubleSided": double_sided,
            "pbrMetallicRoughness": {"baseColorFactor": [*map(float, lin), rgba[3] / 255.0],
                                     "metallicFactor": 0.0, "roughnessFactor": 0.8}}



def skin_influences(body, n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The body's skin as ``n`` joint influences per vertex (glTF's JOINTS_0 / WEIGHTS_0 hold 4):
    the strongest kept, renormalised; fewer padded with zero weights. -> (indices, weights)."""
    idx = body.skin_indices.numpy()
    w = body.skin_weights.numpy().astype(np.float64)
    if idx.shape[1] > n:
        order = np.argsort(-w, 1)[:, :n]
        idx, w = np.take_along_axis(idx, order, 1), np.take_along_axis(w, order, 1)
    elif idx.shape[1] < n:
        pad = n - idx.shape[1]
        idx, w = np.pad(idx, ((0, 0), (0, pad))), np.pad(w, ((0, 0), (0, pad)))
    return idx, w / w.sum(1, keepdims=True)

def _skinned_body(skeleton, body):
    """The subject's T-posed surface (canonical frame) with 4 influences per vertex.

    The shipped surface is rigged to its own rest joints; posing it with identity rotations on the
    subject skeleton moves each part onto the subject's joints, so the bind pose (inverse bind
    matrix = translation by minus the subject's rest joint) is exactly the joint nodes' rest pose.
    """
    ident = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    V = np.asarray(body.pose(ident, np.zeros(3), skeleton), np.float64)
    F = body.faces.numpy()
    idx, w = skin_influences(body)
    import trimesh

    normals = np.asarray(trimesh.Trimesh(V, F, process=False).vertex_normals, np.float64)
    return V, F, idx.astype(np.uint8), w.astype(np.float32), normals


def write_scene_motion_glb(out_glb: str | os.PathLike, scene_glb_or_ply: str | os.PathLike | None, motion,
                           name: str = "refined", *, body=None) -> dict:
    """Write the scene and ``motion`` as one animated, skinned ``.glb`` (layout: module docstring).

    Args:
        out_glb: the file to write (atomically).
        scene_glb_or_ply: the scene (``scene/scene.glb`` keeps one node per object and the floor;
            a ``.ply`` or other mesh gives one "scene" node), or None for the body alone.
        motion: a :class:`scenemi.core.motion.Motion` in the world frame.
        name: the armature's and the animation's name.
        body: a :class:`scenemi.core.body.BodyModel` (default: the shipped surface).
    Returns:
        A record: path, bytes, frames, fps, duration_s, scene_parts, joints, channels, vertices,
        faces, axis (the axis convention in words).
    """
    from scenemi.core.body import BodyModel

    T = len(motion)
    if T == 0:
        raise InputError(None, "the motion has no frames")
    fps = float(motion.fps)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(None, f"the motion's fps must be positive, got {motion.fps}")
    if motion.meta.get("frame", "world") != "world":
        raise InputError(None, f"the motion is in the {motion.meta.get('frame')!r} frame; the scene is in 'world'")
    if not (np.isfinite(motion.local_rotmats).all() and np.isfinite(motion.transl).all()):
        raise InputError(None, "the motion has non-finite rotations or translations")
    parts = read_scene_parts(scene_glb_or_ply) if scene_glb_or_ply is not None else []
    body = body or BodyModel.load()
    w = _GLBWriter()
    nodes: list[dict] = [{"name": "scenemi_world", "rotation": _quat_of(Z_UP_TO_Y_UP), "children": []}]
    meshes: list[dict] = []
    materials: list[dict] = []

    for p in parts:
        pos = w.accessor(p.vertices.astype(np.float32), _ARRAY_BUFFER, minmax=True)
        idx = w.accessor(p.faces.reshape(-1).astype(np.uint32), _ELEMENT_ARRAY_BUFFER)
        materials.append(_material(p.rgba, p.name, double_sided=True))   # part windings are not trusted
        meshes.append({"name": p.name, "primitives": [{"attributes": {"POSITION": pos}, "indices": idx,
                                                       "material": len(materials) - 1}]})
        nodes.append({"name": p.name, "mesh": len(meshes) - 1})
        nodes[0]["children"].append(len(nodes) - 1)

    # armature: canonical (y up) -> world (z up), so an unanimated rest pose stands upright
    arm = len(nodes)
    nodes.append({"name": name, "rotation": _quat_of(CANONICAL_TO_WORLD), "children": []})
    nodes[0]["children"].append(arm)
    first_joint = len(nodes)
    jnodes = [first_joint + j for j in range(NUM_JOINTS)]
    A = CANONICAL_TO_WORLD
    # the pelvis's local frame is the armature's, so its world pose is A^T-conjugated into it
    root_R = np.einsum("ij,tjk->tik", A.T, motion.local_rotmats[:, 0])
    root_t = motion.transl @ A                                        # = (A^T @ transl^T)^T
    rotations = [root_R] + [motion.local_rotmats[:, j] for j in range(1, NUM_JOINTS)]
    quats = [_quat_xyzw(R) for R in rotations]
    offsets = motion.skeleton.offsets
    for j in range(NUM_JOINTS):
        node = {"name": JOINT_NAMES[j], "rotation": [float(x) for x in quats[j][0]],
                "translation": [float(x) for x in (root_t[0] if j == 0 else offsets[j])]}
        kids = [jnodes[c] for c in range(NUM_JOINTS) if PARENTS[c] == j]
        if kids:
            node["children"] = kids
        nodes.append(node)
    nodes[arm]["children"].append(jnodes[0])

    V, F, J, W, N = _skinned_body(motion.skeleton, body)
    rest = motion.skeleton.rest_joints()
    ibm = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    ibm[:, :3, 3] = -rest
    ibm_acc = w.accessor(np.ascontiguousarray(ibm.transpose(0, 2, 1)).reshape(NUM_JOINTS, 16).astype(np.float32))
    prim = {"attributes": {"POSITION": w.accessor(V.astype(np.float32), _ARRAY_BUFFER, minmax=True),
                           "NORMAL": w.accessor(N.astype(np.float32), _ARRAY_BUFFER),
                           "JOINTS_0": w.accessor(J, _ARRAY_BUFFER),
                           "WEIGHTS_0": w.accessor(W, _ARRAY_BUFFER)},
            "indices": w.accessor(F.reshape(-1).astype(np.uint16 if len(V) < 65536 else np.uint32),
                                  _ELEMENT_ARRAY_BUFFER)}
    materials.append(_material(BODY_RGBA, f"{name}_body", double_sided=False))
    prim["material"] = len(materials) - 1
    meshes.append({"name": f"{name}_body", "primitives": [prim]})
    # a root node of its own: a skinned mesh ignores its parents' transforms (glTF 2.0, 3.7.3)
    nodes.append({"name": f"{name}_body", "mesh": len(meshes) - 1, "skin": 0})
    body_node = len(nodes) - 1
    skins = [{"name": name, "joints": jnodes, "skeleton": jnodes[0], "inverseBindMatrices": ibm_acc}]

    times = w.accessor((np.arange(T) / fps).astype(np.float32), minmax=True)
    samplers, channels = [], []

    def channel(node: int, path: str, values: np.ndarray):
        samplers.append({"input": times, "output": w.accessor(values.astype(np.float32)), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    channel(jnodes[0], "translation", root_t)
    for j in range(NUM_JOINTS):
        channel(jnodes[j], "rotation", quats[j])

    axis = ("glTF y up: the root node 'scenemi_world' rotates our world (z up, metres, floor z = 0) by "
            "-90 deg about x, (x, y, z) -> (x, z, -y); Blender's importer undoes it")
    gltf = {
        "asset": {"version": "2.0", "generator": PRODUCER,
                  "extras": {"frame": "world", "up": "z inside scenemi_world", "units": "m", "axis": axis,
                             "fps": fps, "frames": T, "skeleton": "smpl22", "motion": name}},
        "scene": 0, "scenes": [{"name": "scenemi", "nodes": [0, body_node]}],
        "nodes": nodes, "meshes": meshes, "materials": materials, "skins": skins,
        "animations": [{"name": name, "samplers": samplers, "channels": channels}],
    }
    data = w.glb(gltf)
    with atomic_path(out_glb) as tmp:
        tmp.write_bytes(data)
    return {"path": os.fspath(out_glb), "bytes": len(data), "frames": T, "fps": fps,
            "duration_s": (T - 1) / fps, "scene_parts": [p.name for p in parts], "joints": NUM_JOINTS,
            "channels": len(channels), "vertices": int(len(V)), "faces": int(len(F)), "axis": axis}
