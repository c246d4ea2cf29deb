"""Scene reconstruction accuracy on the rendered clips with a true scene (issue 14).

    python benchmarks/scene.py --results DIR [--clips NAME|GLOB ...] [--truth DIR] [--out JSON]
                               [--no-body] [--strict]
    python benchmarks/scene.py --write-holdout-catalogue NPZ [--clips ...] [--truth DIR]

Reads what the workflow left for each clip, ``<results>/<clip>/scene/objects.json`` (the
``scene/`` contract of the scene stages: per object ``label``, ``pose`` 4x4 object -> world,
``size`` [w, d, h], ``centre``, ``yaw_deg``, ``mesh``), ``scene/scene.ply``, ``scene/sdf.npz`` and
``camera/camera.json``, and compares them with the clip's truth in ``--truth`` (default
``samples/ground_truth/``): ``<clip>.scene.json`` (the placed items: ``label``, ``pose``,
``centre``, ``size``, ``yaw_deg``, ``symmetry_deg``), ``<clip>.scene.ply`` (the items merged),
``<clip>.camera.json`` and ``<clip>.motion.npz`` (written by ``scripts/make_sample_video.py``).
It does not run the workflow. Clips: by default every ``<truth>/*.scene.json``.

**One world.** The reconstructed world is the pipeline's own (z up, its floor at z = 0), which
differs from the true world by an unknown turn about z and a shift (and by whatever the floor
fit got wrong). Both files give the same physical camera's cam2world, so a reconstructed point
maps into the true world by

    A = true_cam2world @ inv(pred_cam2world)          (frame 0 when the camera moves)

and every measure below is taken in the true world after this map (:func:`alignment`). The
alignment uses nothing but the camera: an error of the floor fit (height, tilt) or of the metric
scale shows in the object errors, as it should.

Per clip (constants in :data:`CONSTANTS`):

* **matching** (:func:`match_objects`): Hungarian assignment on the horizontal distance between
  the true and the mapped reconstructed bounding-box centres, pairs further apart than
  ``MATCH_GATE_M`` = 1 m left unmatched; labels are not used to match (``label_ok`` says whether
  they agree). ``recall`` = matched / true objects, ``precision`` = matched / reconstructed
  objects (entries labelled floor, wall or person are not objects);
* per matched object (:func:`object_errors`): centre error (m) horizontal and 3D; yaw error (deg)
  raw (the smallest turn between the two yaws) and symmetric-aware (modulo the true item's
  ``symmetry_deg``: 180 for a rectangular table or box, 90 for a square table, 360 = none for a
  chair or sofa; :func:`scenemi.data.render.symmetry_deg`); top height error (m, reconstructed
  top = mapped centre z + h / 2, minus the true top, signed); the yaw comes from the mapped pose's
  rotation (``yaw_deg`` plus the alignment's turn when a pose is missing);
* **Chamfer** (:func:`chamfer`): ``CHAMFER_POINTS`` points sampled by area (seeded) on
  ``scene/scene.ply`` (mapped) and on the true ``<clip>.scene.ply``, faces lying on or under the
  floor (all vertices below ``FLOOR_BAND_M`` above their own world's floor: a floor slab, the items'
  bottoms) left out of both; ``chamfer_m`` = the mean of ``chamfer_acc_m`` (reconstructed -> true
  mean nearest distance) and ``chamfer_comp_m`` (true -> reconstructed);
* **floor** (:func:`floor_errors`): ``camera_height_err_m`` = the pipeline's ``camera_height``
  (the camera above its floor) minus the true one; ``floor_height_err_m`` = the height of the
  reconstructed floor plane (its z = 0, mapped) above the true floor at the person's mean
  position (the true pelvis, mean over the frames); ``floor_tilt_deg``;
* ``body_inside_frac`` (:func:`body_inside_fraction`): the fraction of frames in which the TRUE
  body (the true motion posed on our body surface, mapped into the reconstructed world by
  inv(A)) has a vertex with SDF < ``BODY_INSIDE_SDF_M`` = -0.02 m in ``scene/sdf.npz``
  (:func:`scenemi.core.scene.load_scene`); the true layouts keep every body vertex 0.10 m from
  every item, so any such frame is a reconstruction error;
* **checks** against the issue's targets (``TARGETS``): every true object found, centre error
  (3D) <= 0.25 m, symmetric-aware yaw error <= 20 deg for objects of a catalogue category (a true
  ``box`` has no catalogue mesh and is left out of this check), |floor height error| and |camera
  height error| <= 0.03 m. ``pass`` is all of them.

Prints a Markdown table (one row per clip, then one per matched object); ``--out`` writes the
rows as JSON; ``--strict`` exits 1 when a clip fails a check or has no results.

**Furniture it has never seen.** The rendered rooms are furnished from the shipped catalogue
itself, so retrieval there can find each item's exact mesh: an in-distribution test that
flatters it (a real room's sofa is in no catalogue). ``--write-holdout-catalogue NPZ`` writes
the shipped catalogue without the clips' own items (:func:`holdout_catalogue`); the workflow run
with ``--config furniture=NPZ`` and then benchmarked gives the held-out figures (docs/scene.md).
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scenemi.errors import InputError  # noqa: E402

TRUTH = REPO / "samples" / "ground_truth"
MATCH_GATE_M = 1.0            # a match's centres at most this far apart (horizontally)
CHAMFER_POINTS = 20000        # points sampled on each scene mesh
CHAMFER_SEED = 0
FLOOR_BAND_M = 0.01           # faces with every vertex below this height are floor, left out
BODY_INSIDE_SDF_M = -0.02     # a body vertex deeper than 2 cm in the scene is inside it
NOT_OBJECTS = ("floor", "wall", "person")
CATALOGUE_KINDS = ("chair", "armchair", "sofa", "stool", "bench", "table", "desk", "bed", "storage", "toilet")
TARGETS = {"recall": 1.0, "centre_err_m": 0.25, "yaw_err_deg": 20.0, "floor_err_m": 0.03}
CONSTANTS = {"match_gate_m": MATCH_GATE_M, "chamfer_points": CHAMFER_POINTS, "chamfer_seed": CHAMFER_SEED,
             "floor_band_m": FLOOR_BAND_M, "body_inside_sdf_m": BODY_INSIDE_SDF_M, "targets": TARGETS,
             "match_on": "horizontal bounding-box centre distance, Hungarian"}


# ------------------------------------------------------------------------------ geometry
def cam_stack(cam2world) -> np.ndarray:
    """(T, 4, 4) from one 4x4 or a list of them."""
    m = np.asarray(cam2world, dtype=np.float64)
    return m[None] if m.shape == (4, 4) else m


def alignment(true_cam2world, pred_cam2world) -> np.ndarray:
    """The 4x4 map from the reconstructed world to the true world through the shared camera:
    ``true_cam2world @ inv(pred_cam2world)``; with per-frame cameras, frame 0's."""
    t, p = cam_stack(true_cam2world)[0], cam_stack(pred_cam2world)[0]
    return t @ np.linalg.inv(p)


