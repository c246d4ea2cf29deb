"""Stage ``refine``: SceneMI re-generates the key poses into a clean motion in the reconstructed scene.

Reads ``keyframes/keyframes.npz`` (its ``valid`` marks the key frames) and ``scene/sdf.npz``;
runs :func:`scenemi.inbetween` (the noisy-keyframe sampler: T* = 20, guidance 2.5, windows of 121
frames, autoregressive with the last 60 frames reused; on a GPU when one is present), then follows
the key file's pre-filtered poses below about 1.5 Hz on the frames where the raw motion is valid
and confident (``refine_follow_sigma``, :func:`scenemi.model.refine.follow_evidence`), and writes:

- ``refine/motion.npz`` (the motion format; ``meta`` says which sampler ran: steps, eta, T*,
  guidance, seed, model, windows) and ``refine/motion.bvh``;
- ``refine/overlay.mp4``: the raw (left) and the refined (right) body (surface and skeleton)
  projected on the video;
- ``refine/render.png``: the refined body in the reconstructed scene, seen from the video's
  camera over the middle frame and from above at a slant, with the raw and refined pelvis paths.
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.config import load_config
from pipeline.formats import read_camera_json, read_video_json
from pipeline.paths import frame_name
from scenemi.core.io.atomic import atomic_path
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.retarget import export_motion
from scenemi.errors import InputError

log = logging.getLogger("stages.refine")

OVERLAY_MAX_WIDTH = 960   # each half of the side-by-side overlay


def load_scene_or_none(path, use: bool, log: logging.Logger):
    """The scene SceneMI sees (None when switched off); a scene that cannot be read is an error."""
    if not use:
        log.info("refine_use_scene is off: SceneMI runs without the scene")
        return None
    from scenemi.core.scene import load_scene

    return load_scene(path)


def observed_frames(keys: Motion, raw: Motion) -> np.ndarray:
    """(T,) bool: the frames the refined motion may follow (``refine_follow_sigma``): the raw
    motion's valid ones that the keyframes stage found confident (its ``not_confident_frames``:
    low landmark visibility, a poor fit; an older key file without them: every valid frame)."""
    seen = np.asarray(raw.valid, bool).copy()
    bad = np.asarray(keys.meta.get("not_confident_frames", []), np.int64)
    seen[bad[(bad >= 0) & (bad < len(seen))]] = False
    return seen


def refine_keys(keys: Motion, scene, cfg: dict, log: logging.Logger, observed: np.ndarray | None = None) -> Motion:
    """:func:`scenemi.inbetween` on the key poses of ``keys`` (its valid frames), whole timeline;
    with ``refine_follow_sigma``, it then follows ``keys``' pre-filtered poses on the frames
    ``observed`` (:func:`observed_frames`)."""
    from scenemi.model.refine import inbetween_noisy_keys

    k = np.flatnonzero(keys.valid)
    if k.size < 2:
        raise InputError(None, f"in-betweening needs at least two key poses, the key file marks {k.size}")
    from scenemi.model.train import pick_device

    device = str(pick_device(cfg["refine_device"]))
    t0 = time.perf_counter()
    out = inbetween_noisy_keys(keys, k, scene, model=cfg["refine_checkpoint"], length=len(keys),
                               steps=int(cfg["refine_steps"]), guidance=float(cfg["refine_guidance"]),
                               t_star=cfg["refine_t_star"], overlap=int(cfg["refine_overlap"]), device=device,
                               seed=int(cfg["refine_seed"]), skeleton=keys.skeleton, progress=False,
                               collision_guidance=float(cfg["refine_collision_guidance"]),
                               floor_contact=bool(cfg["refine_floor_contact"]),
                               key_validation=bool(cfg["refine_key_validation"]),
                               follow_sigma=float(cfg["refine_follow_sigma"]), observed=observed)
    secs = time.perf_counter() - t0
    f = out.meta.get("follow")
    out.meta.update({"device": device, "seconds": round(secs, 2),
                     "sampler": f"{'DDPM, all' if int(cfg['refine_steps']) >= 1000 else 'DDIM respaced,'} "
                                f"{int(cfg['refine_steps'])} steps, eta {out.meta.get('eta')}, "
                                f"T* {out.meta.get('t_star')}, guidance {float(cfg['refine_guidance']):g}"
                                + (f", following the raw below sigma {f['sigma_frames']:g} frames" if f else "")})
    log.info("SceneMI: %d frames, %d keys, %d window(s) on %s in %.1f s (%s; scene: %s)", len(keys), k.size,
             out.meta.get("windows", 0), device, secs, out.meta["sampler"], out.meta.get("scene"))
    if f:
        log.info("then followed the raw motion below a Gaussian of %g frames on %.0f%% of its frames: root moved "
                 "%.1f cm, joints turned %.1f deg on average", f["sigma_frames"], 100 * f["observed_fraction"],
                 100 * f["root_shift_m_mean"], f["rotation_deg_mean"])
    return out


# ------------------------------------------------------------------------------- pictures

def _motion_frame_of_video_frames(video: dict, motion: Motion) -> np.ndarray:
    """For each video frame, the motion frame at its time (the motion's grid starts at the first frame)."""
    from stages.raw_motion import grid_ticks

    return np.clip(grid_ticks(video["frame_times"], motion.fps), 0, len(motion) - 1)


def project_joints(joints: np.ndarray, K: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
    """World joints (T, J, 3) and per-frame cameras (T, 4, 4) -> pixels (T, J, 2); NaN behind."""
    w2c = np.linalg.inv(cam2world)
    Pc = np.einsum("tij,tkj->tki", w2c[:, :3, :3], joints) + w2c[:, None, :3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.einsum("ij,tkj->tki", K, Pc)
        uv = uv[..., :2] / uv[..., 2:3]
    uv[Pc[..., 2] <= 0.05] = np.nan
    return uv


def _cameras(cam: dict, n: int) -> np.ndarray:
    """(n, 4, 4) cam2world of each video frame (a static camera's one, repeated)."""
    M = cam["cam2world_array"]
    return np.broadcast_to(M, (n, 4, 4)).copy() if M.shape == (4, 4) else M[:n]


def write_overlay(path, frames_dir: Path, video: dict, cam: dict, raw: Motion, refined: Motion,
                  log: logging.Logger) -> str:
    """Side by side: the raw body (left) and the refined one (right), surface and skeleton, on the
    video frames."""
    from stages.hmr import _VideoWriter, draw_skeleton
    from stages.segment import iter_frames

    n = int(video["n_frames"])
    W, H = int(video["width"]), int(video["height"])
    s = min(1.0, OVERLAY_MAX_WIDTH / W)
    w, h = int(round(W * s)) // 2 * 2, int(round(H * s)) // 2 * 2
    frame_of = _motion_frame_of_video_frames(video, raw)
    C = _cameras(cam, n)
    K = cam["K_array"]
    uv = {name: project_joints(m.joints[frame_of], K, C) for name, m in (("raw", raw), ("refined", refined))}
    valid = {"raw": raw.valid[frame_of], "refined": refined.valid[frame_of]}
    # the body surface under the skeleton, at the halves' size (about 50 ms a body and frame)
    from scenemi.data.render import posed_vertices

    verts = {}
    for name, m in (("raw", raw), ("refined", refined)):
        verts[name], faces = posed_vertices(m)
    Ks = K.copy()
    Ks[:2] *= np.array([[w / W], [h / H]])
    colour = {"raw": np.array([90.0, 110.0, 230.0]), "refined": np.array([230.0, 150.0, 80.0])}

    def draw(i, img):
        halves = []
        small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        for name in ("raw", "refined"):
            im = small
            if valid[name][i]:
                im = render_view([(verts[name][frame_of[i]], faces, colour[name])], Ks, C[i], w, h, small,
                                 alpha=np.full(len(faces), 0.55))
            im = im.copy()
            draw_skeleton(im, uv[name][i] * np.array([w / W, h / H]) if valid[name][i] else None)
            label = f"{name}  frame {i}"
            cv2.putText(im, label, (10, h - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 4, cv2.LINE_AA)
            cv2.putText(im, label, (10, h - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
            halves.append(im)
        return np.concatenate(halves, axis=1)

    with atomic_path(path) as tmp:
        writer = _VideoWriter(tmp, 2 * w, h, float(video["fps"]), log)
        try:
            for _, img in iter_frames(frames_dir, n, transform=draw):
                writer.write(img)
        finally:
            writer.close()
        return writer.codec


def _shade(V: np.ndarray, F: np.ndarray, light: np.ndarray) -> np.ndarray:
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return 0.35 + 0.65 * np.abs(n @ light)   # two-sided: scene meshes of either winding


def render_view(meshes: list[tuple[np.ndarray, np.ndarray, np.ndarray]], K: np.ndarray, cam2world: np.ndarray,
                width: int, height: int, background: np.ndarray | None = None, alpha: np.ndarray | None = None):
    """Z-buffered flat-shaded triangles (world vertices, faces, RGB per mesh) -> BGR image."""
    from scenemi.data.render import nearest, project, rasterize

    V = np.concatenate([m[0] for m in meshes])
    offs = np.cumsum([0] + [len(m[0]) for m in meshes])[:-1]
    F = np.concatenate([m[1] + o for m, o in zip(meshes, offs)])
    col = np.concatenate([np.broadcast_to(np.asarray(m[2], np.float64), (len(m[1]), 3)) for m in meshes])
    opa = np.ones(len(F)) if alpha is None else alpha
    w2c = np.linalg.inv(cam2world)
    light = w2c[2, :3] * -1.0 + np.array([0.0, 0.0, 0.6])
    light /= np.linalg.norm(light)
    shade = _shade(V, F, light)
    img = (np.full((height, width, 3), 245.0) if background is None else background.astype(np.float64)).reshape(-1, 3)
    pix, fi, _, depth = rasterize(project(V, K, w2c), F, height, width)
    sel = nearest(pix, depth)
    pix, fi = pix[sel], fi[sel]
    rgb = col[fi] * shade[fi, None]
    a = opa[fi, None]
    img[pix] = a * rgb[:, ::-1] + (1 - a) * img[pix]
    return np.clip(img.reshape(height, width, 3), 0, 255).astype(np.uint8)


def write_render(path, scene_mesh: list | None, refined: Motion, raw: Motion, cam: dict, background: np.ndarray | None,
                 frame: int, cam_index: int | None = None, n_bodies: int = 5) -> None:
    """Two views of the refined body in the scene: the video's camera over ``background`` at
    ``frame``, and a slanted view from above with ``n_bodies`` poses along the motion."""
    from scenemi.data.render import look_at, posed_vertices, project

    K = cam["K_array"]
    W, H = int(cam["width"]), int(cam["height"])
    C = cam["cam2world_array"].reshape(-1, 4, 4)
    cam_index = frame if cam_index is None else cam_index
    scene_parts = [(p.vertices, p.faces, np.array([190.0, 190.0, 190.0]) if p.name == "floor"
                    else np.array([200.0, 165.0, 110.0])) for p in (scene_mesh or [])]
    frames = np.flatnonzero(refined.valid)
    picks = np.unique(np.linspace(frames[0], frames[-1], n_bodies).round().astype(int))
    sub = Motion(refined.local_rotmats[np.r_[frame, picks]], refined.transl[np.r_[frame, picks]], refined.skeleton,
                 refined.fps)
    verts, faces = posed_vertices(sub)
    skin = np.array([120.0, 150.0, 230.0])
    # 1. from the video's camera over the frame, the scene see-through so the body shows
    cam_view = render_view(scene_parts + [(verts[0], faces, skin)], K, C[min(cam_index, len(C) - 1)], W, H, background,
                           alpha=np.r_[np.full(sum(len(p[1]) for p in scene_parts), 0.35), np.ones(len(faces))])
    # 2. from above at a slant, around the motion's middle
    root = refined.joints[frames, 0]
    centre = np.r_[root[:, :2].mean(0), 0.6]
    span = max(2.5, float(np.ptp(root[:, :2], axis=0).max()) + 2.0)
    fwd = C[0][:3, 2] * np.array([1.0, 1.0, 0.0])
    fwd = fwd / max(np.linalg.norm(fwd), 1e-9) if np.linalg.norm(fwd) > 1e-6 else np.array([0.0, 1.0, 0.0])
    eye = centre - fwd * span * 1.1 + np.array([0.0, 0.0, span * 0.9])
    Kt = np.array([[W * 0.8, 0, W / 2], [0, W * 0.8, H / 2], [0, 0, 1.0]])
    bodies = []
    for b in range(1, len(verts)):
        a = b / max(1, len(verts) - 1)
        bodies.append((verts[b], faces, skin * (0.55 + 0.45 * a)))
    view = look_at(eye, centre)
    top = render_view(scene_parts + bodies, Kt, view, W, H)
    w2c = np.linalg.inv(view)
    for m, colour in ((raw, (60, 60, 220)), (refined, (200, 120, 40))):
        fr = np.flatnonzero(m.valid)
        p = m.joints[fr, 0] * np.array([1, 1, 0])
        uv = project(p, Kt, w2c)[:, :2]
        ok = np.isfinite(uv).all(1)
        cv2.polylines(top, [np.round(uv[ok]).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
    for text, y, colour in (("raw pelvis path", 30, (60, 60, 220)), ("refined pelvis path", 60, (200, 120, 40))):
        cv2.putText(top, text, (12, y), cv2.FONT_HERSHEY_SIMPLEX, 0.8, colour, 2, cv2.LINE_AA)
    cv2.putText(cam_view, f"refined, frame {frame}", (12, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2,
                cv2.LINE_AA)
    img = np.concatenate([cam_view, top], axis=1)
    s = min(1.0, 1920 / img.shape[1])
    img = cv2.resize(img, (int(img.shape[1] * s), int(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp) + ".png", img):
            raise OSError(f"{path}: could not write the render")
        os.replace(str(tmp) + ".png", tmp)


# ------------------------------------------------------------------------------- the stage

def run(keyframes_npz, scene_sdf, motion_raw, video_json, camera_json, out_npz, out_bvh, out_overlay, out_render,
        cfg: dict | None = None, log: logging.Logger = log, scene_mesh_path=None) -> dict:
    """Refine the key poses in the scene; write the motion (.npz, .bvh), the overlay and the render
    (``scene_mesh_path``: the scene's meshes for it, ``scene/scene.glb``)."""
    cfg = load_config(cfg or {}, require_videos=False)
    keys = load_motion(keyframes_npz)
    raw = load_motion(motion_raw)
    if len(keys) != len(raw):
        raise InputError(keyframes_npz, f"has {len(keys)} frames, the raw motion {motion_raw} has {len(raw)}")
    if np.count_nonzero(keys.valid) < 2:
        raise InputError(keyframes_npz, f"marks {np.count_nonzero(keys.valid)} key pose(s); in-betweening needs two")
    scene = load_scene_or_none(scene_sdf, bool(cfg["refine_use_scene"]), log)
    try:
        refined = refine_keys(keys, scene, cfg, log, observed=observed_frames(keys, raw))
    except InputError as e:
        raise InputError(e.path or keyframes_npz, e.problem) from None
    refined.meta["keyframes"] = os.fspath(keyframes_npz)
    refined.meta["scene_file"] = os.fspath(scene_sdf) if scene is not None else None
    save_motion(out_npz, refined, producer="stages.refine")
    export_motion(out_bvh, refined)
    video = read_video_json(video_json)
    cam = read_camera_json(camera_json)
    frames_dir = Path(video_json).parent
    codec = write_overlay(out_overlay, frames_dir, video, cam, raw, refined, log)
    from stages.gltf_export import read_scene_parts

    mesh = read_scene_parts(scene_mesh_path) if scene_mesh_path is not None else None
    span = np.flatnonzero(refined.valid)
    mid = int(span[len(span) // 2])
    frame_of = _motion_frame_of_video_frames(video, refined)
    vid_frame = int(np.argmin(np.abs(frame_of - mid)))
    bg = cv2.imread(str(frames_dir / frame_name(vid_frame)), cv2.IMREAD_COLOR)
    if bg is not None and bg.shape[:2] != (int(cam["height"]), int(cam["width"])):
        bg = cv2.resize(bg, (int(cam["width"]), int(cam["height"])))
    write_render(out_render, mesh, refined, raw, cam, bg, mid, vid_frame)
    log.info("wrote %s, %s, %s (%s) and %s", out_npz, out_bvh, out_overlay, codec, out_render)
    return {k: refined.meta.get(k) for k in ("sampler", "device", "seconds", "windows", "scene", "key_departure_m")}
