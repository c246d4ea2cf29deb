"""A self-contained HTML page that plays motions as bodies inside the reconstructed scene.

One file, no network: the renderer (Canvas 2D, painter's algorithm, flat shading; no WebGL, so it
also draws in a browser without a GPU) and the data are inline. The data are base64 little-endian
arrays in a JSON block:

* the scene, decimated to at most ``MAX_SCENE_FACES`` triangles and its long triangles split to
  ``MAX_EDGE`` metres (so the painter's depth sort and the near-plane cut stay local), one RGB per
  triangle; the floor (a part named ``floor``, or the triangles lying at z = 0) is drawn first and
  the slab's sides and bottom are dropped;
* the body surface once (rest vertices, faces, 4 skin influences) and per motion and frame the 22
  joint positions and global rotations (quaternions); the page skins the surface itself, by the same
  linear blend skinning as :meth:`scenemi.core.body.BodyModel.pose`. 300 frames of two motions are
  about 1.3 MB.

The page exposes ``window.viewerState`` ({loaded, frame, nFrames, fps, drawnTriangles, draws,
playing, motions: [{name, visible, nFrames, color}], screenJoints: {name: 22 [x, y] pixels of the
skeletons drawn}, lastDrawMs, camera}) and mirrors it after every draw in
``<pre id="viewer-state">`` (JSON) and ``document.body.dataset`` (``loaded``, ``frame``,
``drawnTriangles``). A URL hash drives it for tests and links: ``#frame=K`` opens at frame K,
``#hide=NAME`` hides a motion, ``#play=1`` starts playing, ``#test=1`` runs a scripted sequence
(first draw, slider to ``frame``, hide ``hide`` (default: the last motion), play for 0.5 s) and
stores one state per step in ``viewerState.steps``, then sets ``data-test-done``.
"""
from __future__ import annotations

import base64
import html
import json
import logging
import os

import numpy as np

from scenemi.core import rotations as rot
from scenemi.core.io.atomic import write_text
from scenemi.core.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from scenemi.errors import InputError

PRODUCER = "stages.viewer"
MAX_SCENE_FACES = 8000    # after decimation: with two bodies (~4k front faces each) ~16k fills a frame
MAX_EDGE = 0.5            # metres; longer scene triangles are split
MAX_SPLIT_FACES = 16000   # the splitting stops growing the scene past this
FLOOR_EPS = 1e-3          # metres: triangles within this of z = 0 are floor
FLOOR_RGB = (222, 222, 220)   # brighter than scene.glb's floor: flat shading darkens it
COLOURS = {"refined": "#e4572e", "raw": "#3a7bd5"}
PALETTE = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")


