"""Build the shipped body surface ``scenemi/assets/body_smpl22.npz`` from the Anny body model.

Anny (PyPI ``anny==0.6.2``, NAVER LABS Europe; code Apache-2.0, MakeHuman/MPFB2 assets CC0) is
read torch-free through ``body-models==0.26.2``.  Install both once, for rebuilding only::

    pip install body-models==0.26.2 fast-simplification
    pip install --no-deps anny==0.6.2

then run, from the repository root::

    python scripts/build_body_asset.py

What it does, deterministically (same inputs -> byte-identical npz):

1. a neutral adult Anny (gender 0.5, age 2/3 = the "young adult" anchor, muscle 0.5,
   weight 0.5, proportions 0.5, height 0.37 = Anny's calibrated adult mean, ~1.70 m) in Anny's
   own T-pose preset (arms horizontal, legs straight), skinned with Anny's own weights;
2. Anny's Z-up, -y-facing frame -> the canonical frame (y up, face +z, left +x);
3. the 163 MakeHuman bones merged onto the 22 SMPL joints (``BONE_TO_JOINT``; a bone not listed
   inherits its parent's joint), joint positions from the posed bone heads (``JOINT_FROM_BONE``);
4. eyes and tongue dropped (the body surface alone is closed), quadric decimation to
   ~4,000 vertices, skin weights carried over barycentrically from the closest point of the full
   surface, at most 4 influences, renormalised;
5. the pelvis joint at the origin, 64 anchors by farthest-point sampling;
6. writes the npz, a PNG check render and ``scenemi/assets/MANIFEST.json``.
"""
from __future__ import annotations

import argparse
import importlib.util
import io
import json
import os
import sys
import zipfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scenemi.core.io import sha256_file  # noqa: E402
from scenemi.core.io.atomic import atomic_path, write_json  # noqa: E402
from scenemi.core.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS  # noqa: E402

ASSET_VERSION = 1
TARGET_VERTICES = 4000
NUM_ANCHORS = 64
MAX_INFLUENCES = 4
# gender, age, muscle, weight, height, proportions (Anny's order)
PHENOTYPE = {
    "gender": 0.5,          # halfway male/female
    "age": 2.0 / 3.0,       # Anny's "young" anchor (MakeHuman's young-adult target)
    "muscle": 0.5,
    "weight": 0.5,
    "height": 0.37,         # mean of Anny's boys/girls height calibration at the adult anchor
    "proportions": 0.5,
}

# Anny bone -> SMPL joint whose segment it belongs to; every other bone inherits from its parent
# (twist bones upperarm02/lowerarm02/upperleg02/lowerleg02, shoulder01, breasts, neck02/03,
# fingers/metacarpals, toes' distal phalanges, jaw/tongue/eyes/face).
BONE_TO_JOINT = {
    "root": "pelvis", "pelvis.L": "pelvis", "pelvis.R": "pelvis", "spine05": "pelvis",
    "spine04": "pelvis",
    "spine03": "spine1", "spine02": "spine2", "spine01": "spine3",
    "neck01": "neck", "head": "head",
    **{f"{b}.{s}": f"{p}_{j}" for s, p in (("L", "l"), ("R", "r")) for b, j in (
        ("upperleg01", "hip"), ("lowerleg01", "knee"), ("foot", "ankle"),
        ("toe1-1", "foot"), ("toe2-1", "foot"), ("toe3-1", "foot"), ("toe4-1", "foot"),
        ("toe5-1", "foot"),
        ("clavicle", "collar"), ("upperarm01", "shoulder"), ("lowerarm01", "elbow"),
        ("wrist", "wrist"),
    )},
}
# SMPL joint -> Anny bone whose (posed) head is the joint; the pelvis is special (see below)
JOINT_FROM_BONE = {
    "spine1": "spine03", "spine2": "spine02", "spine3": "spine01", "neck": "neck01", "head": "head",
    **{f"{p}_{j}": f"{b}.{s}" for s, p in (("L", "l"), ("R", "r")) for j, b in (
        ("hip", "upperleg01"), ("knee", "lowerleg01"), ("ankle", "foot"), ("foot", "toe2-1"),
        ("collar", "clavicle"), ("shoulder", "upperarm01"), ("elbow", "lowerarm01"),
        ("wrist", "wrist"),
    )},
}
PELVIS_RULE = ("midpoint of the upperleg01.L/R heads, raised to the height of the spine04 head "
               "(SMPL convention: pelvis joint ~9 cm above the hip joints)")

