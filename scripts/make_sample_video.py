"""Render the sample video ``samples/videos/cmu_stand.mp4`` (and its ground-truth camera).

The clip is our shipped body surface (``scenemi/assets/body_smpl22.npz``, derived from the CC0
Anny assets) driven by the CMU mocap excerpt ``tests/fixtures/mocap/cmu_01_01_excerpt.bvh``
(CMU Graphics Lab Motion Capture Database, subject 01 trial 01), imported with
:func:`scenemi.retarget.import_motion` (30 fps, SMPL-22, world z up, floor z = 0, metres).
Every frame of the imported motion is rendered exactly once: no looping, no held frames.

Scene: a checkerboard floor (0.5 m squares, z = 0, squares aligned with the world x/y axes and
corners on multiples of 0.5 m) and a back wall (the plane y = ``WALL_Y``, behind the subject,
with 1 m panel seams and a dado line at 1 m height). A static pinhole camera (OpenCV
convention: x right, y down, z forward; pixel centres at integer coordinates) stands 3.5 m
(horizontally) from the subject's mean position, 1.3 m above the floor, 25 degrees round from
the subject's front so that both floor directions have finite vanishing points, and looks
slightly down at that mean position. Horizontal field of view 60 degrees, 640x360, 30 fps.

Rendering is a self-contained numpy rasterizer: the floor and wall are ray-cast per pixel
(4x4 supersampled), the body is z-buffered triangle by triangle (2x2 supersampled) with
Lambert shading of interpolated vertex normals under one directional light plus ambient, and
the body casts a hard shadow (soft-edged by the supersampling) on the floor along that light.
Frames go to ffmpeg as raw RGB (H.264, yuv420p, CRF 28, single-threaded, bitexact flags, no
metadata); if ffmpeg is missing or fails, OpenCV's ``mp4v`` writer is used instead.

Outputs (from the repository root)::

    samples/videos/cmu_stand.mp4           the video
    samples/ground_truth/cmu_stand.camera.json   the true camera: K, width, height, cam2world (z-up world)

The camera file is ground truth for checking the calibration stages, never a pipeline input.

Run::

    python scripts/make_sample_video.py

Deterministic: the same inputs and the same numpy/ffmpeg builds give byte-identical files.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scenemi.body import BodyModel  # noqa: E402
from scenemi.io.atomic import atomic_path, write_text  # noqa: E402
from scenemi.retarget import import_motion  # noqa: E402

BVH = Path("tests/fixtures/mocap/cmu_01_01_excerpt.bvh")
OUT = Path("samples/videos/cmu_stand.mp4")

WIDTH, HEIGHT = 640, 360
FPS = 30
HFOV_DEG = 60.0
CAM_DISTANCE = 3.5           # m, horizontal, camera -> subject's mean position
CAM_HEIGHT = 1.3             # m above the floor
CAM_AZIMUTH_DEG = 25.0       # round from the subject's front (-y) towards +x
SQUARE = 0.5                 # m, floor checker
WALL_BEHIND = 2.5            # m behind the subject's mean position (along +y)
BG_SS = 4                    # supersampling of the static background
BODY_SS = 2                  # supersampling of the frame (body, shadow)
CRF = 28

FLOOR_LIGHT = np.array([0.80, 0.80, 0.77])
FLOOR_DARK = np.array([0.30, 0.32, 0.36])
WALL = np.array([0.74, 0.70, 0.62])
WALL_LINE = np.array([0.52, 0.49, 0.44])
SKIN = np.array([0.86, 0.70, 0.58])
SHADOW = 0.55                # floor brightness factor in shadow
AMBIENT, DIFFUSE = 0.32, 0.68
# direction towards the light: high, from the camera side and a bit to the left
LIGHT = np.array([-0.35, -0.55, 1.0])
LIGHT = LIGHT / np.linalg.norm(LIGHT)


# ------------------------------------------------------------------------------- camera
def intrinsics(width: int = WIDTH, height: int = HEIGHT, hfov_deg: float = HFOV_DEG) -> np.ndarray:
    f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam2world 4x4 for an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def scaled(K: np.ndarray, s: int) -> np.ndarray:
    """K of the s-times supersampled image (pixel centres at integer coordinates in both)."""
    Ks = K.copy()
    Ks[0, 0] *= s
    Ks[1, 1] *= s
    Ks[0, 2] = s * K[0, 2] + 0.5 * (s - 1)
    Ks[1, 2] = s * K[1, 2] + 0.5 * (s - 1)
    return Ks


def project(P: np.ndarray, K: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> (N, 3): pixel u, v and camera depth z."""
    pc = P @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    return np.stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2], z], axis=1)