def _b64(a: np.ndarray, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode()


def _decimate(V: np.ndarray, F: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to about ``target`` faces (fast-simplification via trimesh)."""
    if len(F) <= target:
        return V, F
    import trimesh

    m = trimesh.Trimesh(V, F, process=False).simplify_quadric_decimation(face_count=max(4, int(target)))
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _split_long(V: np.ndarray, F: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    edge = max_edge
    while True:   # widen the limit rather than exceed the face budget
        Vs, Fs = trimesh.remesh.subdivide_to_size(V, F, max_edge=edge, max_iter=8)
        if len(Fs) <= MAX_SPLIT_FACES or edge > 50:
            return np.asarray(Vs, np.float64), np.asarray(Fs, np.int64)
        edge *= 1.6


def scene_payload(parts) -> tuple[dict, dict]:
    """The scene's triangles for the page: (payload, counts)."""
    n_in = sum(len(p.faces) for p in parts)
    verts, faces, cols, floor = [], [], [], []
    offset = 0
    for p in parts:
        V, F = p.vertices, p.faces
        fz = V[F][:, :, 2]
        # the floor: the named part, or triangles lying at z = 0; below it nothing is ever seen
        on_floor = np.abs(fz).max(1) <= FLOOR_EPS
        is_floor_part = p.name == "floor"
        keep = on_floor if is_floor_part else ~(fz.max(1) <= FLOOR_EPS) | on_floor
        for sel, fl in ((keep & on_floor, True), (keep & ~on_floor, False)):
            if not sel.any():
                continue
            used, Fi = np.unique(F[sel], return_inverse=True)
            Vi, Fi = V[used], Fi.reshape(-1, 3)
            if not fl:
                budget = max(4, int(MAX_SCENE_FACES * len(Fi) / max(n_in, 1)))
                Vi, Fi = _decimate(Vi, Fi, budget)
            Vi, Fi = _split_long(Vi, Fi, MAX_EDGE)
            verts.append(Vi)
            faces.append(Fi + offset)
            offset += len(Vi)
            rgb = FLOOR_RGB if fl else p.rgba[:3]    # the floor is grey whatever its part's colour
            cols.append(np.tile(np.asarray(rgb, np.uint8), (len(Fi), 1)))
            floor.append(np.full(len(Fi), fl, np.uint8))
    if not faces:
        return {"nv": 0, "nf": 0}, {"source_faces": n_in, "faces": 0}
    V, F = np.concatenate(verts), np.concatenate(faces)
    payload = {"nv": int(len(V)), "nf": int(len(F)), "v": _b64(V, np.float32), "f": _b64(F, np.uint32),
               "c": _b64(np.concatenate(cols), np.uint8), "floor": _b64(np.concatenate(floor), np.uint8),
               "lo": V.min(0).tolist(), "hi": V.max(0).tolist()}
    return payload, {"source_faces": int(n_in), "faces": int(len(F))}


def body_payload(body) -> dict:
    """The body surface once: rest vertices, faces (outward winding), 4 influences per vertex."""
    V = body.vertices.numpy()
    F = body.faces.numpy()
    from stages.gltf_export import skin_influences

    idx, w = skin_influences(body)
    return {"nv": int(len(V)), "nf": int(len(F)), "v": _b64(V, np.float32),
            "f": _b64(F, np.uint16 if len(V) < 65536 else np.uint32), "u16": bool(len(V) < 65536),
            "si": _b64(idx, np.uint8), "sw": _b64(w, np.float32),
            "rest": np.round(body.rest_joints.numpy().astype(np.float64), 6).reshape(-1).tolist()}


def motion_payload(name: str, motion, body, colour: str) -> dict:
    """Per frame: world joints (T, 22, 3) and the skinning rotations as quaternions (w, x, y, z)."""
    glob, _ = body.joint_transforms(motion.local_rotmats, motion.transl, motion.skeleton)
    q = rot.matrix_to_quaternion(glob.numpy())
    J = motion.joints
    return {"name": str(name), "color": colour, "fps": float(motion.fps), "n": int(len(motion)),
            "joints": _b64(J, np.float32), "quats": _b64(q, np.float32),
            "valid": "".join("1" if v else "0" for v in motion.valid)}


def write_viewer(out_html: str | os.PathLike, scene_mesh_path: str | os.PathLike | None, motions: dict,
                 title: str = "", log: logging.Logger | None = None) -> dict:
    """Write the self-contained viewer page (see the module docstring).

    Args:
        out_html: the page to write (atomically).
        scene_mesh_path: ``scene/scene.glb`` (per-object colours, its ``floor`` node grey) or
            ``scene/scene.ply`` or any mesh trimesh reads, world frame; None draws only a floor grid.
        motions: name -> :class:`scenemi.core.motion.Motion` (world frame), e.g. {"refined": ..., "raw": ...};
            "refined" is orange, "raw" blue. They play on one clock (frame k of a motion at its
            own fps; the slider counts frames at the first motion's fps).
        title: shown in the page's title bar and heading.
        log: where to say what was written.
    Returns:
        {path, bytes, frames, fps, motions, scene_faces, scene_source_faces}.
    """
    from scenemi.core.body import BodyModel
    from stages.gltf_export import read_scene_parts

    if not motions:
        raise InputError(None, "no motions to show")
    for name, m in motions.items():
        if len(m) == 0:
            raise InputError(None, f"motion {name!r} has no frames")
        if m.meta.get("frame", "world") != "world":
            raise InputError(None, f"motion {name!r} is in the {m.meta.get('frame')!r} frame, not 'world'")
        if not np.isfinite(m.joints).all():
            raise InputError(None, f"motion {name!r} has non-finite joints")
    parts = read_scene_parts(scene_mesh_path) if scene_mesh_path is not None else []
    scene, counts = scene_payload(parts)
    body = BodyModel.load()
    mps = []
    for k, (name, m) in enumerate(motions.items()):
        mps.append(motion_payload(name, m, body, COLOURS.get(name, PALETTE[k % len(PALETTE)])))
    fps = mps[0]["fps"]
    n_frames = max(int(np.floor((p["n"] - 1) / p["fps"] * fps + 1e-6)) + 1 for p in mps)
    data = {"title": title, "fps": fps, "nFrames": n_frames, "scene": scene, "body": body_payload(body),
            "motions": mps, "parents": list(PARENTS), "jointNames": list(JOINT_NAMES), "numJoints": NUM_JOINTS,
            "meta": {"frame": "world", "up": "z", "units": "m", "producer": PRODUCER}}
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")   # cannot close the <script>
    page = (_TEMPLATE.replace("__TITLE__", html.escape(title or "SceneMI viewer"))
            .replace("__DATA__", blob).replace("__SCRIPT__", _SCRIPT))
    write_text(out_html, page)
    rec = {"path": os.fspath(out_html), "bytes": len(page.encode()), "frames": n_frames, "fps": fps,
           "motions": list(motions), "scene_faces": counts["faces"], "scene_source_faces": counts["source_faces"]}
    if log is not None:
        log.info("viewer: %s, %d frames of %s, %d scene triangles (of %d), %.1f MB", out_html, n_frames,
                 ", ".join(motions), counts["faces"], counts["source_faces"], rec["bytes"] / 1e6)
    return rec


_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>
html, body { margin: 0; height: 100%; overflow: hidden; font: 13px system-ui, sans-serif; background: #f4f4f2; }
#bar { position: absolute; left: 0; right: 0; top: 0; padding: 6px 10px; background: rgba(255,255,255,0.92);
       border-bottom: 1px solid #ccc; display: flex; gap: 12px; align-items: center; flex-wrap: wrap; z-index: 2; }
#bar h1 { font-size: 14px; margin: 0 6px 0 0; }
#slider { flex: 1 1 240px; min-width: 160px; }
#time { font-variant-numeric: tabular-nums; min-width: 150px; }
.sw { display: inline-block; width: 11px; height: 11px; border-radius: 2px; margin-right: 3px; vertical-align: -1px; }
.miss { color: #999; font-size: 11px; }
#help { position: absolute; left: 10px; bottom: 8px; color: #666; font-size: 11px; z-index: 2; }
canvas { display: block; }
</style></head>
<body>
<div id="bar"><h1>__TITLE__</h1>
<button id="play" type="button">play</button>
<input id="slider" type="range" min="0" max="0" step="1" value="0">
<span id="time"></span><span id="toggles"></span>
<label><input id="surface" type="checkbox" checked> surface</label>
<label><input id="skeleton" type="checkbox" checked> skeleton</label>
</div>
<canvas id="view"></canvas>
<div id="help">drag: orbit &middot; shift/right-drag: pan &middot; wheel: zoom &middot; double-click: reset &middot;
space: play/pause &middot; arrows: step &middot; world z up, grid 1 m; lighter bones = the person's left</div>
<pre id="viewer-state" hidden></pre>
<script id="viewer-data" type="application/json">__DATA__</script>
<script>
__SCRIPT__
</script>
</body></html>
"""

_SCRIPT = r"""
"use strict";
(function () {
const D = JSON.parse(document.getElementById("viewer-data").textContent);
function bytes(b64) { const s = atob(b64), u = new Uint8Array(s.length); for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i); return u.buffer; }
const f32 = b => new Float32Array(bytes(b)), u32 = b => new Uint32Array(bytes(b)), u16 = b => new Uint16Array(bytes(b)), u8 = b => new Uint8Array(bytes(b));
const NJ = D.numJoints, PAR = D.parents;
const LEFT = D.jointNames.map(n => n.startsWith("l_"));

// ---- data
const S = D.scene.nf ? {v: f32(D.scene.v), f: u32(D.scene.f), c: u8(D.scene.c), floor: u8(D.scene.floor), nf: D.scene.nf, nv: D.scene.nv} : null;
const B = D.body, bv = f32(B.v), bf = B.u16 ? u16(B.f) : u32(B.f), bsi = u8(B.si), bsw = f32(B.sw), brest = B.rest;
const M = D.motions.map(m => ({name: m.name, color: m.color, fps: m.fps, n: m.n, joints: f32(m.joints), quats: f32(m.quats),
  valid: m.valid, visible: true, rgb: hexRgb(m.color), verts: new Float32Array(B.nv * 3)}));
function hexRgb(h) { return [1, 3, 5].map(i => parseInt(h.substr(i, 2), 16)); }

// ---- camera: orbit about a target, world z up
let lo = [Infinity, Infinity, 0], hi = [-Infinity, -Infinity, 1.8];
for (const m of M) for (let i = 0; i < m.joints.length; i += 3) for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], m.joints[i + k]); hi[k] = Math.max(hi[k], m.joints[i + k]); }
const pathLo = lo.slice(), pathHi = hi.slice();
if (S) for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], D.scene.lo[k]); hi[k] = Math.max(hi[k], D.scene.hi[k]); }
const cam = {};
function resetCamera() {
  cam.target = [(pathLo[0] + pathHi[0]) / 2, (pathLo[1] + pathHi[1]) / 2, 0.8];
  const span = Math.max(pathHi[0] - pathLo[0], pathHi[1] - pathLo[1], 1.0);
  cam.dist = Math.min(2.2 * span + 2.5, 3 * Math.max(hi[0] - lo[0], hi[1] - lo[1], 2) + 2);
  cam.el = 0.42;
  // look at the first motion's front at frame 0: canonical +z (facing) through the pelvis rotation
  const q = M[0].quats.subarray(0, 4), R = qmat(q[0], q[1], q[2], q[3]);
  cam.az = Math.atan2(R[5], R[2]) + 0.5;
}
function qmat(w, x, y, z) {
  return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
          2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
          2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)];
}
resetCamera();