# Anny (x left, y back, z up) -> canonical (x left, y up, z forward): (x, y, z) -> (x, z, -y)
ANNY_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _anny_model_path() -> Path:
    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("the 'anny' package is not installed: pip install --no-deps anny==0.6.2")
    return Path(list(spec.submodule_search_locations)[0])


def load_anny(cache_dir: Path) -> dict:
    """Neutral adult Anny in its T-pose, in Anny's own frame (float64)."""
    os.environ["XDG_CACHE_HOME"] = str(cache_dir)
    from body_models.anny.numpy import ANNY  # noqa: PLC0415

    model = ANNY(model_path=_anny_model_path())
    params = model.get_tpose()
    params["shape"] = np.array([PHENOTYPE[k] for k in
                                ("gender", "age", "muscle", "weight", "height", "proportions")],
                               dtype=np.float32)
    verts = np.asarray(model.forward_vertices(**params), dtype=np.float64)
    heads = np.asarray(model.forward_skeleton(**params), dtype=np.float64)[:, :3, 3]
    return {
        "vertices": verts,
        "triangles": np.asarray(model._skinning_triangles, dtype=np.int64),
        "weights": np.asarray(model.skin_weights, dtype=np.float64),   # (V, 163)
        "heads": heads,
        "bones": list(model.joint_names),
        "parents": list(model.parents),
    }


def bone_joint_map(bones: list[str], parents: list[int]) -> np.ndarray:
    """(163,) SMPL joint index of each Anny bone."""
    out = np.full(len(bones), -1, dtype=np.int64)
    for i, b in enumerate(bones):  # parents come before children
        if b in BONE_TO_JOINT:
            out[i] = JOINT_INDEX[BONE_TO_JOINT[b]]
        elif parents[i] >= 0:
            out[i] = out[parents[i]]
        else:
            raise ValueError(f"root bone {b!r} has no joint")
    missing = set(BONE_TO_JOINT) - set(bones)
    if missing:
        raise ValueError(f"Anny rig lacks bones {sorted(missing)}")
    return out


def rest_joints_from_heads(heads: np.ndarray, bones: list[str]) -> np.ndarray:
    idx = {b: i for i, b in enumerate(bones)}
    joints = np.zeros((NUM_JOINTS, 3))
    for name, bone in JOINT_FROM_BONE.items():
        joints[JOINT_INDEX[name]] = heads[idx[bone]]
    hips = 0.5 * (heads[idx["upperleg01.L"]] + heads[idx["upperleg01.R"]])
    joints[0] = (hips[0], heads[idx["spine04"]][1], hips[2])  # canonical frame: [1] is height
    return joints


def largest_component(vertices: np.ndarray, triangles: np.ndarray):
    """Keep the largest face-connected piece (the body; drops the eyeballs and the tongue)."""
    import trimesh  # noqa: PLC0415

    mesh = trimesh.Trimesh(vertices, triangles, process=False)
    comps = trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(triangles)))
    keep = np.sort(max(comps, key=len))
    tri = triangles[keep]
    used = np.unique(tri)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[tri]


def decimate(vertices: np.ndarray, triangles: np.ndarray, target_vertices: int):
    import fast_simplification  # noqa: PLC0415

    # closed genus-0 surface: F = 2V - 4.  agg=7 (the default) leaves a few duplicate faces here;
    # agg=5 keeps the surface closed and manifold
    pts, tri = fast_simplification.simplify(
        vertices.astype(np.float64), triangles.astype(np.int32), target_count=2 * target_vertices - 4, agg=5.0
    )
    # drop vertices no face uses (the simplifier may leave some)
    used = np.unique(tri)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    pts, tri = np.asarray(pts, dtype=np.float64)[used], remap[tri]
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    if not (uses == 2).all() or len(pts) - len(uses) + len(tri) != 2:
        raise RuntimeError("decimated body surface is not a closed genus-0 manifold")
    return pts, tri


def transfer_weights(src_v, src_tri, src_w, dst_v) -> np.ndarray:
    """Weights at ``dst_v`` interpolated barycentrically from the closest point of the source surface."""
    import open3d as o3d  # noqa: PLC0415

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(src_v.astype(np.float32)), o3d.core.Tensor(src_tri.astype(np.uint32)))
    ans = scene.compute_closest_points(o3d.core.Tensor(dst_v.astype(np.float32)))
    tri_id = ans["primitive_ids"].numpy().astype(np.int64)
    uv = ans["primitive_uvs"].numpy().astype(np.float64)
    bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1).clip(0.0, 1.0)
    bary /= bary.sum(1, keepdims=True)
    corners = src_tri[tri_id]                                   # (D, 3)
    return np.einsum("dk,dkj->dj", bary, src_w[corners])


