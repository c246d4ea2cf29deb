"""Structure from motion (pycolmap) for a moving camera, and its metric scale."""
from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from scenemi.errors import InputError

from .. import geometry as geo
from .inputs import _load_gray

#: Structure from motion (moving camera): at most this many frames (evenly strided) go into
#: pycolmap; poses of the frames in between are interpolated.
SFM_MAX_FRAMES = 80
SFM_MAX_FEATURES = 2048
SFM_SEQUENTIAL_OVERLAP = 10
#: The initial pair's minimum triangulation angle (degrees; COLMAP's default 16 suits photo
#: collections, video frames have small baselines).
SFM_INIT_MIN_TRI_ANGLE_DEG = 4.0
#: Features on frames no larger than this (longest side, px): a 1080p clip is matched at 1024.
SFM_MAX_IMAGE_SIZE = 1024
#: SfM runs on one thread with a fixed seed, because two runs of one clip must give one
#: camera.json: with two extraction threads the images enter the database in a varying order
#: (other image ids, another reconstruction: measured on the test clip), and COLMAP's threaded
#: matching and bundle adjustment are not repeatable either.
SFM_THREADS = 1
SFM_SEED = 0
#: SfM is used only when it registers at least this fraction of the frames given to it.
SFM_MIN_REGISTERED_FRAC = 0.6
#: The floor in the SfM cloud: planes whose normal is within this angle (deg) of the body's
#: vertical, inliers within ``SFM_FLOOR_INLIER_FRAC`` of the median point distance, at least
#: ``SFM_FLOOR_MIN_POINTS`` of them, below every camera.
SFM_FLOOR_MAX_DEG = 20.0
SFM_FLOOR_INLIER_FRAC = 0.01
SFM_FLOOR_MIN_POINTS = 30
SFM_FLOOR_RANSAC_ITERS = 1000
#: Per-frame scale estimates (metric camera height / SfM camera height) whose 90th and 10th
#: percentiles differ more than this factor mean a failed reconstruction.
SFM_SCALE_MAX_SPREAD = 1.6
#: This fraction of the per-frame scale estimates, the lowest, is left out (frames whose lowest
#: foot is lifted: a runner's flight phases).
SFM_SCALE_DROP_FRAC = 0.3
#: Metric scale (secondary): SfM points within these radii (fractions of the image width, tried in turn)
#: of a foot contact's image position give the depth ratio (PnP depth / SfM depth).
SFM_SCALE_RADII = (0.03, 0.06, 0.12)


def _slerp_poses(ts: np.ndarray, Rs: np.ndarray, Cs: np.ndarray, tq: np.ndarray):
    """Interpolate camera rotations (world->cam, slerp) and centres (linear) at times tq."""
    from scipy.spatial.transform import Rotation, Slerp
    if len(ts) == 1:
        return np.repeat(Rs, len(tq), 0), np.repeat(Cs, len(tq), 0)
    tqc = np.clip(tq, ts[0], ts[-1])
    R = Slerp(ts, Rotation.from_matrix(Rs))(tqc).as_matrix()
    C = np.stack([np.interp(tqc, ts, Cs[:, k]) for k in range(3)], 1)
    return R, C