def downsample(img: np.ndarray, s: int) -> np.ndarray:
    h, w = img.shape[0] // s, img.shape[1] // s
    return img.reshape(h, s, w, s, *img.shape[2:]).mean(axis=(1, 3))


# --------------------------------------------------------------------------- background
def render_background(K: np.ndarray, c2w: np.ndarray, wall_y: float, s: int, out_s: int):
    """Ray-cast floor + wall at ``s``-times supersampling, returned at ``out_s`` times.

    Returns (rgb (H*out_s, W*out_s, 3), depth (same, camera z), floor mask (same, 0..1)).
    """
    Ks = scaled(K, s)
    h, w = HEIGHT * s, WIDTH * s
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    dc = np.stack([(u - Ks[0, 2]) / Ks[0, 0], (v - Ks[1, 2]) / Ks[1, 1], np.ones_like(u)], axis=-1)
    d = dc @ c2w[:3, :3].T          # world ray, camera-z component 1 -> t is the camera depth
    C = c2w[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 2] < 0, -C[2] / d[..., 2], np.inf)
        t_wall = np.where(d[..., 1] > 0, (wall_y - C[1]) / d[..., 1], np.inf)
    floor = t_floor < t_wall
    t = np.where(floor, t_floor, t_wall)
    if not np.isfinite(t).all():
        raise RuntimeError("the camera sees past the floor and wall; move the wall")
    P = C + t[..., None] * d
    checker = (np.floor(P[..., 0] / SQUARE) + np.floor(P[..., 1] / SQUARE)) % 2 == 0
    rgb_floor = np.where(checker[..., None], FLOOR_LIGHT, FLOOR_DARK)
    # wall: 1 m panel seams (vertical) and a dado line at 1 m height, 2 cm wide
    gx = np.abs(P[..., 0] - np.round(P[..., 0]))
    line = (gx < 0.01) | (np.abs(P[..., 2] - 1.0) < 0.01)
    rgb_wall = np.where(line[..., None], WALL_LINE, WALL)
    # a little falloff with height on the wall so it is not flat
    rgb_wall = rgb_wall * (0.92 + 0.08 * np.clip(1.0 - P[..., 2] / 3.0, 0, 1))[..., None]
    rgb = np.where(floor[..., None], rgb_floor, rgb_wall)
    r = s // out_s
    return downsample(rgb, r), downsample(t, r), downsample(floor.astype(np.float64), r)


