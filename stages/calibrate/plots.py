"""The floor plot (``camera/floor_fit.png``)."""
from __future__ import annotations

import numpy as np

from scenemi.core.io.atomic import atomic_path
from scenemi.core.metrics import smooth_path

from .. import geometry as geo


def world_over_frame(image, K: np.ndarray, cam2world: np.ndarray, centre_xy, step: float = 0.5) -> np.ndarray:
    """``image`` (gray or BGR) with the world drawn over it from ``cam2world``: the floor z = 0 as
    a grid of ``step`` metres around ``centre_xy`` (x +-3 m, y -2 .. +6 m from it) and upright
    2 m poles 1.5 m to either side of it and 3 m behind those. A world that is tilted shows: its poles lean against the
    room's verticals and its floor climbs the wall. Returns an RGB array."""
    import cv2

    im = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    cam2world = np.asarray(cam2world, dtype=np.float64)
    lw = max(1, round(im.shape[1] / 640))

    def draw(X, colour, width):
        uv, z = geo.project_points(X, K, cam2world)
        ok = z > 0.2                            # in front of the camera only
        if ok.sum() < 2:
            return
        cv2.polylines(im, [np.round(uv[ok] * 16).astype(np.int32)], False, colour, width, cv2.LINE_AA, shift=4)

    cx, cy = float(centre_xy[0]), float(centre_xy[1])
    xs, ys = np.arange(cx - 3, cx + 3 + 1e-9, step), np.arange(cy - 2, cy + 6 + 1e-9, step)
    t = np.linspace(0, 1, 100)[:, None]
    for x in xs:
        draw(np.hstack([np.full_like(t, x), ys[0] + t * (ys[-1] - ys[0]), 0 * t]), (60, 220, 60), lw)
    for y in ys:
        draw(np.hstack([xs[0] + t * (xs[-1] - xs[0]), np.full_like(t, y), 0 * t]), (60, 220, 60), lw)
    for x, y in ((cx - 1.5, cy), (cx + 1.5, cy), (cx - 1.5, cy + 3), (cx + 1.5, cy + 3)):
        draw(np.array([[x, y, 0.0], [x, y, 2.0]]), (230, 40, 230), 3 * lw)
    return im


