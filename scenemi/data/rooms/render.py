"""A room as a PNG: :func:`render_room` draws a top view and a perspective view of a room
with the body at a few frames, what the model learns from; in a shortcut room also the key
interpolation (its pelvis path, the keys, and its body where it goes deepest into the object)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .catalogue import FurnitureLibrary
from .motion import _default_body, _posed_vertices
from .spec import RoomSpec, _rz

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
    interp = t_hit = None
    if spec.kind == "shortcut" and "shortcut" in spec.motion:
        from scenemi.core.baselines import interpolate

        interp = interpolate(motion_window, spec.motion["shortcut"]["keys"])
        interp_verts = _posed_vertices(interp, body)
        t_hit = _deepest_hit(spec, parts, interp_verts)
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
    if interp is not None:
        ipel, keys = interp.joints[:, 0], spec.motion["shortcut"]["keys"]
        if t_hit is not None:
            ax.add_collection(PolyCollection(interp_verts[t_hit][bfaces][:, :, :2], facecolors=["#34495e"],
                                             edgecolors="none", alpha=0.3, zorder=3))
            ax.plot([], [], "s", color="#34495e", alpha=0.5, label=f"key interpolation, frame {t_hit}")
        ax.plot(ipel[:, 0], ipel[:, 1], "--", color="#34495e", lw=1.3, zorder=4,
                label=f"key interpolation path (keys {', '.join(map(str, keys))})")
        ax.plot(ipel[keys, 0], ipel[keys, 1], "D", color="#34495e", ms=4, zorder=4)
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
    if t_hit is not None:
        polys.append(shaded(interp_verts[t_hit], bfaces, "#7f8c8d"))
    tri = np.concatenate([p[0] for p in polys])
    cols = np.concatenate([p[1] for p in polys])
    ax3.add_collection3d(Poly3DCollection(tri, facecolors=cols, edgecolors="none", linewidths=0, zorder=1))
    ax3.plot(pel[:, 0], pel[:, 1], np.zeros(T) + 0.005, color="#c0392b", lw=1.2, zorder=0.5)
    if interp is not None:
        ax3.plot(ipel[:, 0], ipel[:, 1], np.zeros(T) + 0.005, "--", color="#34495e", lw=1.2, zorder=0.5)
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
    what = "shortcut room" if interp is not None else "room"
    fig.suptitle(title or f"{what} seed {spec.seed}: {m.get('activity')} ({m.get('frames')} frames, "
                 f"path {m.get('path_length_m')} m), support: {sup_txt}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    _save_png(fig, path, dpi)
    plt.close(fig)


def _deepest_hit(spec, parts, interp_verts) -> int | None:
    """The frame where the key interpolation goes deepest into the shortcut object (None: nowhere)."""
    from scenemi.core.scene import Scene

    idx = [i for i, o in enumerate(spec.objects) if o.get("role") == "shortcut"]
    if not idx:
        return None
    _, _, v, f = parts[idx[0]]
    sdf = Scene.from_mesh((v, f)).sdf(interp_verts.reshape(-1, 3)).reshape(len(interp_verts), -1).min(1)
    t = int(np.argmin(sdf))
    return t if sdf[t] < 0 else None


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