const canvas = document.getElementById("view"), ctx = canvas.getContext("2d");
const bar = document.getElementById("bar");
let W = 0, H = 0, DPR = 1;
function resize() {
  DPR = window.devicePixelRatio || 1; W = window.innerWidth; H = Math.max(50, window.innerHeight);
  canvas.width = Math.round(W * DPR); canvas.height = Math.round(H * DPR);
  canvas.style.width = W + "px"; canvas.style.height = H + "px";
}
// view basis: forward f, right r = f x z, up u = r x f (right-handed, so nothing is mirrored)
let E, Fw, Rt, Up, focal, cx, cy;
function setupView() {
  const ce = Math.cos(cam.el), se = Math.sin(cam.el), ca = Math.cos(cam.az), sa = Math.sin(cam.az);
  E = [cam.target[0] + cam.dist * ce * ca, cam.target[1] + cam.dist * ce * sa, cam.target[2] + cam.dist * se];
  Fw = [-ce * ca, -ce * sa, -se];
  Rt = norm([Fw[1], -Fw[0], 0]);
  Up = [Rt[1] * Fw[2] - Rt[2] * Fw[1], Rt[2] * Fw[0] - Rt[0] * Fw[2], Rt[0] * Fw[1] - Rt[1] * Fw[0]];
  focal = 0.9 * Math.min(W, H - bar.offsetHeight) / Math.tan(0.5 * 0.9);
  cx = W / 2; cy = bar.offsetHeight + (H - bar.offsetHeight) / 2;
}
function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
const NEAR = 0.05;
// projects n points of P (flat xyz) into out (x, y, depth)
function project(P, n, out) {
  for (let i = 0; i < n; i++) {
    const x = P[3 * i] - E[0], y = P[3 * i + 1] - E[1], z = P[3 * i + 2] - E[2];
    const d = x * Fw[0] + y * Fw[1] + z * Fw[2];
    const s = focal / Math.max(d, 1e-6);
    out[3 * i] = cx + s * (x * Rt[0] + y * Rt[1] + z * Rt[2]);
    out[3 * i + 1] = cy - s * (x * Up[0] + y * Up[1] + z * Up[2]);
    out[3 * i + 2] = d;
  }
}
const LIGHT = norm([0.35, -0.45, 0.82]);

