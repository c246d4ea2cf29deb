"""The body in the room: the posed surface, what the motion does, and its swept volume.

:func:`analyse_motion` reads the path, facing, turns and the support a window implies.
Frames where the pelvis is 25 cm or more under standing height, the knees are bent (< 135 deg),
both ankles are near the floor (< 0.25 m) and the trunk is upright are *low*; the longest run of
them (at least 0.2 s) is a sit or a crouch. When the pelvis is at least 25 cm above the ankles and
the buttocks (lowest point of the buttock vertices) at least 22 cm above the floor it is a sit
(``support.type == "seat"``: the placement puts a seat under them); a deeper crouch (pelvis
within 25 cm of the ankles) gets nothing: the feet carry the body. Lying (pelvis under 0.35 m
with the trunk near horizontal) has the floor as its support. The summary says which
(``activity``: walk, stand, sit, crouch, lie).

:class:`_Swept` is the swept volume: the posed body surface of every frame (the body asset's
4,000 vertices), thinned to one point per 1 cm voxel, plus a 5 cm distance grid of it (Euclidean
distance transform) for fast approximate gaps. :func:`synthetic_sit_motion` is a sitting motion
for tests and renders (no mocap of ours sits).
"""
from __future__ import annotations

import functools
import math

import numpy as np

ACTIVITY = {
    "low_pelvis_drop_m": 0.25,    # a low frame: pelvis this far under standing height ...
    "low_knee_deg": 135.0,        # ... knees bent more than this ...
    "low_ankle_m": 0.25,          # ... ankles under this height, trunk upright
    "crouch_pelvis_ankle_m": 0.25,  # pelvis nearer the ankles than this: a crouch, no seat
    "min_seat_m": 0.22,           # buttocks lower than this: no seat
    "lie_pelvis_m": 0.35,         # lying: pelvis under this, trunk near horizontal
}


@functools.lru_cache(maxsize=1)
def _default_body():
    from scenemi.core.body import BodyModel

    return BodyModel.load()


def _buttocks(body) -> np.ndarray:
    """The buttock vertices: on the rest mesh (pelvis at the origin, y up, facing +z) those behind
    the pelvis (z < -1 cm), 2 to 25 cm under it, within 17 cm of the mid-plane."""
    key = "rooms_buttocks"
    m = body._cache.get(key)
    if m is None:
        v = body.vertices.cpu().numpy()
        m = (v[:, 1] > -0.25) & (v[:, 1] < -0.02) & (v[:, 2] < -0.01) & (np.abs(v[:, 0]) < 0.17)
        body._cache[key] = m
    return m


def _trunk_and_legs(body) -> np.ndarray:
    """The vertices not carried mostly by an arm joint (shoulder, elbow, wrist): trunk, head, legs."""
    key = "rooms_trunk_and_legs"
    m = body._cache.get(key)
    if m is None:
        from scenemi.core.skeleton import JOINT_INDEX as J

        idx, w = body.skin_indices.cpu().numpy(), body.skin_weights.cpu().numpy()
        main = idx[np.arange(len(idx)), w.argmax(1)]
        arms = [J[f"{side}_{j}"] for side in ("l", "r") for j in ("shoulder", "elbow", "wrist")]
        m = ~np.isin(main, arms)
        body._cache[key] = m
    return m


def _posed_vertices(motion, body) -> np.ndarray:
    return body.pose(motion.local_rotmats.astype(np.float32), motion.transl.astype(np.float32), motion.skeleton)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _knee_angles(j: np.ndarray) -> np.ndarray:
    from scenemi.core.skeleton import JOINT_INDEX as J

    out = []
    for h, k, a in (("l_hip", "l_knee", "l_ankle"), ("r_hip", "r_knee", "r_ankle")):
        u = j[:, J[h]] - j[:, J[k]]
        v = j[:, J[a]] - j[:, J[k]]
        c = (u * v).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-9)
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return np.mean(out, 0)