def top_k_weights(w: np.ndarray, k: int):
    """(V, J) dense -> (V, k) indices and weights, largest first, renormalised to sum 1."""
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    vals = np.take_along_axis(w, order, 1)
    vals = np.where(vals > 1e-4, vals, 0.0)
    vals = vals / vals.sum(1, keepdims=True)
    order = np.where(vals > 0, order, 0)       # padding slots point at the pelvis with weight 0
    return order.astype(np.int16), vals.astype(np.float32)


def farthest_point_sampling(points: np.ndarray, n: int, start: int) -> np.ndarray:
    chosen = [int(start)]
    d = np.linalg.norm(points - points[start], axis=1)
    for _ in range(n - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return np.asarray(chosen, dtype=np.int32)


def write_npz_deterministic(path: Path, arrays: dict) -> None:
    """Like ``np.savez_compressed`` but with fixed zip timestamps, so rebuilding gives the same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue(), compresslevel=9)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def render(path: Path, v, f, joints, anchors) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    from matplotlib.collections import PolyCollection  # noqa: PLC0415

    tri = v[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    # (title, horizontal axis, depth axis, horizontal sign, light direction in the world)
    views = (("front, camera on +z\nthe body's left (+x) on the right", 0, 2, 1.0, (0.3, 0.4, 1.0)),
             ("left side, camera on +x\nforward (+z) to the left", 2, 0, -1.0, (1.0, 0.4, 0.3)))
    fig, axes = plt.subplots(1, 2, figsize=(10, 6), dpi=90, gridspec_kw={"width_ratios": [2.0, 0.72]})
    for ax, (title, h, d, sgn, light) in zip(axes, views):
        light = np.asarray(light) / np.linalg.norm(light)
        facing = normals[:, d] > 0
        order = np.argsort(tri[facing][:, :, d].mean(1), kind="stable")   # painter's algorithm
        polys = tri[facing][order][:, :, [h, 1]] * np.array([sgn, 1.0])
        shade = 0.3 + 0.7 * np.clip(normals[facing][order] @ light, 0.0, 1.0)
        ax.add_collection(PolyCollection(polys, facecolors=np.c_[shade * 0.85, shade * 0.8, shade * 0.75],
                                         edgecolors="none"))
        for j in range(1, NUM_JOINTS):
            p = PARENTS[j]
            ax.plot([sgn * joints[p, h], sgn * joints[j, h]], [joints[p, 1], joints[j, 1]], "-", c="tab:red", lw=1.2)
        ax.scatter(sgn * v[anchors, h], v[anchors, 1], s=9, c="tab:blue", zorder=3, label="64 anchors")
        ax.scatter(sgn * joints[:, h], joints[:, 1], s=14, c="tab:red", zorder=4, label="22 joints")
        for name in ("l_wrist", "l_ankle", "l_shoulder", "head") if h == 0 else ("head", "l_foot"):
            j = JOINT_INDEX[name]
            ax.annotate(name, (sgn * joints[j, h], joints[j, 1]), fontsize=7, xytext=(3, 4),
                        textcoords="offset points")
        ax.set_aspect("equal")
        lo, hi = (sgn * v[:, h]).min(), (sgn * v[:, h]).max()
        ax.set_xlim(lo - 0.05, hi + 0.05)
        ax.set_ylim(v[:, 1].min() - 0.05, v[:, 1].max() + 0.05)
        ax.set_title(title, fontsize=8)
        ax.set_xlabel("x (m)" if h == 0 else "z (m), negated", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, metadata={"Software": None})
    plt.close(fig)


def build(out_dir: Path, cache_dir: Path) -> dict:
    anny = load_anny(cache_dir)
    R = ANNY_TO_CANONICAL
    verts_full = anny["vertices"] @ R.T
    heads = anny["heads"] @ R.T
    bone_joint = bone_joint_map(anny["bones"], anny["parents"])
    onehot = np.zeros((len(anny["bones"]), NUM_JOINTS))
    onehot[np.arange(len(bone_joint)), bone_joint] = 1.0
    w22_full = anny["weights"] @ onehot                                    # (V, 22)
    w22_full /= w22_full.sum(1, keepdims=True)

    rest_joints = rest_joints_from_heads(heads, anny["bones"])
    pelvis = rest_joints[0].copy()
    rest_joints -= pelvis
    verts_full -= pelvis

    used, tri_body = largest_component(verts_full, anny["triangles"])
    v_body, w_body = verts_full[used], w22_full[used]
    v, f = decimate(v_body, tri_body, TARGET_VERTICES)
    w = transfer_weights(v_body, tri_body, w_body, v)
    skin_idx, skin_w = top_k_weights(w, MAX_INFLUENCES)

    start = int(np.argmin(np.linalg.norm(v, axis=1)))    # vertex nearest the pelvis joint
    anchors = farthest_point_sampling(v, NUM_ANCHORS, start)

    v32 = v.astype(np.float32)
    joints32 = rest_joints.astype(np.float32)
    height = float(v32[:, 1].max() - v32[:, 1].min())
    meta = {
        "format": "scenemi body surface rigged to the SMPL 22-joint skeleton",
        "version": ASSET_VERSION,
        "units": "m",
        "frame": "canonical: y up, body faces +z, its left side is +x, T-pose, pelvis joint at the origin",
        "joint_names": list(JOINT_NAMES),
        "parents": list(PARENTS),
        "source": "Anny 0.6.2 (NAVER LABS Europe) via body-models 0.26.2, MakeHuman 'default' 163-bone rig",
        "licence": "Anny assets CC0-1.0 (MakeHuman/MPFB2); Anny code Apache-2.0; this derived mesh CC0-1.0",
        "phenotype": PHENOTYPE,
        "pose": "Anny t_pose preset, skinned with Anny's own weights",
        "bone_to_joint": {b: JOINT_NAMES[j] for b, j in zip(anny["bones"], bone_joint)},
        "joint_from_bone": {**{"pelvis": PELVIS_RULE}, **JOINT_FROM_BONE},
        "decimation": f"fast-simplification quadric, target {TARGET_VERTICES} vertices; eyes and tongue removed",
        "skinning": f"barycentric transfer from the full surface, top {MAX_INFLUENCES} influences, renormalised",
        "anchors": f"{NUM_ANCHORS} vertices by farthest-point sampling from the vertex nearest the pelvis",
        "height_m": round(height, 4),
        "generator": "scripts/build_body_asset.py",
    }
    npz_path = out_dir / "body_smpl22.npz"
    write_npz_deterministic(npz_path, {
        "vertices": v32,
        "faces": f.astype(np.int32),
        "skin_indices": skin_idx,
        "skin_weights": skin_w,
        "rest_joints": joints32,
        "anchors": anchors,
        "meta": np.array(json.dumps(meta, sort_keys=True)),
    })
    png_path = out_dir / "body_smpl22.png"
    render(png_path, v32, f, joints32, anchors)

    source = ("Anny 0.6.2 by NAVER LABS Europe (https://github.com/naver/anny), read with body-models "
              "0.26.2; Anny's assets (MakeHuman/MPFB2) CC0-1.0, Anny's code Apache-2.0")
    command = "pip install body-models==0.26.2 fast-simplification && pip install --no-deps anny==0.6.2 " \
              "&& python scripts/build_body_asset.py"
    manifest_path = out_dir / "MANIFEST.json"
    manifest = {"assets": {}}
    if manifest_path.exists():
        try:
            manifest = json.loads(manifest_path.read_text())
            manifest.setdefault("assets", {})
        except json.JSONDecodeError:
            manifest = {"assets": {}}
    for p, desc in ((npz_path, "decimated neutral adult body surface skinned to the SMPL 22-joint skeleton"),
                    (png_path, "check render of body_smpl22.npz: front and side views, joints and anchors")):
        manifest["assets"][p.name] = {
            "description": desc,
            "size": p.stat().st_size,
            "sha256": sha256_file(p),
            "source": source,
            "licence": "CC0-1.0 (derived from CC0 assets; generator code Apache-2.0)",
            "version": ASSET_VERSION,
            "rebuild": command,
        }
    write_json(manifest_path, manifest)
    for p in (npz_path, png_path, manifest_path):
        p.chmod(0o644)              # mkstemp made them private
    return {"vertices": len(v32), "faces": len(f), "height": height, "rest_joints": joints32,
            "npz_bytes": npz_path.stat().st_size, "png_bytes": png_path.stat().st_size,
            "bone_to_joint": meta["bone_to_joint"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "scenemi" / "assets", help="output folder")
    ap.add_argument("--cache", type=Path, default=None,
                    help="body-models cache (XDG_CACHE_HOME); default: the repo's ignored .cache/")
    args = ap.parse_args(argv)
    cache = args.cache or REPO / ".cache"
    cache.mkdir(parents=True, exist_ok=True)
    info = build(args.out, cache)
    np.set_printoptions(precision=4, suppress=True)
    print(f"vertices {info['vertices']}, faces {info['faces']}, height {info['height']:.3f} m, "
          f"npz {info['npz_bytes']} B, png {info['png_bytes']} B")
    for name, p in zip(JOINT_NAMES, info["rest_joints"]):
        print(f"  {name:11s} {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