// ---- skinning: x = sum_k w_k (R_j x_rest + p_j - R_j r_j), as BodyModel.pose
function motionFrame(m, k) { return Math.min(m.n - 1, Math.max(0, Math.round(k / D.fps * m.fps))); }
function skin(m, t) {
  const Rs = new Float64Array(NJ * 9), Ts = new Float64Array(NJ * 3);
  for (let j = 0; j < NJ; j++) {
    const o = (t * NJ + j) * 4, R = qmat(m.quats[o], m.quats[o + 1], m.quats[o + 2], m.quats[o + 3]);
    const p = 3 * (t * NJ + j), r = 3 * j;
    for (let a = 0; a < 9; a++) Rs[9 * j + a] = R[a];
    for (let a = 0; a < 3; a++) Ts[3 * j + a] = m.joints[p + a] - (R[3 * a] * brest[r] + R[3 * a + 1] * brest[r + 1] + R[3 * a + 2] * brest[r + 2]);
  }
  const out = m.verts;
  for (let v = 0; v < B.nv; v++) {
    const x = bv[3 * v], y = bv[3 * v + 1], z = bv[3 * v + 2];
    let X = 0, Y = 0, Z = 0;
    for (let k = 0; k < 4; k++) {
      const w = bsw[4 * v + k]; if (w === 0) continue;
      const j = bsi[4 * v + k], R = 9 * j, T = 3 * j;
      X += w * (Rs[R] * x + Rs[R + 1] * y + Rs[R + 2] * z + Ts[T]);
      Y += w * (Rs[R + 3] * x + Rs[R + 4] * y + Rs[R + 5] * z + Ts[T + 1]);
      Z += w * (Rs[R + 6] * x + Rs[R + 7] * y + Rs[R + 8] * z + Ts[T + 2]);
    }
    out[3 * v] = X; out[3 * v + 1] = Y; out[3 * v + 2] = Z;
  }
}