def plot_floor(path, contacts: dict, floor: dict, cam2world0: np.ndarray, trajectory=None,
               title_extra: str = "", frame=None) -> None:
    """Top view of the contacts in floor coordinates (inliers / outliers), a side view
    (camera, floor, contacts), the residual histogram and, with ``frame`` = (image, K,
    cam2world of that image), the world drawn over it (:func:`world_over_frame`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    M = np.asarray(cam2world0)
    X = np.asarray(contacts["points"]).reshape(-1, 3)
    Xw = X @ M[:3, :3].T + M[:3, 3]
    inl = np.asarray(floor["inliers"], bool)
    res = np.asarray(floor["residuals"], dtype=np.float64)
    h = float(M[2, 3])
    fig, ax = plt.subplots(1, 4 if frame is not None else 3, figsize=(21 if frame is not None else 15, 4.8))
    a = ax[0]
    a.scatter(Xw[inl, 0], Xw[inl, 1], s=10, c="tab:green", label=f"inliers ({inl.sum()})")
    a.scatter(Xw[~inl, 0], Xw[~inl, 1], s=14, c="tab:red", marker="x", label=f"outliers ({(~inl).sum()})")
    tr = None if trajectory is None else np.asarray(trajectory)[:, :3, 3]
    fwd = M[:3, :3] @ np.array([0.0, 0.0, 1.0])  # the optical axis in the world
    if tr is not None:
        a.plot(tr[:, 0], tr[:, 1], "-", c="tab:blue", lw=1, label="camera path")
    a.plot([0], [0], "^", c="tab:blue", ms=10, label="camera (foot)")
    L = max(0.5, 0.15 * float(np.ptp(Xw[:, 1]) if len(Xw) else 1.0))
    a.arrow(0, 0, L * fwd[0], L * fwd[1], head_width=0.05 * L, color="tab:blue")
    a.set_xlabel("world x (m)")
    a.set_ylabel("world y (m, camera forward)")
    a.set_title("foot contacts on the floor (top view)")
    a.axis("equal")
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="best")
    b = ax[1]
    b.axhline(0, c="k", lw=1.5, label="floor z = 0")
    b.scatter(Xw[inl, 1], Xw[inl, 2], s=10, c="tab:green")
    b.scatter(Xw[~inl, 1], Xw[~inl, 2], s=14, c="tab:red", marker="x")
    b.plot([0], [h], "s", c="tab:blue", ms=9, label=f"camera ({h:.2f} m)")
    b.arrow(0, h, 0.6 * fwd[1], 0.6 * fwd[2], head_width=0.05, color="tab:blue")
    if tr is not None:
        b.plot(tr[:, 1], tr[:, 2], "-", c="tab:blue", lw=1)
    b.set_xlabel("world y (m, forward)")
    b.set_ylabel("height z (m)")
    b.set_title("side view")
    b.axis("equal")
    b.grid(alpha=0.3)
    b.legend(fontsize=8, loc="best")
    c = ax[2]
    r = res[np.isfinite(res)] * 100
    if len(r):
        lim = max(3 * 100 * geo.FLOOR_INLIER_M, float(np.percentile(np.abs(r), 98)))
        c.hist(np.clip(r, -lim, lim), bins=40, range=(-lim, lim), color="tab:gray")
    for s in (-1, 1):
        c.axvline(s * 100 * geo.FLOOR_INLIER_M, c="tab:red", ls="--", lw=1)
    c.set_xlabel("signed distance to the plane (cm)")
    c.set_ylabel("contacts")
    c.set_title(f"residuals (inlier band +-{100 * geo.FLOOR_INLIER_M:.0f} cm)")
    if frame is not None:
        image, K, c2w = frame
        centre = np.median(Xw[inl] if inl.any() else Xw, axis=0) if len(Xw) else np.zeros(3)
        ax[3].imshow(world_over_frame(image, K, c2w, centre[:2]))
        ax[3].set_title("world over the frame: grid 0.5 m, poles 2 m")
        ax[3].axis("off")
    fig.suptitle(f"floor fit: camera height {h:.3f} m, rms {100 * floor['rms']:.1f} cm, "
                 f"{floor['n_inliers']}/{floor['n_points']} inliers, normal from {floor['normal_from']}"
                 + (f" ({floor['degenerate']})" if floor.get("degenerate") else "")
                 + (f"; {title_extra}" if title_extra else ""))
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def plot_camera_motion(path, cam2world: np.ndarray, root_world: np.ndarray, valid: np.ndarray, fps: float,
                       model: str, reason: str, legs_speed=None, tracked_rot=None) -> None:
    """The camera's motion at a glance (``camera/camera_motion.png``): a top view of the camera
    path and the person's root path in the world, the camera's rotation from frame 0 (yaw,
    pitch, roll about the world axes; the rotation tracker's beside it when SfM won), and the
    speeds: camera, person (root, smoothed 0.5 s) and the person's legs (camera-independent).
    Angles in the world: pan about the vertical from frame 0, tilt of the optical axis, roll."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    M = np.asarray(cam2world, dtype=np.float64)
    T = len(root_world)
    if M.ndim == 2:
        M = np.repeat(M[None], T, 0)
    t = np.arange(T) / fps
    C = M[:, :3, 3]
    valid = np.asarray(valid, bool)
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    a = ax[0]
    a.plot(C[:, 0], C[:, 1], "-", c="tab:blue", lw=1.5, label="camera")
    step = max(1, T // 12)
    for i in range(0, T, step):
        f = M[i, :3, 2]
        a.arrow(C[i, 0], C[i, 1], 0.4 * f[0], 0.4 * f[1], head_width=0.08, color="tab:blue", alpha=0.6)
    r = np.where(valid[:, None], root_world, np.nan)
    a.plot(r[:, 0], r[:, 1], "-", c="tab:orange", lw=1.5, label="person (pelvis)")
    a.plot(r[valid][:1, 0], r[valid][:1, 1], "o", c="tab:orange")
    a.set_xlabel("world x (m)")
    a.set_ylabel("world y (m)")
    a.set_title("top view (arrows: the camera's optical axis)")
    a.axis("equal")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    b = ax[1]

    def angles(Rw):
        """pan (about the world vertical, from frame 0), tilt (the optical axis' elevation), roll
        (the camera x axis' elevation), degrees; Rw (T, 3, 3) camera -> world."""
        f, x = Rw[:, :, 2], Rw[:, :, 0]
        yaw = np.degrees(np.unwrap(np.arctan2(f[:, 1], f[:, 0])))
        return (yaw - yaw[0], np.degrees(np.arcsin(np.clip(f[:, 2], -1, 1))),
                np.degrees(np.arcsin(np.clip(x[:, 2], -1, 1))))

    est = angles(M[:, :3, :3])
    trk = None if tracked_rot is None else angles(np.einsum("ij,tjk->tik", M[0, :3, :3], np.asarray(tracked_rot)))
    for k, (name, c) in enumerate((("pan", "tab:blue"), ("tilt", "tab:green"), ("roll", "tab:red"))):
        b.plot(t, est[k], c=c, lw=1.5, label=name)
        if trk is not None:
            b.plot(t, trk[k], "--", c=c, lw=1, alpha=0.7, label=f"{name} (tracker)")
    b.set_xlabel("time (s)")
    b.set_ylabel("degrees")
    b.set_title("camera: pan from frame 0, tilt and roll to the floor")
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    c = ax[2]
    if T > 1:
        c.plot(t[1:], np.linalg.norm(np.diff(C, axis=0), axis=1) * fps, c="tab:blue", lw=1, label="camera")
        if valid.any():  # NaN steps (an invalid frame) leave gaps in the curve
            v = np.linalg.norm(np.diff(smooth_path(root_world, fps, valid=valid), axis=0), axis=1) * fps
            c.plot(t[1:], v, c="tab:orange", lw=1.5, label="person (root, 0.5 s)")
    if legs_speed is not None:
        c.plot(t, legs_speed, c="tab:purple", lw=1, label="person's legs")
    c.set_xlabel("time (s)")
    c.set_ylabel("m/s")
    c.set_title("speeds")
    c.grid(alpha=0.3)
    c.legend(fontsize=8)
    import textwrap
    fig.suptitle("\n".join(textwrap.wrap(f"camera model: {model}: {reason}", 170)[:3]), fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