def apply(T: np.ndarray, points) -> np.ndarray:
    P = np.asarray(points, np.float64)
    return P @ T[:3, :3].T + T[:3, 3]


def yaw_of(R) -> float:
    """Yaw (deg) of a rotation about z: the angle of its x axis projected on the floor."""
    R = np.asarray(R, np.float64)
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def wrap(angle_deg: float, period: float = 360.0) -> float:
    """``angle_deg`` into [-period / 2, period / 2)."""
    return (float(angle_deg) + period / 2.0) % period - period / 2.0


def yaw_error(pred_deg: float, true_deg: float, symmetry_deg: float = 360.0) -> tuple[float, float]:
    """(raw, symmetric-aware) absolute yaw errors in degrees: the smallest turn from one yaw to
    the other, and the same modulo the item's symmetry (360 = none, 180, 90)."""
    d = float(pred_deg) - float(true_deg)
    sym = float(symmetry_deg or 360.0)
    return abs(wrap(d)), abs(wrap(d, sym))


def map_object(obj: dict, A: np.ndarray) -> dict:
    """A reconstructed object record in the true world: ``centre``, ``yaw_deg`` (from the mapped
    pose, else ``yaw_deg`` + the map's turn), ``size``, ``top_z``, ``label``, ``pose``."""
    size = np.asarray(obj.get("size", [0.0, 0.0, 0.0]), np.float64)
    pose = obj.get("pose")
    if pose is not None:
        P = A @ np.asarray(pose, np.float64)
        yaw = yaw_of(P[:3, :3])
    else:
        P = None
        yaw = float(obj.get("yaw_deg", 0.0)) + yaw_of(A[:3, :3])
    if obj.get("centre") is not None:
        c = apply(A, np.asarray(obj["centre"], np.float64)[None])[0]
    elif P is not None:
        c = P[:3, :3] @ np.array([0.0, 0.0, size[2] / 2.0]) + P[:3, 3]
    else:
        raise InputError(None, f"object {obj.get('id')!r} has neither a centre nor a pose")
    return {"id": obj.get("id"), "label": obj.get("label"), "centre": c, "yaw_deg": wrap(yaw), "size": size,
            "top_z": float(c[2] + size[2] / 2.0), "pose": P}