// ---- drawing: floor first (nothing above z = 0 is hidden by it from above), then everything else
// depth-sorted far to near (painter's algorithm), then the skeletons on top
const sp = S ? new Float32Array(S.nv * 3) : null, bp = new Float32Array(B.nv * 3);
const cap = (S ? S.nf : 0) + B.nf * M.length;
const triX = new Float32Array(cap * 6), triD = new Float32Array(cap), triC = new Array(cap), order = new Uint32Array(cap);
let nTri = 0;
function shade(rgb, nx, ny, nz, twoSided, vx, vy, vz) {
  let l = nx * LIGHT[0] + ny * LIGHT[1] + nz * LIGHT[2]; if (twoSided) l = Math.abs(l);
  const h = Math.abs(nx * vx + ny * vy + nz * vz);
  // 48 intensity levels: the colour strings are cached, and equal neighbours batch into one path
  const lvl = Math.round((0.32 + 0.45 * Math.max(l, 0) + 0.28 * h) * 40);
  const key = ((rgb[0] << 16) | (rgb[1] << 8) | rgb[2]) * 64 + lvl;
  let s = SHADES.get(key);
  if (s === undefined) {
    const i = lvl / 40;
    s = "rgb(" + Math.min(255, rgb[0] * i | 0) + "," + Math.min(255, rgb[1] * i | 0) + "," + Math.min(255, rgb[2] * i | 0) + ")";
    SHADES.set(key, s);
  }
  return s;
}
const SHADES = new Map();
// adds triangle (a, b, c) of world points P / projected Q; returns false when cut by the near plane or culled
function addTri(P, Q, a, b, c, rgb, twoSided) {
  if (Q[3 * a + 2] < NEAR || Q[3 * b + 2] < NEAR || Q[3 * c + 2] < NEAR) return false;
  const ux = P[3 * b] - P[3 * a], uy = P[3 * b + 1] - P[3 * a + 1], uz = P[3 * b + 2] - P[3 * a + 2];
  const wx = P[3 * c] - P[3 * a], wy = P[3 * c + 1] - P[3 * a + 1], wz = P[3 * c + 2] - P[3 * a + 2];
  let nx = uy * wz - uz * wy, ny = uz * wx - ux * wz, nz = ux * wy - uy * wx;
  const nl = Math.hypot(nx, ny, nz); if (nl < 1e-12) return false;
  nx /= nl; ny /= nl; nz /= nl;
  const vx = P[3 * a] - E[0], vy = P[3 * a + 1] - E[1], vz = P[3 * a + 2] - E[2];
  if (!twoSided && nx * vx + ny * vy + nz * vz >= 0) return false;        // back face
  const o = 6 * nTri;
  triX[o] = Q[3 * a]; triX[o + 1] = Q[3 * a + 1]; triX[o + 2] = Q[3 * b]; triX[o + 3] = Q[3 * b + 1]; triX[o + 4] = Q[3 * c]; triX[o + 5] = Q[3 * c + 1];
  triD[nTri] = (Q[3 * a + 2] + Q[3 * b + 2] + Q[3 * c + 2]) / 3;
  triC[nTri] = shade(rgb, nx, ny, nz, twoSided, Fw[0], Fw[1], Fw[2]);   // one view direction: a plane is one colour
  nTri++; return true;
}
// runs of one colour go into one path: no antialiasing seams inside a run (the flat floor is one
// run); between runs a stroke of the fill colour covers the seams
function fillTris(from, to, idx) {
  let t = from;
  while (t < to) {
    const c = triC[idx[t]];
    ctx.beginPath();
    for (; t < to && triC[idx[t]] === c; t++) {
      const o = 6 * idx[t];
      ctx.moveTo(triX[o], triX[o + 1]); ctx.lineTo(triX[o + 2], triX[o + 3]); ctx.lineTo(triX[o + 4], triX[o + 5]); ctx.closePath();
    }
    ctx.fillStyle = c; ctx.fill(); ctx.strokeStyle = c; ctx.stroke();
  }
}
function line3(a, b) {
  const A = [0, 0, 0], Bq = [0, 0, 0]; project(a, 1, A); project(b, 1, Bq);
  if (A[2] < NEAR || Bq[2] < NEAR) return;
  ctx.moveTo(A[0], A[1]); ctx.lineTo(Bq[0], Bq[1]);
}
function drawGrid() {
  const x0 = Math.floor(lo[0]) - 1, x1 = Math.ceil(hi[0]) + 1, y0 = Math.floor(lo[1]) - 1, y1 = Math.ceil(hi[1]) + 1;
  ctx.lineWidth = 1; ctx.strokeStyle = "rgba(90,90,90,0.35)"; ctx.beginPath();
  for (let x = x0; x <= x1; x++) for (let y = y0; y < y1; y++) line3([x, y, 0], [x, y + 1, 0]);
  for (let y = y0; y <= y1; y++) for (let x = x0; x < x1; x++) line3([x, y, 0], [x + 1, y, 0]);
  ctx.stroke();
}
function drawAxes() {   // a small world-axis gizmo, bottom right: x red, y green, z blue
  const ox = W - 60, oy = H - 60, L = 36;
  const axes = [[1, 0, 0, "#d62728", "x"], [0, 1, 0, "#2ca02c", "y"], [0, 0, 1, "#1f77b4", "z"]];
  ctx.lineWidth = 2; ctx.font = "11px sans-serif";
  for (const [x, y, z, c, n] of axes) {
    const sx = x * Rt[0] + y * Rt[1] + z * Rt[2], sy = -(x * Up[0] + y * Up[1] + z * Up[2]);
    ctx.strokeStyle = c; ctx.fillStyle = c; ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ox + L * sx, oy + L * sy); ctx.stroke();
    ctx.fillText(n, ox + (L + 7) * sx - 3, oy + (L + 7) * sy + 4);
  }
}
const state = window.viewerState = {loaded: false, frame: 0, nFrames: D.nFrames, fps: D.fps, drawnTriangles: 0, draws: 0,
  playing: false, motions: M.map(m => ({name: m.name, visible: true, nFrames: m.n, color: m.color})), camera: cam, steps: [],
  screenJoints: {}, lastDrawMs: 0};