# ------------------------------------------------------------------------------ raster
def rasterize(uvz: np.ndarray, faces: np.ndarray, h: int, w: int):
    """Candidate pixels of every triangle: (pixel index, face, barycentrics (N, 3), depth).

    ``uvz`` (V, 3) are pixel coordinates and camera depth. A pixel centre is inside when all
    three edge functions agree in sign (either winding), edges included.
    """
    tri = uvz[faces]                                    # (F, 3, 3)
    keep = (tri[:, :, 2] > 1e-3).all(axis=1)
    lo = np.ceil(tri[:, :, :2].min(axis=1)).astype(np.int64)
    hi = np.floor(tri[:, :, :2].max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    nx, ny = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep &= (nx > 0) & (ny > 0)
    f_id = np.nonzero(keep)[0]
    nx, ny, lo = nx[f_id], ny[f_id], lo[f_id]
    cnt = nx * ny
    fi = np.repeat(f_id, cnt)
    k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    nxr = np.repeat(nx, cnt)
    px = np.repeat(lo[:, 0], cnt) + k % nxr
    py = np.repeat(lo[:, 1], cnt) + k // nxr
    a, b, c = tri[fi, 0], tri[fi, 1], tri[fi, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])

    def edge(p, q):
        return (q[:, 0] - p[:, 0]) * (py - p[:, 1]) - (q[:, 1] - p[:, 1]) * (px - p[:, 0])

    w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        bary = np.stack([w0, w1, w2], axis=1) / area[:, None]
    inside = (np.abs(area) > 1e-12) & (bary >= 0).all(axis=1)
    bary, fi, px, py = bary[inside], fi[inside], px[inside], py[inside]
    a, b, c = a[inside], b[inside], c[inside]
    # perspective-correct: 1/z is linear in screen space
    inv_z = bary[:, 0] / a[:, 2] + bary[:, 1] / b[:, 2] + bary[:, 2] / c[:, 2]
    return py * w + px, fi, bary, 1.0 / inv_z