def true_object(obj: dict) -> dict:
    size = np.asarray(obj["size"], np.float64)
    c = np.asarray(obj["centre"], np.float64)
    yaw = yaw_of(np.asarray(obj["pose"], np.float64)[:3, :3]) if obj.get("pose") is not None else obj["yaw_deg"]
    return {"id": obj["id"], "label": obj["label"], "centre": c, "yaw_deg": wrap(yaw), "size": size,
            "top_z": float(obj.get("top_z", c[2] + size[2] / 2.0)),
            "symmetry_deg": float(obj.get("symmetry_deg") or 360.0)}


# ------------------------------------------------------------------------------ metrics
def match_objects(true_centres, pred_centres, gate_m: float = MATCH_GATE_M) -> list[tuple[int, int, float]]:
    """Hungarian matching on the horizontal centre distance: ``[(i_true, j_pred, distance)]``,
    sorted by i_true, pairs further apart than ``gate_m`` dropped (a gated pair never displaces an
    allowed one: such pairs cost more than every allowed assignment together)."""
    from scipy.optimize import linear_sum_assignment

    a = np.asarray(true_centres, np.float64).reshape(-1, 3)[:, :2]
    b = np.asarray(pred_centres, np.float64).reshape(-1, 3)[:, :2]
    if len(a) == 0 or len(b) == 0:
        return []
    D = np.linalg.norm(a[:, None] - b[None], axis=-1)
    big = 1e3 * (1.0 + gate_m) * (len(a) + len(b))
    cost = np.where(D <= gate_m, D, big)
    rows, cols = linear_sum_assignment(cost)
    return sorted((int(i), int(j), float(D[i, j])) for i, j in zip(rows, cols) if D[i, j] <= gate_m)


def object_errors(t: dict, p: dict) -> dict:
    """Errors of one matched pair (both in the true world; :func:`true_object`, :func:`map_object`)."""
    d = p["centre"] - t["centre"]
    raw, sym = yaw_error(p["yaw_deg"], t["yaw_deg"], t.get("symmetry_deg", 360.0))
    return {"true_id": t["id"], "pred_id": p["id"], "true_label": t["label"], "pred_label": p["label"],
            "label_ok": p["label"] == t["label"],
            "centre_err_h_m": float(np.linalg.norm(d[:2])), "centre_err_m": float(np.linalg.norm(d)),
            "yaw_err_raw_deg": raw, "yaw_err_deg": sym, "symmetry_deg": t.get("symmetry_deg", 360.0),
            "top_err_m": float(p["top_z"] - t["top_z"]),
            "size_true": [round(float(x), 4) for x in t["size"]], "size_pred": [round(float(x), 4) for x in p["size"]]}