const surfaceBox = document.getElementById("surface"), skeletonBox = document.getElementById("skeleton");
function draw() {
  const t0 = performance.now();
  state.screenJoints = {};
  setupView();
  ctx.setTransform(DPR, 0, 0, DPR, 0, 0);
  const g = ctx.createLinearGradient(0, 0, 0, H); g.addColorStop(0, "#dfe6ee"); g.addColorStop(1, "#f7f7f5");
  ctx.fillStyle = g; ctx.fillRect(0, 0, W, H);
  ctx.lineJoin = "round"; ctx.lineWidth = 0.6;
  nTri = 0;
  let drawn = 0;
  if (S) {
    project(S.v, S.nv, sp);
    for (let t = 0; t < S.nf; t++) if (S.floor[t]) addTri(S.v, sp, S.f[3 * t], S.f[3 * t + 1], S.f[3 * t + 2], [S.c[3 * t], S.c[3 * t + 1], S.c[3 * t + 2]], true);
    const nFloor = nTri; const idx = order.subarray(0, nFloor);
    for (let i = 0; i < nFloor; i++) idx[i] = i;
    idx.sort((a, b) => triD[b] - triD[a]);
    fillTris(0, nFloor, idx); drawn += nFloor;
  }
  drawGrid();
  const start = nTri;
  if (S) for (let t = 0; t < S.nf; t++) if (!S.floor[t]) addTri(S.v, sp, S.f[3 * t], S.f[3 * t + 1], S.f[3 * t + 2], [S.c[3 * t], S.c[3 * t + 1], S.c[3 * t + 2]], true);
  const frames = M.map(m => motionFrame(m, state.frame));
  if (surfaceBox.checked) M.forEach((m, i) => {
    if (!m.visible) return;
    skin(m, frames[i]);
    const tint = m.rgb.map(c => Math.round(0.55 * c + 0.45 * 215));
    project(m.verts, B.nv, bp);   // addTri copies the projected corners, so bp serves every motion
    for (let t = 0; t < B.nf; t++) addTri(m.verts, bp, bf[3 * t], bf[3 * t + 1], bf[3 * t + 2], tint, false);
  });
  const n = nTri - start, idx = order.subarray(0, n);
  for (let i = 0; i < n; i++) idx[i] = start + i;
  idx.sort((a, b) => triD[b] - triD[a]);
  fillTris(0, n, idx); drawn += n;
  if (skeletonBox.checked) M.forEach((m, i) => {
    if (!m.visible) return;
    const J = m.joints.subarray(frames[i] * NJ * 3, (frames[i] + 1) * NJ * 3), Q = new Float32Array(NJ * 3);
    project(J, NJ, Q);
    state.screenJoints[m.name] = Array.from({length: NJ}, (_, j) => [Math.round(Q[3 * j]), Math.round(Q[3 * j + 1])]);
    const light = m.rgb.map(c => Math.round(c + 0.5 * (255 - c)));
    ctx.lineWidth = 3; ctx.lineCap = "round";
    for (let j = 1; j < NJ; j++) {
      const p = PAR[j];
      if (Q[3 * j + 2] < NEAR || Q[3 * p + 2] < NEAR) continue;
      ctx.strokeStyle = LEFT[j] ? "rgb(" + light + ")" : m.color;
      ctx.beginPath(); ctx.moveTo(Q[3 * p], Q[3 * p + 1]); ctx.lineTo(Q[3 * j], Q[3 * j + 1]); ctx.stroke();
    }
    ctx.fillStyle = m.color;
    for (let j = 0; j < NJ; j++) {
      if (Q[3 * j + 2] < NEAR) continue;
      const r = Math.max(1.5, 0.02 * focal / Q[3 * j + 2]);
      ctx.beginPath(); ctx.arc(Q[3 * j], Q[3 * j + 1], r, 0, 2 * Math.PI); ctx.fill();
    }
  });
  drawAxes();
  updateLabels(frames);
  state.drawnTriangles = drawn; state.draws++; state.loaded = true; state.lastDrawMs = Math.round(performance.now() - t0);
  M.forEach((m, i) => { state.motions[i].visible = m.visible; });
  publish();
}
function snapshot() { return JSON.parse(JSON.stringify({loaded: state.loaded, frame: state.frame, nFrames: state.nFrames, fps: state.fps,
  drawnTriangles: state.drawnTriangles, draws: state.draws, playing: state.playing, motions: state.motions,
  screenJoints: state.screenJoints, lastDrawMs: state.lastDrawMs})); }