def sfm_poses(frame_paths: list[Path], mask_paths, K: np.ndarray, width: int, height: int,
              log: logging.Logger, *, max_frames: int | None = None, max_features: int | None = None,
              workdir=None) -> dict:
    """Camera poses of every frame by pycolmap incremental SfM, up to scale.

    The person is masked out of the features; intrinsics fixed to K (PINHOLE). At most
    ``SFM_MAX_FRAMES`` evenly strided frames; the rest are interpolated. Returns
    ``{"R" (T,3,3) world->cam, "C" (T,3) centres, "registered" (T,) bool (reconstructed, not
    interpolated), "points" (P,3), "obs": {frame: (xy (k,2), point index (k,))}, "n_images"}``
    in SfM units. Raises InputError when pycolmap is missing or the reconstruction fails.
    """
    try:
        import pycolmap
    except ImportError:
        raise InputError(frame_paths[0].parent if frame_paths else None,
                         "the camera moves, and a moving camera needs pycolmap (pip install "
                         "pycolmap==4.2.1) for structure from motion; or set static_camera: true "
                         "if the camera is in fact static") from None
    T = len(frame_paths)
    stride = max(1, math.ceil(T / (max_frames or SFM_MAX_FRAMES)))
    use = list(range(0, T, stride))
    if use[-1] != T - 1:
        use.append(T - 1)
    pycolmap.set_random_seed(SFM_SEED)  # before matching too: its geometric verification is RANSAC
    tmp = Path(tempfile.mkdtemp(prefix="scenemi_sfm_", dir=workdir))
    old_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = int(os.environ.get("SCENEMI_COLMAP_LOGLEVEL", 2))  # COLMAP's own INFO lines would flood the job's log
    try:
        img_dir, mask_dir = tmp / "images", tmp / "masks"
        img_dir.mkdir()
        mask_dir.mkdir()
        names = []
        for i in use:
            name = frame_paths[i].name
            names.append(name)
            try:
                os.symlink(os.path.abspath(frame_paths[i]), img_dir / name)
            except OSError:
                shutil.copy(frame_paths[i], img_dir / name)
            m = _load_gray(mask_paths[i]) if mask_paths and mask_paths[i] is not None else None
            keep = np.full((height, width), 255, np.uint8)
            if m is not None:
                if m.shape != (height, width):
                    m = cv2.resize(m, (width, height), interpolation=cv2.INTER_NEAREST)
                m = cv2.dilate((m > 127).astype(np.uint8), np.ones((15, 15), np.uint8))
                keep[m > 0] = 0  # COLMAP: features on black mask pixels are ignored
            cv2.imwrite(os.fspath(mask_dir / (name + ".png")), keep)
        db = tmp / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(f"{x:.6f}" for x in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
        reader.mask_path = os.fspath(mask_dir)
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = SFM_THREADS
        ext.use_gpu = False
        ext.max_image_size = SFM_MAX_IMAGE_SIZE
        ext.sift.max_num_features = max_features or SFM_MAX_FEATURES
        log.info("SfM: extracting features on %d frames (stride %d)", len(use), stride)
        pycolmap.extract_features(db, img_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext,
                                  device=pycolmap.Device.cpu)
        match = pycolmap.FeatureMatchingOptions()
        match.num_threads = SFM_THREADS
        match.use_gpu = False
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = SFM_SEQUENTIAL_OVERLAP
        pairing.loop_detection = False
        log.info("SfM: sequential matching")
        pycolmap.match_sequential(db, matching_options=match, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
        opts = pycolmap.IncrementalPipelineOptions()
        opts.num_threads = SFM_THREADS
        opts.random_seed = SFM_SEED
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        opts.multiple_models = False
        # video: small baselines between neighbouring frames, intrinsics known
        opts.mapper.init_min_tri_angle = SFM_INIT_MIN_TRI_ANGLE_DEG
        opts.mapper.init_min_num_inliers = 50
        opts.mapper.abs_pose_refine_focal_length = False
        opts.mapper.abs_pose_refine_extra_params = False
        log.info("SfM: incremental mapping")
        out = tmp / "sparse"
        out.mkdir()
        recs = pycolmap.incremental_mapping(db, img_dir, out, options=opts)
        if not recs:
            raise InputError(frame_paths[0].parent, "structure from motion failed: no reconstruction "
                             "(too little background texture or motion?); a static camera does not need it")
        rec = max(recs.values(), key=lambda r: r.num_reg_images())
        index = {name: i for name, i in zip(names, use)}
        pid_index: dict[int, int] = {}
        pts = []
        for pid, p in rec.points3D.items():
            pid_index[pid] = len(pts)
            pts.append(np.asarray(p.xyz, dtype=np.float64))
        reg_t, reg_R, reg_C, obs = [], [], [], {}
        for img in rec.images.values():
            if not img.has_pose or img.name not in index:
                continue
            i = index[img.name]
            pose = img.cam_from_world()
            R = np.asarray(pose.rotation.matrix(), dtype=np.float64)
            t = np.asarray(pose.translation, dtype=np.float64)
            reg_t.append(i)
            reg_R.append(R)
            reg_C.append(-R.T @ t)
            xy, ids = [], []
            for p2 in img.points2D:
                if p2.has_point3D():
                    xy.append(np.asarray(p2.xy, dtype=np.float64))
                    ids.append(pid_index[p2.point3D_id])
            obs[i] = (np.asarray(xy).reshape(-1, 2), np.asarray(ids, dtype=np.int64))
        if len(reg_t) < 2:
            raise InputError(frame_paths[0].parent, f"structure from motion registered only {len(reg_t)} frame(s)")
        order = np.argsort(reg_t)
        ts = np.asarray(reg_t, dtype=np.float64)[order]
        Rs = np.asarray(reg_R)[order]
        Cs = np.asarray(reg_C)[order]
        R_all, C_all = _slerp_poses(ts, Rs, Cs, np.arange(T, dtype=np.float64))
        registered = np.zeros(T, bool)
        registered[np.asarray(reg_t, dtype=int)] = True
        log.info("SfM: %d of %d frames registered, %d points", len(reg_t), len(use), len(pts))
        return {"R": R_all, "C": C_all, "registered": registered, "points": np.asarray(pts).reshape(-1, 3),
                "obs": obs, "n_images": len(use), "stride": stride}
    finally:
        pycolmap.logging.minloglevel = old_level
        shutil.rmtree(tmp, ignore_errors=True)


def _cam0_from_cam(sfm: dict, scale: float) -> np.ndarray:
    """(T, 4, 4) metric poses of every frame's camera in the first frame's camera frame."""
    R, C = sfm["R"], sfm["C"] * scale
    T = len(R)
    M = np.zeros((T, 4, 4))
    M[:, :3, :3] = R[0] @ np.transpose(R, (0, 2, 1))       # X0 = R0 (R_t^T x + C_t - C0)
    M[:, :3, 3] = (C - C[0]) @ R[0].T
    M[:, 3, 3] = 1.0
    return M


def sfm_metric_scale(sfm: dict, contacts: dict, K: np.ndarray, width: int) -> tuple[float, dict]:
    """Metres per SfM unit, the secondary way (when the cloud has no floor plane): at each foot
    contact (metric, in its camera's frame), the ratio of its depth to the median SfM depth of
    the points seen near its image position. Raises SfmRejected with fewer than 3 ratios or
    when they spread beyond ``SFM_SCALE_MAX_SPREAD`` (p90 / p10)."""
    ratios = []
    used_radius = None
    for rad in SFM_SCALE_RADII:
        r_px = rad * width
        ratios = []
        for x, fi in zip(contacts["points"], contacts["frames"]):
            fi = int(fi)
            if fi not in sfm["obs"] or x[2] <= 0:
                continue
            xy, ids = sfm["obs"][fi]
            if len(ids) == 0:
                continue
            u = K @ x
            u = u[:2] / u[2]
            near = np.linalg.norm(xy - u, axis=1) < r_px
            if near.sum() < 3:
                continue
            Xw = sfm["points"][ids[near]]
            z = (Xw - sfm["C"][fi]) @ sfm["R"][fi][2]
            z = z[z > 0]
            if len(z) >= 3:
                ratios.append(x[2] / float(np.median(z)))
        if len(ratios) >= 3:
            used_radius = rad
            break
    if len(ratios) < 3:
        raise SfmRejected(f"{len(ratios)} reconstructed points near the feet (need 3): the metric scale "
                          "cannot be fixed")
    p10, p90, spread = _check_spread(np.asarray(ratios), "the metric scales at the feet")
    s = float(np.median(ratios))
    return s, {"scale_m_per_unit": s, "method": "depth_near_feet", "n_ratios": len(ratios),
               "radius_frac": used_radius, "ratio_p10_p90": [p10, p90], "spread": spread}


class SfmRejected(Exception):
    """The reconstruction exists but cannot be trusted (the message says why)."""


def _check_spread(ratios: np.ndarray, what: str) -> tuple[float, float, float]:
    """(p10, p90, p90 / p10) of per-estimate metric scales; raises SfmRejected beyond
    ``SFM_SCALE_MAX_SPREAD``: the reconstruction is not consistent with the person."""
    p10, p90 = np.percentile(ratios, [10, 90])
    spread = float(p90 / p10) if p10 > 0 else float("inf")
    if not np.isfinite(spread) or spread > SFM_SCALE_MAX_SPREAD:
        raise SfmRejected(f"{what} spread by a factor {spread:.2f} (p90/p10, more than "
                          f"{SFM_SCALE_MAX_SPREAD}): the reconstruction is not consistent with the person")
    return float(p10), float(p90), spread


def sfm_floor_plane(sfm: dict, up_world: np.ndarray, seed: int = 0) -> dict:
    """The floor in the SfM cloud: the best-supported plane whose normal is within
    ``SFM_FLOOR_MAX_DEG`` of ``up_world`` (the body's vertical in SfM coordinates) and which
    every camera is above. Returns ``{"normal" (up), "d", "n_inliers", "inlier_dist"}``
    (``normal . X + d = 0``, SfM units); raises SfmRejected when there is none."""
    X = np.asarray(sfm["points"], dtype=np.float64).reshape(-1, 3)
    if len(X) < SFM_FLOOR_MIN_POINTS:
        raise SfmRejected(f"{len(X)} reconstructed points: too few to find the floor in them")
    up = geo._unit(np.asarray(up_world, dtype=np.float64))
    C = np.asarray(sfm["C"], dtype=np.float64)
    tau = SFM_FLOOR_INLIER_FRAC * float(np.median(np.linalg.norm(X - C.mean(0), axis=1)))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(X), size=(SFM_FLOOR_RANSAC_ITERS, 3))
    n = np.cross(X[idx[:, 1]] - X[idx[:, 0]], X[idx[:, 2]] - X[idx[:, 0]])
    nn = np.linalg.norm(n, axis=1)
    ok = nn > 1e-12
    n, idx = n[ok] / nn[ok, None], idx[ok]
    n *= np.sign(n @ up)[:, None]
    ok = n @ up > math.cos(math.radians(SFM_FLOOR_MAX_DEG))
    n, idx = n[ok], idx[ok]
    d = -(n * X[idx[:, 0]]).sum(1)
    below = ((C @ n.T) + d > 0).all(0)                  # every camera above the plane
    n, d = n[below], d[below]
    if len(n) == 0:
        raise SfmRejected("no plane of the reconstruction is level with the body's vertical and below "
                          "the cameras: the floor is not in the point cloud")
    score = (np.abs(X @ n.T + d) < tau).sum(0)
    best = int(np.argmax(score))
    if score[best] < SFM_FLOOR_MIN_POINTS:
        raise SfmRejected(f"the best floor plane of the reconstruction has {int(score[best])} points "
                          f"(need {SFM_FLOOR_MIN_POINTS})")
    nb, db = n[best], float(d[best])
    for _ in range(3):  # least squares on the inliers
        inl = np.abs(X @ nb + db) < tau
        c = X[inl].mean(0)
        nb = np.linalg.svd(X[inl] - c, full_matrices=False)[2][-1]
        nb = nb * np.sign(nb @ up)
        db = float(-nb @ c)
    return {"normal": nb, "d": db, "n_inliers": int(inl.sum()), "inlier_dist": tau,
            "angle_to_body_deg": geo.angle_deg(nb, up)}


def sfm_floor_scale(sfm: dict, foot_pts: np.ndarray, heights: np.ndarray, valid: np.ndarray,
                    plane: dict) -> tuple[float, dict]:
    """Metres per SfM unit from the person over all valid frames.

    In every valid frame the lowest sole point (foot point minus its height above the sole,
    along the floor normal in that camera) gives the camera's metric height above the floor,
    ``-n_t . sole``; the SfM floor plane gives the same camera's height in SfM units. Their
    ratio is one estimate a frame; without the lowest ``SFM_SCALE_DROP_FRAC`` of them (frames
    with a lifted foot), their median is the scale. A spread
    of the estimates beyond ``SFM_SCALE_MAX_SPREAD`` (p90 / p10) rejects the reconstruction.
    """
    R, C = sfm["R"], sfm["C"]
    n, d = plane["normal"], plane["d"]
    h_sfm = C @ n + d                                            # (T,) SfM units
    n_cam = R @ n                                                # (T, 3) floor normal per camera
    sole = foot_pts - heights[None, :, None] * n_cam[:, None, :]
    below = -(sole * n_cam[:, None, :]).sum(-1)                  # (T, K) metres below the camera
    below = np.where(np.isfinite(below), below, -np.inf)
    m = below.max(1)                                             # the lowest point of each frame
    ok = np.asarray(valid, bool) & np.isfinite(m) & (m > 0) & (h_sfm > 0)
    if ok.sum() < 3:
        raise SfmRejected(f"only {int(ok.sum())} frames with feet below the camera to fix the metric scale")
    r = m[ok] / h_sfm[ok]
    # a lifted foot (swing, flight) makes its frame's ratio smaller, never larger: the lowest
    # ratios are left out, the median of the rest is the scale
    stance = r >= np.percentile(r, 100 * SFM_SCALE_DROP_FRAC)
    s = float(np.median(r[stance]))
    p10, p90, spread = _check_spread(r, "the per-frame metric scales")
    return s, {"scale_m_per_unit": s, "method": "floor_plane", "n_frames": int(ok.sum()),
               "n_stance": int(stance.sum()), "ratio_p10_p90": [p10, p90], "spread": spread,
               "floor_points": plane["n_inliers"], "floor_angle_to_body_deg": plane["angle_to_body_deg"]}