def sample_surface(vertices, faces, n: int = CHAMFER_POINTS, seed: int = CHAMFER_SEED,
                   floor_z: float | None = FLOOR_BAND_M, heights=None) -> np.ndarray:
    """``n`` points on the triangles, by area, seeded; faces whose every vertex lies below
    ``floor_z`` (measured on ``heights`` (V,), default the vertices' z) left out."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    if floor_z is not None and len(F):
        h = V[:, 2] if heights is None else np.asarray(heights, np.float64)
        F = F[~(h[F] < floor_z).all(axis=1)]
    if len(F) == 0:
        return np.zeros((0, 3))
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    k = rng.choice(len(F), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[k]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def chamfer(pred_points, true_points) -> dict:
    """Mean nearest-neighbour distances (m): ``chamfer_acc_m`` reconstructed -> true,
    ``chamfer_comp_m`` true -> reconstructed, ``chamfer_m`` their mean (None when a side is empty)."""
    from scipy.spatial import cKDTree

    a, b = np.asarray(pred_points, np.float64), np.asarray(true_points, np.float64)
    if len(a) == 0 or len(b) == 0:
        return {"chamfer_m": None, "chamfer_acc_m": None, "chamfer_comp_m": None}
    acc = float(cKDTree(b).query(a)[0].mean())
    comp = float(cKDTree(a).query(b)[0].mean())
    return {"chamfer_m": 0.5 * (acc + comp), "chamfer_acc_m": acc, "chamfer_comp_m": comp}


def floor_errors(A: np.ndarray, pred_camera_height: float | None, true_camera_height: float,
                 person_xy) -> dict:
    """The reconstructed floor (z = 0 of its world, mapped by ``A``) against the true z = 0:
    ``floor_height_err_m`` its height at ``person_xy`` (signed, + = too high), ``floor_tilt_deg``,
    and ``camera_height_err_m`` = pred - true camera height above the floor (None without one)."""
    n = A[:3, :3] @ np.array([0.0, 0.0, 1.0])
    p0 = A[:3, 3]
    x, y = float(person_xy[0]), float(person_xy[1])
    z = p0[2] - (n[0] * (x - p0[0]) + n[1] * (y - p0[1])) / n[2]
    tilt = math.degrees(math.acos(float(np.clip(n[2], -1.0, 1.0))))
    cam = None if pred_camera_height is None else float(pred_camera_height) - float(true_camera_height)
    return {"floor_height_err_m": round(float(z), 9) + 0.0, "floor_tilt_deg": tilt,
            "camera_height_err_m": None if cam is None else round(cam, 9) + 0.0}


def body_inside_fraction(verts, scene, A: np.ndarray | None = None, threshold: float = BODY_INSIDE_SDF_M) -> float:
    """Fraction of frames of ``verts`` (T, V, 3; true world) with a vertex whose SDF in ``scene``
    (a :class:`scenemi.core.scene.Scene` in the reconstructed world) is below ``threshold``;
    ``A`` (reconstructed -> true world) maps the body into the scene's world by its inverse."""
    V = np.asarray(verts, np.float64)
    T, n = V.shape[:2]
    P = V.reshape(-1, 3)
    if A is not None:
        P = apply(np.linalg.inv(A), P)
    d = np.asarray(scene.sdf(P)).reshape(T, n)
    return float((d.min(axis=1) < threshold).mean()) if T else 0.0