function publish() {
  const b = document.body.dataset;
  b.loaded = "1"; b.frame = String(state.frame); b.drawnTriangles = String(state.drawnTriangles);
  document.getElementById("viewer-state").textContent = JSON.stringify(Object.assign(snapshot(), {steps: state.steps}));
}

// ---- controls
const slider = document.getElementById("slider"), timeEl = document.getElementById("time"), playBtn = document.getElementById("play");
slider.max = String(D.nFrames - 1);
const missEls = [];
const toggles = document.getElementById("toggles");
M.forEach((m, i) => {
  const lab = document.createElement("label"), cb = document.createElement("input"), miss = document.createElement("span");
  cb.type = "checkbox"; cb.checked = true; cb.id = "show-" + m.name; cb.dataset.motion = m.name;
  cb.addEventListener("change", () => { m.visible = cb.checked; draw(); });
  miss.className = "miss"; missEls.push(miss);
  lab.append(cb, Object.assign(document.createElement("span"), {className: "sw", style: "background:" + m.color}), m.name + " ", miss);
  toggles.append(lab, " ");
});
function updateLabels(frames) {
  timeEl.textContent = "frame " + state.frame + " / " + (D.nFrames - 1) + "  t = " + (state.frame / D.fps).toFixed(2) + " s";
  M.forEach((m, i) => { missEls[i].textContent = m.valid[frames[i]] === "0" ? "(not observed)" : ""; });
}
function setFrame(k) { state.frame = Math.max(0, Math.min(D.nFrames - 1, k | 0)); slider.value = String(state.frame); draw(); }
slider.addEventListener("input", () => setFrame(+slider.value));
surfaceBox.addEventListener("change", draw); skeletonBox.addEventListener("change", draw);
// timers, not requestAnimationFrame: headless browsers run timers on (virtual) time but may never
// produce animation frames; the frame follows the elapsed time, so a slow draw skips frames
let last = 0, acc = 0, timer = null;
function tick() {
  if (!state.playing) return;
  const now = performance.now();
  acc += (now - last) / 1000 * D.fps; last = now;
  if (acc >= 1) { const s = Math.floor(acc); acc -= s; setFrame((state.frame + s) % D.nFrames); }
  timer = setTimeout(tick, 1000 / D.fps);
}
function setPlaying(p) {
  state.playing = p; playBtn.textContent = p ? "pause" : "play"; last = performance.now(); acc = 0;
  clearTimeout(timer); if (p) timer = setTimeout(tick, 1000 / D.fps);
  publish();
}
playBtn.addEventListener("click", () => setPlaying(!state.playing));
window.addEventListener("keydown", e => {
  if (e.target && e.target.tagName === "INPUT" && e.target.type !== "checkbox" && e.key !== " ") return;
  if (e.key === " ") { setPlaying(!state.playing); e.preventDefault(); }
  else if (e.key === "ArrowRight") setFrame(state.frame + 1);
  else if (e.key === "ArrowLeft") setFrame(state.frame - 1);
});
let drag = null;
canvas.addEventListener("contextmenu", e => e.preventDefault());
canvas.addEventListener("mousedown", e => { drag = {x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2}; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", e => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y; drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) {
    const s = cam.dist / focal;
    for (let k = 0; k < 3; k++) cam.target[k] += s * (-dx * Rt[k] + dy * Up[k]);
  } else {
    cam.az -= dx * 0.008; cam.el = Math.max(0.03, Math.min(1.55, cam.el + dy * 0.008));
  }
  draw();
});
canvas.addEventListener("wheel", e => { cam.dist = Math.max(0.3, Math.min(200, cam.dist * Math.exp(e.deltaY * 0.0015))); e.preventDefault(); draw(); }, {passive: false});
canvas.addEventListener("dblclick", () => { resetCamera(); draw(); });
window.addEventListener("resize", () => { resize(); draw(); });

// ---- start, and the URL-hash hooks for links and tests
const H0 = {};
location.hash.replace(/^#/, "").split("&").forEach(kv => { const [k, v] = kv.split("="); if (k) H0[decodeURIComponent(k)] = decodeURIComponent(v || ""); });
resize();
if (H0.test === "1") {
  setFrame(0); state.steps.push(snapshot());
  slider.value = String(H0.frame !== undefined ? +H0.frame : Math.floor(D.nFrames / 2));
  slider.dispatchEvent(new Event("input", {bubbles: true})); state.steps.push(snapshot());
  const cb = document.getElementById("show-" + (H0.hide || M[M.length - 1].name));
  if (cb) cb.click();
  state.steps.push(snapshot());
  playBtn.click();
  setTimeout(() => { state.steps.push(snapshot()); playBtn.click(); document.body.dataset.testDone = "1"; publish(); }, 500);
} else {
  if (H0.hide) for (const name of H0.hide.split(",")) { const cb = document.getElementById("show-" + name); if (cb) { cb.checked = false; M.find(m => m.name === name).visible = false; } }
  setFrame(H0.frame ? +H0.frame : 0);
  if (H0.play === "1") setPlaying(true);
}
})();
"""