def _smooth(x: np.ndarray, k: int = 9) -> np.ndarray:
    if len(x) < 3:
        return x.copy()
    k = max(1, min(k, len(x)) // 2 * 2 + 1)
    pad = np.concatenate([np.repeat(x[:1], k // 2, 0), x, np.repeat(x[-1:], k // 2, 0)])
    ker = np.ones(k) / k
    return np.stack([np.convolve(pad[:, i], ker, mode="valid") for i in range(x.shape[1])], 1)


def analyse_motion(motion, vertices: np.ndarray, body) -> dict:
    """Path, facing, turns and the support the motion implies (see the module doc).

    Returns a dict with JSON-able ``summary`` and numpy arrays for placement (``path``, ``tangent``,
    ``turn_rate``, ``facing``).
    """
    from scenemi.core.skeleton import JOINT_INDEX as J

    j = motion.joints
    T = len(j)
    fps = float(motion.fps)
    pel = j[:, 0]
    off = motion.skeleton.offsets
    stand = abs(off[J["l_hip"], 1]) + np.linalg.norm(off[J["l_knee"]]) + np.linalg.norm(off[J["l_ankle"]]) + 0.075
    # facing: the pelvis' canonical +z (forward) in the world
    fwd = motion.local_rotmats[:, 0] @ np.array([0.0, 0.0, 1.0])
    facing = fwd[:, :2] / np.maximum(np.linalg.norm(fwd[:, :2], axis=1, keepdims=True), 1e-9)
    path = pel[:, :2]
    sp = _smooth(path)
    vel = np.gradient(sp, axis=0) * fps if T > 1 else np.zeros((T, 2))
    speed = np.linalg.norm(vel, axis=1)
    moving = speed > 0.2
    tangent = np.where(moving[:, None], vel / np.maximum(speed[:, None], 1e-9), facing)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    # turning: the heading smoothed over half a second (steps sway it), in rad/s
    turn_rate = np.gradient(_smooth(heading[:, None], int(0.5 * fps))[:, 0]) * fps if T > 1 else np.zeros(T)
    turn_rate = np.where(moving, turn_rate, 0.0)
    path_len = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if T > 1 else 0.0

    knee = _knee_angles(j)
    ankles = j[:, [J["l_ankle"], J["r_ankle"]], 2].max(1)
    trunk = j[:, J["spine3"]] - pel
    upright = trunk[:, 2] / np.maximum(np.linalg.norm(trunk, axis=1), 1e-9)
    C = ACTIVITY
    min_run = max(3, int(round(0.2 * fps)))
    low = (pel[:, 2] < stand - C["low_pelvis_drop_m"]) & (knee < C["low_knee_deg"]) & \
          (ankles < C["low_ankle_m"]) & (upright > 0.6)
    lying = (pel[:, 2] < C["lie_pelvis_m"]) & (upright < 0.5)
    summary = {"frames": int(T), "fps": fps, "path_length_m": round(path_len, 3),
               "pelvis_z": [round(float(pel[:, 2].min()), 3), round(float(pel[:, 2].max()), 3)],
               "standing_pelvis_m": round(float(stand), 3)}
    support = {"type": "none"}
    activity = "walk" if path_len > 0.5 else "stand"
    lie_runs = [r for r in _runs(lying) if r[1] - r[0] >= min_run]
    low_runs = [r for r in _runs(low) if r[1] - r[0] >= min_run]
    if lie_runs:
        a, b = max(lie_runs, key=lambda r: r[1] - r[0])
        activity = "lie"
        support = {"type": "floor", "frames": [int(a), int(b - 1)]}
    elif low_runs:
        a, b = max(low_runs, key=lambda r: (r[1] - r[0], -pel[r[0]:r[1], 2].min()))
        seg = np.arange(a, b)
        zmin = pel[seg, 2].min()
        frames = seg[pel[seg, 2] <= zmin + 0.05]
        hv = vertices[frames][:, _buttocks(body)]                        # (n, B, 3)
        bz = float(hv[..., 2].min())
        # contact patch: buttock points within 4 cm of each frame's lowest one
        lowest = hv[..., 2].min(1, keepdims=True)
        patch = hv[hv[..., 2] <= lowest + 0.04]
        bxy = patch[:, :2].mean(0)
        above_ankles = float((pel[frames, 2] - j[frames][:, [J["l_ankle"], J["r_ankle"]], 2].mean(1)).min())
        f = facing[frames].mean(0)
        f = f / max(np.linalg.norm(f), 1e-9)
        support = {"frames": [int(frames[0]), int(frames[-1])], "buttock_z": round(bz, 4),
                   "buttock_xy": [round(float(x), 4) for x in bxy],
                   "facing_yaw": round(float(math.atan2(-f[0], f[1])), 4),
                   "pelvis_above_ankles_m": round(above_ankles, 3)}
        if above_ankles < C["crouch_pelvis_ankle_m"]:
            activity = "crouch"
            support.update(type="none", reason="deep crouch: the feet carry the body")
        elif bz < C["min_seat_m"]:
            activity = "crouch"
            support.update(type="none", reason=f"buttocks {bz:.2f} m above the floor: too low for a seat")
        else:
            activity = "sit"
            support["type"] = "seat"
    summary["activity"] = activity
    summary["support"] = support
    return {"summary": summary, "path": path, "tangent": tangent, "turn_rate": turn_rate, "facing": facing,
            "moving": moving, "path_length": path_len}


class _Swept:
    """The swept body surface: the points thinned to one per ``voxel`` (exact checks) and a coarse
    distance grid (5 cm cells, Euclidean distance transform) for fast approximate gaps."""

    def __init__(self, vertices: np.ndarray, voxel: float, grid: float = 0.05, reach: float = 1.2):
        from scipy import ndimage

        p = np.asarray(vertices, np.float64).reshape(-1, 3)
        key = np.floor(p / voxel).astype(np.int64)
        key -= key.min(0)
        dims = key.max(0) + 1
        flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
        _, first = np.unique(flat, return_index=True)
        self.points = p[np.sort(first)]
        self.lo, self.hi = self.points.min(0), self.points.max(0)
        self.grid = grid
        self.origin = np.array([self.lo[0] - reach, self.lo[1] - reach, min(self.lo[2], 0.0) - grid])
        top = max(self.hi[2], 0.5) + 0.6
        shape = np.ceil((np.array([self.hi[0] + reach, self.hi[1] + reach, top]) - self.origin) / grid).astype(int) + 1
        idx = np.floor((self.points - self.origin) / grid).astype(np.int64)
        occ = np.zeros(tuple(shape), bool)
        occ[tuple(idx.T)] = True
        self.dist = ndimage.distance_transform_edt(~occ, sampling=grid).astype(np.float32)
        self.shape = np.array(shape)

    def gap(self, points: np.ndarray) -> float:
        """Approximate smallest distance of ``points`` to the swept surface (about +-3 cm)."""
        idx = np.floor((points - self.origin) / self.grid).astype(np.int64)
        inside = ((idx >= 0) & (idx < self.shape)).all(1)
        if not inside.any():
            return math.inf
        idx = idx[inside]
        return max(float(self.dist[idx[:, 0], idx[:, 1], idx[:, 2]].min()) - 0.5 * self.grid, 0.0)

    def crop(self, lo, hi) -> np.ndarray:
        p = self.points
        m = (p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0]) & (p[:, 1] >= lo[1]) & (p[:, 1] <= hi[1]) & (p[:, 2] <= hi[2])
        return p[m]


def synthetic_sit_motion(n_stand: int = 10, n_down: int = 20, n_hold: int = 30, knee_deg: float = 90.0,
                         skeleton=None, fps: float = 30.0):
    """A person facing +y sits down and stays seated (hips and knees bent to 90 deg, the feet
    planted at the origin): no mocap of ours sits, so tests and the room renders use this."""
    from scenemi.core import rotations as rot
    from scenemi.core.motion import Motion
    from scenemi.core.skeleton import JOINT_INDEX as J, Skeleton, fk_numpy
    from scenemi.data.synthetic import UPRIGHT_FACING_Y

    T = n_stand + n_down + n_hold
    s = np.concatenate([np.zeros(n_stand), 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n_down)), np.ones(n_hold)])
    aa = np.zeros((T, 22, 3))
    for j in ("l_hip", "r_hip"):
        aa[:, J[j], 0] = -np.radians(90.0) * s          # thighs forward
    for j in ("l_knee", "r_knee"):
        aa[:, J[j], 0] = np.radians(knee_deg) * s       # shins down
    aa[:, J["spine1"], 0] = 0.15 * s                    # a slight forward lean
    for j, sign in (("l_shoulder", -1), ("r_shoulder", 1)):
        aa[:, J[j], 2] = sign * np.radians(70.0)        # arms down
    R = rot.axis_angle_to_matrix(aa)
    R[:, 0] = UPRIGHT_FACING_Y @ R[:, 0]
    sk = skeleton or Skeleton.default()
    j0 = fk_numpy(R, np.zeros((T, 3)), sk)
    ankles = j0[:, [J["l_ankle"], J["r_ankle"]]].mean(1)
    transl = np.array([0.0, 0.0, 0.085]) - ankles
    return Motion(R, transl, sk, fps, meta={"source": "synthetic_sit_motion"})