def evaluate_scene(truth: dict, pred_objects: list, A: np.ndarray | None = None, *, true_points=None,
                   pred_points=None, pred_camera_height=None, true_camera_height=None, person_xy=None,
                   gate_m: float = MATCH_GATE_M) -> dict:
    """The metrics of one clip from in-memory records (no files): ``truth`` a scene.json dict,
    ``pred_objects`` objects.json's list (reconstructed world), ``A`` reconstructed -> true world
    (default identity). ``true_points`` / ``pred_points``: surface samples for the Chamfer
    (``pred_points`` already in the true world); the floor needs ``true_camera_height`` and
    ``person_xy``. Returns the clip's row with ``objects`` (per match), ``unmatched_true``,
    ``unmatched_pred`` and ``checks``."""
    A = np.eye(4) if A is None else np.asarray(A, np.float64)
    T = [true_object(o) for o in truth["objects"]]
    P = [map_object(o, A) for o in pred_objects if str(o.get("label", "")).lower() not in NOT_OBJECTS]
    pairs = match_objects([t["centre"] for t in T], [p["centre"] for p in P], gate_m)
    per = [{**object_errors(T[i], P[j]), "match_dist_m": d} for i, j, d in pairs]
    row = {"n_true": len(T), "n_pred": len(P), "n_matched": len(pairs),
           "recall": len(pairs) / len(T) if T else None, "precision": len(pairs) / len(P) if P else None,
           "unmatched_true": [T[i]["id"] for i in range(len(T)) if i not in {a for a, _, _ in pairs}],
           "unmatched_pred": [P[j]["id"] for j in range(len(P)) if j not in {b for _, b, _ in pairs}],
           "objects": per}

    def agg(key, fn, rows=per):
        vals = [r[key] for r in rows]
        return float(fn(vals)) if vals else None

    row.update({"centre_err_mean_m": agg("centre_err_m", np.mean), "centre_err_max_m": agg("centre_err_m", np.max),
                "centre_err_h_mean_m": agg("centre_err_h_m", np.mean),
                "yaw_err_raw_mean_deg": agg("yaw_err_raw_deg", np.mean),
                "yaw_err_mean_deg": agg("yaw_err_deg", np.mean),
                "yaw_err_max_deg": agg("yaw_err_deg", np.max),
                "top_err_mean_abs_m": agg("top_err_m", lambda v: np.mean(np.abs(v))),
                "label_acc": agg("label_ok", np.mean)})
    if true_points is not None and pred_points is not None:
        row.update(chamfer(pred_points, true_points))
    if true_camera_height is not None and person_xy is not None:
        row.update(floor_errors(A, pred_camera_height, true_camera_height, person_xy))
    cat = [r for r in per if r["true_label"] in CATALOGUE_KINDS]
    checks = {"all_found": row["recall"] is not None and row["recall"] >= TARGETS["recall"],
              "centre": all(r["centre_err_m"] <= TARGETS["centre_err_m"] for r in per),
              "yaw": all(r["yaw_err_deg"] <= TARGETS["yaw_err_deg"] for r in cat)}
    if "floor_height_err_m" in row:
        errs = [abs(row["floor_height_err_m"])]
        if row["camera_height_err_m"] is not None:
            errs.append(abs(row["camera_height_err_m"]))
        checks["floor"] = max(errs) <= TARGETS["floor_err_m"]
    row["checks"] = checks
    row["pass"] = all(checks.values())
    return row


# ------------------------------------------------------------------------------ files
def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(path, f"not a readable JSON file ({e})") from None


def read_mesh(path: Path):
    """(vertices, faces) of a mesh file (parts merged)."""
    import trimesh

    try:
        m = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types
        raise InputError(path, f"cannot read mesh: {type(e).__name__}: {e}") from None
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def true_body(truth_dir: Path, clip: str, body=None):
    """The true motion's posed body vertices (T, V, 3) and its pelvis path (T, 3), true world."""
    from scenemi.core.body import BodyModel
    from scenemi.core.motion import load_motion

    m = load_motion(truth_dir / f"{clip}.motion.npz")
    body = BodyModel.load() if body is None else body
    verts = np.asarray(body.pose(m.local_rotmats, m.transl, m.skeleton), np.float64)
    return verts, np.asarray(m.joints[:, 0], np.float64)