def nearest(pix: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Indices of the nearest candidate of each covered pixel."""
    order = np.lexsort((depth, pix))
    first = np.ones(len(order), dtype=bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    return order[first]


def vertex_normals(V: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.cross(V[faces[:, 1]] - V[faces[:, 0]], V[faces[:, 2]] - V[faces[:, 0]])
    n = np.zeros_like(V)
    for i in range(3):
        np.add.at(n, faces[:, i], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def outward_sign(V: np.ndarray, faces: np.ndarray) -> float:
    """+1 when the faces wind counter-clockwise seen from outside (positive signed volume)."""
    a, b, c = V[faces[:, 0]], V[faces[:, 1]], V[faces[:, 2]]
    return 1.0 if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0 else -1.0


def render_frame(V, faces, sign, K, w2c, bg_rgb, bg_depth, bg_floor, s):
    h, w = HEIGHT * s, WIDTH * s
    Ks = scaled(K, s)
    rgb = bg_rgb.reshape(-1, 3).copy()
    # shadow: the body flattened onto z = 0 along the light, drawn on visible floor only
    Vs = V - (V[:, 2:3] / LIGHT[2]) * LIGHT
    Vs[:, 2] = 0.0
    pix, _, _, _ = rasterize(project(Vs, Ks, w2c), faces, h, w)
    shade = np.ones(h * w)
    shade[np.unique(pix)] = SHADOW
    rgb *= (1.0 - bg_floor.reshape(-1) * (1.0 - shade))[:, None]
    # body
    pix, fi, bary, depth = rasterize(project(V, Ks, w2c), faces, h, w)
    front = depth < bg_depth.reshape(-1)[pix]
    pix, fi, bary, depth = pix[front], fi[front], bary[front], depth[front]
    sel = nearest(pix, depth)
    pix, fi, bary = pix[sel], fi[sel], bary[sel]
    n = sign * vertex_normals(V, faces)
    nf = np.einsum("ij,ijk->ik", bary, n[faces[fi]])
    nf /= np.maximum(np.linalg.norm(nf, axis=1, keepdims=True), 1e-12)
    lam = np.clip(nf @ LIGHT, 0.0, 1.0)
    rgb[pix] = SKIN * (AMBIENT + DIFFUSE * lam)[:, None]
    out = downsample(rgb.reshape(h, w, 3), s)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------- video
def write_video(frames: list[np.ndarray], path: Path, fps: int) -> str:
    h, w = frames[0].shape[:2]
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg:
        with atomic_path(path) as tmp:
            cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                   "-s", f"{w}x{h}", "-r", str(fps), "-i", "-",
                   "-c:v", "libx264", "-preset", "medium", "-crf", str(CRF), "-pix_fmt", "yuv420p",
                   "-threads", "1", "-map_metadata", "-1", "-fflags", "+bitexact",
                   "-flags:v", "+bitexact", "-movflags", "+faststart", str(tmp)]
            proc = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames),
                                  capture_output=True)
            if proc.returncode == 0:
                return "h264 (ffmpeg libx264)"
            print(f"ffmpeg failed ({proc.stderr.decode(errors='replace').strip()}); "
                  "falling back to OpenCV mp4v", file=sys.stderr)
    import cv2
    with atomic_path(path) as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not vw.isOpened():
            raise RuntimeError("neither ffmpeg nor OpenCV could write the video")
        for f in frames:
            vw.write(f[:, :, ::-1])
        vw.release()
    return "mpeg4 (OpenCV mp4v)"


def _compact_json(obj) -> str:
    """Indented JSON with each innermost list of numbers (a matrix row) on one line."""
    text = json.dumps(obj, indent=2)
    return re.sub(r"\[\s*([-0-9.eE+,\s]+?)\s*\]",
                  lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]",
                  text) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bvh", default=str(BVH), help="mocap file (default: %(default)s)")
    ap.add_argument("--out", default=str(OUT), help="video path (default: %(default)s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    bvh = Path(args.bvh)
    out = Path(args.out)
    if not bvh.is_absolute():
        bvh = REPO / bvh
    if not out.is_absolute():
        out = REPO / out

    motion = import_motion(str(bvh))
    body = BodyModel.load()
    verts = np.asarray(body.pose(motion.local_rotmats, motion.transl, motion.skeleton), np.float64)
    faces = body.faces.numpy().astype(np.int64)
    n_frames = len(verts)

    target = verts.reshape(-1, 3).mean(axis=0)          # the subject's mean position
    az = np.radians(CAM_AZIMUTH_DEG)
    eye = np.array([target[0] + CAM_DISTANCE * np.sin(az),
                    target[1] - CAM_DISTANCE * np.cos(az), CAM_HEIGHT])
    c2w = look_at(eye, target)
    w2c = np.linalg.inv(c2w)
    K = intrinsics()
    wall_y = float(target[1] + WALL_BEHIND)

    bg_rgb, bg_depth, bg_floor = render_background(K, c2w, wall_y, BG_SS, BODY_SS)
    sign = outward_sign(verts[0], faces)
    frames = [render_frame(V, faces, sign, K, w2c, bg_rgb, bg_depth, bg_floor, BODY_SS)
              for V in verts]
    codec = write_video(frames, out, FPS)

    cam = {
        "description": "ground truth camera of the rendered sample video (not a pipeline input)",
        "video": out.name,
        "K": K.tolist(),
        "width": WIDTH,
        "height": HEIGHT,
        "cam2world": (c2w + 0.0).tolist(),     # + 0.0: no "-0.0" in the file
        "static": True,
        "fps": FPS,
        "n_frames": n_frames,
        "hfov_deg": HFOV_DEG,
        "camera_height": CAM_HEIGHT,
        "floor": {"normal": [0.0, 0.0, 1.0], "offset": 0.0, "square_m": SQUARE},
        "wall": {"normal": [0.0, -1.0, 0.0], "y": wall_y},
        "conventions": {
            "world": "metres, z up, floor z = 0 (the motion's world frame)",
            "camera": "OpenCV: x right, y down, z forward; cam2world maps camera to world",
            "pixels": "pixel centres at integer coordinates, (0, 0) = centre of the top-left pixel",
        },
        "motion": {"source": bvh.name, "frames": n_frames},
        "generator": "scripts/make_sample_video.py",
    }
    # kept outside the videos folder: it is the truth to check calibration against, not an input
    cam_path = out.parent.parent / "ground_truth" / (out.stem + ".camera.json")
    cam_path.parent.mkdir(parents=True, exist_ok=True)
    write_text(cam_path, _compact_json(cam))
    for p in (out, cam_path):
        p.chmod(0o644)
    dt = time.perf_counter() - t0
    print(f"{out.relative_to(REPO) if out.is_relative_to(REPO) else out}: {n_frames} frames, "
          f"{WIDTH}x{HEIGHT} @ {FPS} fps, {codec}, {out.stat().st_size} bytes; "
          f"{cam_path.name}; {dt:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