def evaluate_clip(clip: str, results: Path, truth_dir: Path = TRUTH, *, body_check: bool = True, body=None) -> dict:
    """One clip's row from the files (see the module docstring); a missing or broken result gives
    ``status`` "missing" / "failed" and ``error``."""
    from pipeline.paths import Layout

    results, truth_dir = Path(results), Path(truth_dir)
    lay = Layout(results)
    row = {"clip": clip}
    try:
        truth = read_json(truth_dir / f"{clip}.scene.json")
        tcam = read_json(truth_dir / f"{clip}.camera.json")
        objects_json = lay.scene_json(clip)
        if not objects_json.is_file():
            return {**row, "status": "missing", "error": f"no {objects_json.relative_to(results)}"}
        pcam_path = lay.camera_json(clip)
        pcam = read_json(pcam_path)
        A = alignment(tcam["cam2world"], pcam["cam2world"])
        pred = read_json(objects_json)
        pred_objects = pred.get("objects", []) if isinstance(pred, dict) else pred
        tv, tf = read_mesh(truth_dir / truth.get("mesh", f"{clip}.scene.ply"))
        true_pts = sample_surface(tv, tf)
        pred_pts = None
        if lay.scene_ply(clip).is_file():
            pv, pf = read_mesh(lay.scene_ply(clip))
            pred_pts = apply(A, sample_surface(pv, pf, heights=pv[:, 2]))   # floor band in its own world
        verts, pelvis = (None, None)
        if (truth_dir / f"{clip}.motion.npz").is_file():
            verts, pelvis = true_body(truth_dir, clip, body)
        person_xy = pelvis[:, :2].mean(axis=0) if pelvis is not None else np.zeros(2)
        out = evaluate_scene(truth, pred_objects, A, true_points=true_pts, pred_points=pred_pts,
                             pred_camera_height=pcam.get("camera_height"),
                             true_camera_height=float(tcam.get("camera_height", cam_stack(tcam["cam2world"])[0, 2, 3])),
                             person_xy=person_xy)
        out["body_inside_frac"] = None
        if body_check and verts is not None and lay.scene_sdf(clip).is_file():
            from scenemi.core.scene import load_scene

            out["body_inside_frac"] = body_inside_fraction(verts, load_scene(lay.scene_sdf(clip)), A)
        out["alignment_yaw_deg"] = yaw_of(A[:3, :3])
        out["alignment_shift_m"] = [round(float(x), 4) for x in A[:3, 3]]
        return {**row, "status": "ok", **out}
    except InputError as e:
        return {**row, "status": "failed", "error": str(e)}


# ------------------------------------------------------------------------------ report
CLIP_COLUMNS = (
    ("n_matched", "found", None), ("n_true", "true", None), ("n_pred", "pred", None),
    ("recall", "recall", "{:.2f}"), ("precision", "precision", "{:.2f}"),
    ("centre_err_mean_m", "centre err m", "{:.3f}"), ("centre_err_max_m", "max", "{:.3f}"),
    ("yaw_err_raw_mean_deg", "yaw raw deg", "{:.1f}"), ("yaw_err_mean_deg", "yaw sym deg", "{:.1f}"),
    ("top_err_mean_abs_m", "top err m", "{:.3f}"), ("chamfer_m", "Chamfer m", "{:.3f}"),
    ("floor_height_err_m", "floor err m", "{:+.3f}"), ("camera_height_err_m", "cam height err m", "{:+.3f}"),
    ("body_inside_frac", "body inside", "{:.2f}"), ("pass", "pass", None),
)
OBJECT_COLUMNS = (
    ("true_id", "true", None), ("true_label", "label", None), ("pred_label", "pred label", None),
    ("centre_err_h_m", "centre h m", "{:.3f}"), ("centre_err_m", "centre 3D m", "{:.3f}"),
    ("yaw_err_raw_deg", "yaw raw", "{:.1f}"), ("yaw_err_deg", "yaw sym", "{:.1f}"),
    ("symmetry_deg", "sym", "{:.0f}"), ("top_err_m", "top err m", "{:+.3f}"),
)


def _cell(v, fmt) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    return fmt.format(v) if fmt else str(v)


def markdown_table(rows: list[dict]) -> str:
    """Clips, then their matched objects."""
    head = ["clip"] + [h for _, h, _ in CLIP_COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r.get("status") != "ok":
            lines.append(f"| {r['clip']} | {r.get('status')}: {r.get('error', '')} |" + " |" * (len(head) - 2))
            continue
        lines.append("| " + " | ".join([r["clip"]] + [_cell(r.get(k), f) for k, _, f in CLIP_COLUMNS]) + " |")
    ok = [r for r in rows if r.get("status") == "ok"]
    if any(r["objects"] for r in ok):
        head = ["clip"] + [h for _, h, _ in OBJECT_COLUMNS]
        lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in ok:
            for o in r["objects"]:
                lines.append("| " + " | ".join([r["clip"]] + [_cell(o.get(k), f) for k, _, f in OBJECT_COLUMNS]) + " |")
            for i in r["unmatched_true"]:
                lines.append(f"| {r['clip']} | {i} | (not found) |" + " |" * (len(head) - 3))
    fails = [f"{r['clip']}: {', '.join(k for k, v in r['checks'].items() if not v)}" for r in ok if not r["pass"]]
    lines += ["", "Targets: every object found, centre error <= %.2f m, yaw error <= %.0f deg (catalogue "
              "categories, symmetric-aware), floor and camera height error <= %.2f m." %
              (TARGETS["centre_err_m"], TARGETS["yaw_err_deg"], TARGETS["floor_err_m"])]
    if fails:
        lines.append("Failed: " + "; ".join(fails) + ".")
    return "\n".join(lines)


def select_clips(tokens, truth_dir: Path) -> list[str]:
    names = sorted(p.name[:-len(".scene.json")] for p in Path(truth_dir).glob("*.scene.json"))
    if not tokens:
        return names
    out = []
    for tok in tokens:
        hits = [n for n in names if fnmatch.fnmatch(n, tok)]
        if not hits:
            raise SystemExit(f"scene.py: error: no clip with a true scene matches {tok!r} "
                             f"(clips: {', '.join(names) or 'none'})")
        out += [h for h in hits if h not in out]
    return out


def holdout_catalogue(out: Path, clips, truth: Path = TRUTH, source: Path | None = None) -> list[str]:
    """Write the catalogue ``source`` (default: the shipped one) without the items the ``clips``'
    truths place (their ``catalogue_id``) to ``out`` (a cache ``.npz`` the objects stage's
    ``furniture`` key reads); returns the ids left out."""
    from scenemi.data.rooms import FurnitureLibrary

    held = sorted({str(o["catalogue_id"]) for c in clips
                   for o in json.loads((truth / f"{c}.scene.json").read_text())["objects"]
                   if o.get("catalogue_id") is not None})
    lib = FurnitureLibrary.open(source)
    kept = [it for it in lib if it.id not in held]
    FurnitureLibrary(kept, lib.skipped, {**lib.info, "held_out": held}).save(out)
    return held


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, help="the workflow's results folder")
    ap.add_argument("--clips", nargs="+", help="clip names or globs (default: every <truth>/*.scene.json)")
    ap.add_argument("--truth", type=Path, default=TRUTH, help="ground-truth folder (default: samples/ground_truth)")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    ap.add_argument("--no-body", action="store_true", help="skip the body-inside-scene fraction")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a clip is missing or fails a check")
    ap.add_argument("--write-holdout-catalogue", type=Path, metavar="NPZ",
                    help="write the shipped catalogue without the clips' own items here, and stop")
    args = ap.parse_args(argv)
    clips = select_clips(args.clips, args.truth)
    if not clips:
        raise SystemExit(f"scene.py: error: no <clip>.scene.json in {args.truth}")
    if args.write_holdout_catalogue:
        held = holdout_catalogue(args.write_holdout_catalogue, clips, args.truth)
        print(f"wrote {args.write_holdout_catalogue}: the shipped catalogue without items {', '.join(held)} "
              f"(the furniture of {', '.join(clips)})")
        return 0
    if args.results is None:
        ap.error("--results is required (or --write-holdout-catalogue)")
    body = None
    if not args.no_body:
        from scenemi.core.body import BodyModel

        body = BodyModel.load()
    rows = [evaluate_clip(c, args.results, args.truth, body_check=not args.no_body, body=body) for c in clips]
    print(markdown_table(rows))
    if args.out:
        from scenemi.core.io.atomic import write_json

        write_json(args.out, _jsonable({"rows": rows, "constants": CONSTANTS, "results": str(args.results),
                                        "truth": str(args.truth)}))
    bad = [r for r in rows if r.get("status") != "ok" or not r.get("pass")]
    return 1 if args.strict and bad else 0


if __name__ == "__main__":
    sys.exit(main())
