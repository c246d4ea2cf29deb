"""MediaPipe Objectron's 3D box for chairs: 9 box keypoints from a crop, lifted to a box, and the
chair's world yaw as a prior for the catalogue alignment (:mod:`stages.objects.retrieval`).

The model is ``object_detection_3d_chair.tflite`` of the npm package ``@mediapipe/objectron``
(Apache-2.0) converted to ``stages/models/objectron_3d_chair.onnx`` by
``scripts/build_detectors.py`` (float16 weights, float32 I/O; its MANIFEST.json entry gives the
tensors and the options below). Everything here follows MediaPipe's own graph for that model,
``mediapipe/modules/objectron/box_landmark_cpu.pbtxt`` (the "BoxLandmarkSubgraph" that
``objectron_cpu.pbtxt`` runs for each detected box), calculator by calculator:

1. **Crop** (``RectTransformationCalculator`` with ``scale_x = scale_y = 1.5, square_long``, then
   ``ImageToTensorCalculator`` with a 224x224 output, ``keep_aspect_ratio``, range [0, 1],
   ``BORDER_REPLICATE``): the 2D box (on the first frame the detector's box, as
   ``DetectionsToRectsCalculator`` makes it: same centre and size, no rotation) is made square
   on its long side, grown 1.5 times, and resampled (bilinear, the uint8 image) to 224x224,
   RGB / 255. Since the crop is square there is no letterbox. :func:`crop_rect`,
   :func:`crop_matrix`. Coordinates: MediaPipe's normalised coordinates times the image size
   are used by its OpenCV resampler as OpenCV (pixel-centre) coordinates, which are the
   project's (K's principal point 319.5 for 640 px); a detector box (pixel edges) is shifted by
   half a pixel into them. The keypoints agree with MediaPipe's to 0.06 px on the sample chair.
2. **Run**: input ``input_1`` [1, 224, 224, 3]; outputs ``Identity_1`` [1, 18] (x, y of 9
   keypoints in input pixels, 0..224) and ``Identity`` [1, 1] (box presence, a sigmoid; the
   graph's ``ThresholdingCalculator`` keeps a box at >= 0.99). This model regresses the
   keypoints directly: it has none of the heatmap + offset maps of the first Objectron models
   (``decoder.cc``'s ``DecodeBoundingBoxKeypoints``), so there are no peaks to decode.
3. **Decode** (``TensorsToLandmarksCalculator`` with ``num_landmarks: 9``, 224x224;
   ``LandmarkLetterboxRemovalCalculator``: nothing to remove; ``LandmarkProjectionCalculator``):
   keypoint / 224 is a position p across the crop (0..1), mapped back through the crop's
   rectangle: centre + side * Rot(rotation) (p - 0.5). :func:`decode_landmarks`.
4. **Lift** (``Lift2DFrameAnnotationTo3DCalculator`` -> ``Decoder::Lift2DTo3D`` ->
   ``SolveEpnp`` in ``epnp.cc``, then ``Box::Fit`` in ``box.cc``): EPnP with 4 control points,
   the box centre c0 and the centres of its +x, +y and +z faces, each of the 8 corners being
   ``c0 +- (c1 - c0) +- (c2 - c0) +- (c3 - c0)`` (:data:`EPNP_ALPHA`); the 16 projection
   equations in the 12 control-point coordinates are solved as the null vector (the smallest
   singular vector), its sign chosen so the box is in front of the camera. MediaPipe writes the
   equations in its NDC camera (normalised focal 1, principal point 0); here they are written
   with the real intrinsics K (OpenCV camera: x right, y down, z forward), which is the same
   system when K is MediaPipe's NDC camera (:func:`ndc_intrinsics`; ``build_detectors.py``
   checks our vertices against MediaPipe's on that camera). ``Box::Fit`` then measures the size
   as the mean length of the 4 edges along each axis and fits an affine transform; we take its
   nearest rotation (MediaPipe keeps the affine matrix) and refine rotation, centre and size on
   the reprojection error of the 9 keypoints. :func:`epnp_vertices`, :func:`lift_box`.

**Vertex order and axes** (``box.cc`` ``Box::Update``; the drawing in ``objectron_cpu.pbtxt``):
keypoint 0 is the centre, keypoints 1..8 the corners with (x, y, z) signs ``1 (-,-,-)``,
``2 (-,-,+)``, ``3 (-,+,-)``, ``4 (-,+,+)``, ``5 (+,-,-)``, ``6 (+,-,+)``, ``7 (+,+,-)``,
``8 (+,+,+)`` (:data:`BOX_SIGNS`), in the box's own frame: x to its right, **y up**, **z out of
its front** (face ``2 4 8 6`` is "front", ``3 7 8 4`` "top"). The furniture catalogue's object
frame (:mod:`scenemi.data.rooms.catalogue`) is x = width, **y = front**, **z = up**, so the
catalogue axes in box axes are :data:`BOX_TO_OBJECT` (x flipped so that both frames are
right-handed; a box is symmetric in x).

**Yaw prior** (:func:`fit_upright`, :func:`yaw_prior`): a chair stands upright, so with the
camera's pose known the box has one rotation left, its yaw. For each yaw on a 1-degree grid the
projection equations are *linear* in the box's half-sizes and centre (up to scale), so all 360
yaws are solved at once (a batched SVD); the best (all half-sizes positive, in front of the
camera, least reprojection error) is refined by Levenberg-Marquardt on (yaw, centre, size). The
yaw is that of the catalogue convention: the pose is ``Rz(yaw)`` applied to the object frame,
so the chair's front points along ``(-sin yaw, cos yaw)`` in the world.

**Accuracy** (rendered chairs, the samples' two cameras, the crop from the chair's own box):
the sample chairs 2.7 deg (``scene_room``, the box x 398-461, y 190-263; 0.1-0.2 deg from
the detectors' boxes) and 3.4 deg off (``scene_side``'s armchair, from the SSD's box). Over 8
catalogue chairs x 12 yaws x 2 cameras: median 4 deg; every chair whose front is within 90 deg
of the camera within 30 deg; chairs seen from behind (front more than 120 deg away from the
camera) are mostly taken for chairs facing it (half of those beyond 150 deg come out turned
front to back), with a lower presence score. Hence a *soft* prior weighted by
:attr:`UprightFit.confidence`, not a restriction of the search.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import cv2
import numpy as np

from scenemi.errors import InputError

from .learned import MANIFEST_NAME, MODELS_DIR, REBUILD_HINT, check_model_file, read_manifest

MODEL_FILE = "objectron_3d_chair.onnx"
DETECTOR_NAME = "objectron_3d_chair"

#: The model's tensors and MediaPipe's options (box_landmark_cpu.pbtxt); the manifest entry's
#: ``input`` / ``outputs`` / ``decode`` override them when given.
DEFAULT_ENTRY = {
    "detector": DETECTOR_NAME,
    "input": {"name": "input_1", "shape": [1, 224, 224, 3], "scale": 1.0 / 255.0, "offset": 0.0},
    "outputs": {"landmarks": {"name": "Identity_1", "shape": [1, 18]},
                "presence": {"name": "Identity", "shape": [1, 1]}},
    "decode": {"type": "objectron_box_landmarks", "num_landmarks": 9,
               "crop": {"scale_x": 1.5, "scale_y": 1.5, "square_long": True,
                        "border_mode": "BORDER_REPLICATE", "interpolation": "bilinear"},
               "presence_threshold": 0.99},
}

#: (x, y, z) signs of the 9 keypoints in the box frame (box.cc Box::Update): centre, 8 corners.
BOX_SIGNS = np.array([[0, 0, 0], [-1, -1, -1], [-1, -1, 1], [-1, 1, -1], [-1, 1, 1],
                      [1, -1, -1], [1, -1, 1], [1, 1, -1], [1, 1, 1]], float)
#: epnp.cc's epnp_alpha: corner i (1..8) = sum_j alpha_ij * c_j for the control points
#: c0 = centre, c1 / c2 / c3 = centres of the +x / +y / +z faces, i.e. c0 + signs * (c_j - c0).
EPNP_ALPHA = np.concatenate([1.0 - BOX_SIGNS[1:].sum(1, keepdims=True), BOX_SIGNS[1:]], 1)
#: The 4 edges along each box axis (box.cc ``edges_``, 1-based corner indices as here).
BOX_EDGES = np.array([[[1, 5], [2, 6], [3, 7], [4, 8]],      # x
                      [[1, 3], [5, 7], [2, 4], [6, 8]],      # y
                      [[1, 2], [3, 4], [5, 6], [7, 8]]])     # z
TOP = np.array([3, 4, 7, 8])        # corners with y = + (the top face)
BOTTOM = np.array([1, 2, 5, 6])
#: catalogue object frame <- box frame: v_object = BOX_TO_OBJECT @ v_box (x -> -x, y (up) -> z,
#: z (front) -> y); a proper rotation.
BOX_TO_OBJECT = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


# ----------------------------------------------------------------------------------------------
# crop and decode (box_landmark_cpu.pbtxt)
# ----------------------------------------------------------------------------------------------

def square_rect(cx: float, cy: float, w: float, h: float, scale: float = 1.5,
                rotation: float = 0.0) -> tuple[float, float, float, float]:
    """MediaPipe's ``RectTransformationCalculator`` with ``square_long`` and ``scale_x = scale_y
    = scale``: (centre x, centre y, side, rotation) of a w x h rectangle centred on (cx, cy).

    The side is ``scale * max(w, h)`` in pixels (MediaPipe's square in normalised coordinates
    times the image size). ``rotation`` (radians): the angle of the crop's up direction,
    clockwise on the image (0: upright; MediaPipe's ``NormalizedRect.rotation``)."""
    if not (w > 0 and h > 0):
        raise ValueError(f"empty rectangle {w} x {h}")
    return (float(cx), float(cy), float(scale * max(w, h)), float(rotation))


def crop_rect(box_xyxy, scale: float = 1.5) -> tuple[float, float, float, float]:
    """The first crop of a detected box, as ``DetectionsToRectsCalculator`` (same centre and
    size, no rotation) then :func:`square_rect` make it.

    ``box_xyxy``: (x0, y0, x1, y1) in continuous pixel coordinates (pixel edges, the image is
    0..width: the detectors' convention); the rectangle returned has its centre in pixel-centre
    coordinates (the project's and K's convention: pixel (0, 0)'s centre is (0, 0)), which is
    what MediaPipe's normalised coordinates times the image size are once they reach OpenCV."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    return square_rect(0.5 * (x0 + x1) - 0.5, 0.5 * (y0 + y1) - 0.5, x1 - x0, y1 - y0, scale)


def _rot2(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def crop_matrix(rect, size: int = 224) -> np.ndarray:
    """2x3 affine from the crop's pixel coordinates (column, row) to the image's.

    As MediaPipe's OpenCV ``ImageToTensorCalculator`` (a perspective transform taking the
    rectangle's corners, ``cv::boxPoints`` of its ``RotatedRect``, to the tensor's corners 0 and
    ``size``): tensor point q lies at ``centre + Rot(rotation) @ (side * q / size - side / 2)``."""
    cx, cy, side, rot = rect
    A = (side / size) * _rot2(rot)
    b = np.array([cx, cy]) - _rot2(rot) @ np.array([side / 2, side / 2])
    return np.concatenate([A, b[:, None]], 1)


def crop_image(image_rgb: np.ndarray, rect, size: int = 224) -> np.ndarray:
    """The (size, size, 3) crop of ``rect``: bilinear, edges replicated, in the image's own type
    (MediaPipe resamples the uint8 image, then scales it to float)."""
    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an RGB image (H, W, 3), got shape {img.shape}")
    if img.dtype != np.uint8:
        img = img.astype(np.float32, copy=False)
    return cv2.warpAffine(img, crop_matrix(rect, size), (size, size),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def decode_landmarks(raw: np.ndarray, rect, size: int = 224) -> np.ndarray:
    """The model's 18 values (x, y of 9 keypoints in tensor pixels) -> (9, 2) image pixel
    coordinates: ``TensorsToLandmarksCalculator`` (/ 224), ``LandmarkLetterboxRemovalCalculator``
    (no letterbox: the crop is square) and ``LandmarkProjectionCalculator`` (centre + side *
    Rot(rotation) @ (p - 0.5))."""
    p = np.asarray(raw, float).reshape(-1, 2)[:9] / size
    cx, cy, side, rot = rect
    return np.array([cx, cy]) + side * (p - 0.5) @ _rot2(rot).T


def keypoints_rect(keypoints_px: np.ndarray, scale: float = 1.5) -> tuple[float, float, float, float]:
    """The crop for the next pass around 9 keypoints, as MediaPipe tracks a box from one frame
    to the next (``FrameAnnotationToRectCalculator``, then the 1.5 square crop): the keypoints'
    bounding box, turned so that the box's vertical edges stand upright in the crop (MediaPipe
    takes that angle from the lifted box's y axis; here from the image directly: the mean of
    the 4 vertical edges)."""
    kp = np.asarray(keypoints_px, float)
    lo, hi = kp.min(0), kp.max(0)
    up = kp[TOP].mean(0) - kp[BOTTOM].mean(0)                      # image direction of the box's +y
    rot = math.atan2(up[0], -up[1]) if np.linalg.norm(up) > 1e-6 else 0.0
    return square_rect(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), max(hi[0] - lo[0], 1e-3),
                       max(hi[1] - lo[1], 1e-3), scale, rot)


class ChairBox3D:
    """Objectron's chair model (ONNX, onnxruntime on the CPU): a 2D box -> 9 box keypoints.

    ``model_path``: the ONNX file (default: ``stages/models/objectron_3d_chair.onnx``, its entry
    read from ``MANIFEST.json`` there and its size and sha256 checked when ``verify``).
    ``entry``: a manifest entry (input/output tensor names, crop options; missing keys default
    to :data:`DEFAULT_ENTRY`, so a test can run a tiny model with the same signature).
    ``threads``: onnxruntime's intra-op threads (1: the stage runs beside others).
    """

    def __init__(self, model_path: str | os.PathLike | None = None, entry: Mapping | None = None, *,
                 threads: int = 1, verify: bool = True):
        import onnxruntime as ort   # here, so importing this module stays cheap

        if model_path is None:
            model_path = MODELS_DIR / MODEL_FILE
            if entry is None:
                entry = _manifest_entry(MODELS_DIR, MODEL_FILE)
        self.path = Path(model_path)
        e = {**DEFAULT_ENTRY, **dict(entry or {})}
        self.entry = e
        check_model_file(self.path, e, "the Objectron chair model", verify)
        try:
            self.input_name = str(e["input"]["name"])
            self.size = int(e["input"]["shape"][1])
            self.input_scale = float(e["input"].get("scale", 1.0 / 255.0))
            self.input_offset = float(e["input"].get("offset", 0.0))
            self.landmarks_name = str(e["outputs"]["landmarks"]["name"])
            self.presence_name = str(e["outputs"]["presence"]["name"])
            crop = {**DEFAULT_ENTRY["decode"]["crop"], **dict(e.get("decode", {}).get("crop", {}))}
            self.crop_scale = float(crop["scale_x"])
            self.presence_threshold = float(e.get("decode", {}).get("presence_threshold", 0.99))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(self.path, f"the manifest entry of the Objectron chair model is incomplete: "
                             f"{exc!r}") from exc
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        except Exception as exc:   # onnxruntime's own exception types for a bad file
            raise InputError(self.path, f"the Objectron chair model cannot be loaded: "
                             f"{str(exc).strip()[:300]}; {REBUILD_HINT}") from exc
        names = {o.name for o in self.session.get_outputs()} | {i.name for i in self.session.get_inputs()}
        missing = [n for n in (self.input_name, self.landmarks_name, self.presence_name) if n not in names]
        if missing:
            raise InputError(self.path, f"the Objectron chair model lacks the tensors {missing}; {REBUILD_HINT}")

    def __repr__(self) -> str:
        return f"ChairBox3D({self.path.name}, input {self.size}x{self.size})"

    def preprocess(self, image_rgb: np.ndarray, rect) -> np.ndarray:
        """The model input (1, 224, 224, 3) float32 of one crop (RGB * scale + offset: [0, 1])."""
        x = crop_image(image_rgb, rect, self.size).astype(np.float32)
        x = x * np.float32(self.input_scale) + np.float32(self.input_offset)
        return np.ascontiguousarray(x[None], np.float32)

    def run_raw(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """(18 raw keypoint values, presence score) of one preprocessed crop."""
        lm, pr = self.session.run([self.landmarks_name, self.presence_name], {self.input_name: x})
        return np.asarray(lm, np.float32).reshape(-1), float(np.asarray(pr).reshape(-1)[0])

    def box_keypoints(self, image_rgb: np.ndarray, box_xyxy, passes: int = 1) -> tuple[np.ndarray, float]:
        """The 9 box keypoints ((9, 2) pixel coordinates, pixel centres at integers: the box centre
        then corners 1..8) of the object in
        ``box_xyxy`` (x0, y0, x1, y1, pixel edges) and the model's presence score in [0, 1].

        ``passes`` = 1 is MediaPipe's first frame (the crop around the detector's box); each
        further pass crops again around the keypoints found, as MediaPipe's tracking does on
        the next frame (:func:`keypoints_rect`), which centres the box and turns it upright."""
        rect = crop_rect(box_xyxy, self.crop_scale)
        kp, score = None, 0.0
        for _ in range(max(1, int(passes))):
            raw, score = self.run_raw(self.preprocess(image_rgb, rect))
            kp = decode_landmarks(raw, rect, self.size)
            rect = keypoints_rect(kp, self.crop_scale)
        return kp, score


def _manifest_entry(models_dir: Path, file: str) -> dict:
    assets = read_manifest(models_dir)["assets"]
    if not isinstance(assets.get(file), dict):
        raise InputError(Path(models_dir) / MANIFEST_NAME, f"no entry for {file} in the detector manifest; {REBUILD_HINT}")
    return dict(assets[file])


# ----------------------------------------------------------------------------------------------
# lifting (epnp.cc, box.cc)
# ----------------------------------------------------------------------------------------------

def ndc_intrinsics(width: int, height: int) -> np.ndarray:
    """K of MediaPipe's camera in ``Lift2DFrameAnnotationTo3DCalculator`` (normalised focal 1,
    principal point 0 in NDC: x_ndc = 2 u / W - 1, y_ndc = 1 - 2 v / H, with (u, v) =
    MediaPipe's normalised keypoint times the image size, the pixel coordinates used here)."""
    return np.array([[width / 2, 0.0, width / 2], [0.0, height / 2, height / 2], [0.0, 0.0, 1.0]])


def _normalised(keypoints_px, K) -> np.ndarray:
    kp = np.asarray(keypoints_px, float).reshape(-1, 2)
    if kp.shape[0] != 9 or not np.isfinite(kp).all():
        raise ValueError(f"expected 9 finite keypoints, got {kp.shape}")
    h = np.concatenate([kp, np.ones((9, 1))], 1) @ np.linalg.inv(np.asarray(K, float)).T
    return h[:, :2] / h[:, 2:3]


def epnp_vertices(keypoints_px, K) -> np.ndarray:
    """MediaPipe's EPnP (``SolveEpnp``): the 9 box points (centre, corners 1..8) in the camera
    frame (OpenCV axes), up to scale (the control points' 12-vector has unit norm), from the 8
    corner keypoints (the centre keypoint is not used, as in MediaPipe).

    The box is affine here (its axes need not be orthogonal nor of equal scale): 12 unknowns,
    16 equations ``X - a Z = 0``, ``Y - b Z = 0`` for each corner's normalised image point
    (a, b), solved as the null vector of the system."""
    ab = _normalised(keypoints_px, K)[1:]
    m = np.zeros((8, 2, 4, 3))
    m[:, 0, :, 0] = EPNP_ALPHA
    m[:, 0, :, 2] = -ab[:, 0, None] * EPNP_ALPHA
    m[:, 1, :, 1] = EPNP_ALPHA
    m[:, 1, :, 2] = -ab[:, 1, None] * EPNP_ALPHA
    _, _, vt = np.linalg.svd(m.reshape(16, 12))
    ctrl = vt[-1].reshape(4, 3)
    if ctrl[0, 2] < 0:                      # in front of the camera (MediaPipe: z < 0 in its GL frame)
        ctrl = -ctrl
    return np.concatenate([ctrl[:1], EPNP_ALPHA @ ctrl], 0)


def fit_box(points3d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Box::Fit``: size = the mean length of the 4 edges along each axis, then the affine
    transform of the axis-aligned box of that size onto the 9 points (least squares); returned
    as (its nearest rotation, translation, size). A mirrored fit (the keypoints' handedness
    inverted) gets its x axis flipped, x being the least telling axis of a box."""
    P = np.asarray(points3d, float)
    e = BOX_EDGES
    size = np.linalg.norm(P[e[..., 0]] - P[e[..., 1]], axis=-1).mean(1)          # (3,)
    local = BOX_SIGNS * (size / 2)
    sol, *_ = np.linalg.lstsq(np.concatenate([local, np.ones((9, 1))], 1), P, rcond=None)
    A, t = sol[:3].T, sol[3]
    if np.linalg.det(A) < 0:
        A = A @ np.diag([-1.0, 1.0, 1.0])
    return _nearest_rotation(A), t, size


def _nearest_rotation(A: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(A)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """(k, 3) rotation vectors -> (k, 3, 3) rotations."""
    th = np.linalg.norm(w, axis=1)
    k = w / np.where(th > 1e-12, th, 1.0)[:, None]
    Kx = np.zeros((len(w), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - Kx.transpose(0, 2, 1)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


def _project(X: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera points -> (..., 2) pixels (NaN behind the camera)."""
    z = X[..., 2:3]
    uv = X[..., :2] / np.where(z > 1e-9, z, np.nan)
    return uv * np.array([K[0, 0], K[1, 1]]) + uv[..., ::-1] * np.array([K[0, 1], 0.0]) + K[:2, 2]


def _lm(fun, p0: np.ndarray, iters: int = 40, h: float = 1e-6) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt on ``fun``: (k, n) parameter rows -> (k, m) residuals, evaluated for
    the point and its n forward steps at once (the Jacobian), then three damping levels at once.
    Returns (parameters, residual sum of squares)."""
    p = np.asarray(p0, float)
    n = len(p)
    r = fun(p[None])[0]
    cost = float(r @ r) if np.isfinite(r).all() else np.inf
    lam = 1e-3
    for _ in range(iters):
        R = fun(p + np.vstack([np.zeros(n), np.eye(n) * h]))
        J = (R[1:] - R[0]).T / h
        if not np.isfinite(J).all():
            break
        A, g = J.T @ J, J.T @ R[0]
        D = np.diag(np.diag(A) + 1e-12)
        lams = lam * np.array([1.0, 10.0, 100.0])
        try:
            steps = np.stack([-np.linalg.solve(A + l * D, g) for l in lams])
        except np.linalg.LinAlgError:
            break
        RQ = fun(p + steps)
        costs = np.where(np.isfinite(RQ).all(1), (RQ ** 2).sum(1), np.inf)
        i = int(np.argmin(costs))
        if not costs[i] < cost:
            break
        done = costs[i] > cost * (1 - 1e-10)
        p, cost, lam = p + steps[i], float(costs[i]), lams[i] * 0.1
        if done:
            break
    return p, cost


def lift_box(keypoints_px, K, refine: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 3D box of 9 keypoints, up to scale: (R, t, size).

    ``R`` (3, 3): the box axes (x right, y up, z front; MediaPipe's) as columns, in the camera
    frame (OpenCV: x right, y down, z forward); ``t`` (3,): the box centre in the camera frame,
    scaled to unit distance (multiply ``t`` and ``size`` by the true distance for metres);
    ``size`` (3,): its full extents along its x, y, z axes, same unit. MediaPipe's EPnP and
    ``Box::Fit`` (:func:`epnp_vertices`, :func:`fit_box`), then, with ``refine``, a rigid box
    fitted to all 9 keypoints' reprojection (Levenberg-Marquardt on rotation, centre, size)."""
    K = np.asarray(K, float)
    kp = np.asarray(keypoints_px, float).reshape(9, 2)
    R0, t0, size0 = fit_box(epnp_vertices(kp, K))
    size0 = np.maximum(size0, 1e-6 * np.linalg.norm(t0))
    if refine:
        def resid_box(P):
            # rows (rotation vector applied after R0, centre, log size) -> pixel residuals (k, 18)
            Rk = R0 @ _rodrigues(P[:, :3])
            local = BOX_SIGNS[None] * (np.exp(P[:, None, 6:]) / 2)                  # (k, 9, 3)
            X = np.einsum("kij,knj->kni", Rk, local) + P[:, None, 3:6]
            return (_project(X, K) - kp).reshape(len(P), -1)
        p, _ = _lm(resid_box, np.concatenate([np.zeros(3), t0, np.log(size0)]))
        R0, t0, size0 = R0 @ _rodrigues(p[None, :3])[0], p[3:6], np.exp(p[6:])
    k = 1.0 / max(np.linalg.norm(t0), 1e-12)
    return R0, t0 * k, size0 * k


def box_points(R, t, size) -> np.ndarray:
    """The 9 points (centre, corners 1..8 in MediaPipe's order) of a box (R, t, size)."""
    return (BOX_SIGNS * (np.asarray(size, float) / 2)) @ np.asarray(R, float).T + np.asarray(t, float)


# ----------------------------------------------------------------------------------------------
# the upright box and its yaw
# ----------------------------------------------------------------------------------------------

def _rz(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(np.shape(yaw) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


@dataclass
class UprightFit:
    """The upright box fitted to 9 keypoints with a known camera pose (:func:`fit_upright`)."""

    yaw_deg: float              # world yaw of the object frame (catalogue convention), (-180, 180]
    confidence: float           # in [0, 1] (see fit_upright)
    rms_px: float               # reprojection RMS of the 9 keypoints
    rms_rel: float              # rms_px / the keypoints' extent (the diagonal of their 2D box)
    separation: float           # 1 - rms of the best fit / rms of the best fit 30+ degrees away
    size: np.ndarray            # (3,) width, depth, height (object frame x, y, z), up to scale
    centre_cam: np.ndarray      # (3,) box centre in the camera frame, unit distance
    tilt_deg: float             # free (EPnP) lift: angle of its up axis from the world vertical
    free_yaw_deg: float         # free (EPnP) lift: the yaw of its front, projected on the floor
    score: float = 1.0          # the model's presence score passed in


def _cam_rotation(cam2world) -> np.ndarray:
    M = np.asarray(cam2world, float)
    if M.shape not in ((4, 4), (3, 4), (3, 3)):
        raise ValueError(f"cam2world must be 4x4, 3x4 or 3x3, got {M.shape}")
    return M[:3, :3]


def world_yaw(R_box_cam: np.ndarray, cam2world) -> tuple[float, float]:
    """(yaw in degrees of a box's front on the floor, tilt of its up axis from the vertical in
    degrees) for a box rotation in the camera frame (columns: box x, y up, z front)."""
    Rw = _cam_rotation(cam2world) @ np.asarray(R_box_cam, float)
    front, up = Rw[:, 2], Rw[:, 1]
    yaw = math.degrees(math.atan2(-front[0], front[1]))      # front = (-sin yaw, cos yaw)
    tilt = math.degrees(math.acos(float(np.clip(up[2], -1.0, 1.0))))
    return _wrap_deg(yaw), tilt


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0 if np.ndim(a) else float((a + 180.0) % 360.0 - 180.0)


def presence_weight(score: float, lo: float = 0.9, hi: float = 0.99) -> float:
    """0 at a presence score of ``lo``, 1 at ``hi`` (MediaPipe's own threshold), linear in the
    logit between: MediaPipe drops boxes under 0.99, and on rendered chairs the boxes it drops
    are mostly chairs seen from behind, whose keypoints come out turned front to back."""
    def logit(p):
        p = min(max(float(p), 1e-9), 1.0 - 1e-9)
        return math.log(p / (1.0 - p))
    return float(np.clip((logit(score) - logit(lo)) / (logit(hi) - logit(lo)), 0.0, 1.0))


def fit_upright(keypoints_px, K, cam2world, score: float = 1.0, step_deg: float = 1.0,
                rel_scale: float = 0.08) -> UprightFit:
    """The box standing upright (its y axis along the world's z) that best reprojects onto the
    9 keypoints, over every yaw (see the module doc), with its confidence:

    ``confidence = presence_weight(score) * exp(-(rms_rel / rel_scale)^2) * separation``: the
    model's presence score (:func:`presence_weight`: 0 below 0.9, 1 from MediaPipe's 0.99), how
    well an upright box explains the keypoints (``rms_rel``, the RMS over the keypoints'
    extent: a chair is no box, 3-4% is usual), and how much worse the best fit at least 30
    degrees away is (``separation``: near 0 when two yaws explain the keypoints equally well).
    A heuristic, not a probability: on 192 rendered chairs (8 catalogue chairs, 12 yaws, the two
    sample cameras) those with confidence >= 0.3 were within 30 degrees in 84% of the cases and
    never turned front to back; the model fails mostly on chairs seen from behind, which it
    takes for chairs facing the camera. The camera is OpenCV's (x right, y down, z forward),
    ``cam2world`` maps it to the world (z up)."""
    K = np.asarray(K, float)
    kp = np.asarray(keypoints_px, float).reshape(9, 2)
    ab = _normalised(kp, K)
    Rcw = _cam_rotation(cam2world)
    yaws = np.radians(np.arange(0.0, 360.0, step_deg))
    # box axes in the camera frame for each yaw: camera <- world <- object <- box
    Rb = np.einsum("ji,njk,kl->nil", Rcw, _rz(yaws), BOX_TO_OBJECT)                    # (n, 3, 3)
    h, t, rms = _solve_upright(Rb, ab, kp, K)
    valid = np.isfinite(rms)
    if not valid.any():
        raise ValueError("no upright box in front of the camera explains these keypoints")
    i = int(np.nanargmin(np.where(valid, rms, np.nan)))
    # refine (yaw, centre, log half-sizes) on the reprojection error
    Rcw_T = Rcw.T

    def resid(P):
        R = np.einsum("ij,njk,kl->nil", Rcw_T, _rz(P[:, 0]), BOX_TO_OBJECT)
        X = np.einsum("nij,nkj->nki", R, BOX_SIGNS[None] * np.exp(P[:, None, 4:7])) + P[:, None, 1:4]
        return (_project(X, K) - kp).reshape(len(P), -1)

    p, cost = _lm(resid, np.concatenate([[yaws[i]], t[i], np.log(h[i])]))
    rms_best = math.sqrt(cost / 9.0) if np.isfinite(cost) else float(rms[i])
    if not rms_best <= rms[i]:
        p, rms_best = np.concatenate([[yaws[i]], t[i], np.log(h[i])]), float(rms[i])
    yaw_deg = _wrap_deg(math.degrees(p[0]))
    d = np.abs(_wrap_deg(np.degrees(yaws) - yaw_deg))
    far = valid & (d >= 30.0)
    alt = float(rms[far].min()) if far.any() else np.inf
    separation = float(np.clip(1.0 - rms_best / alt, 0.0, 1.0)) if np.isfinite(alt) else 1.0
    extent = float(np.linalg.norm(kp.max(0) - kp.min(0)))
    rms_rel = rms_best / max(extent, 1e-9)
    conf = float(presence_weight(score) * math.exp(-(rms_rel / rel_scale) ** 2) * separation)
    k = 1.0 / max(np.linalg.norm(p[1:4]), 1e-12)
    size_box = 2 * np.exp(p[4:7]) * k                                  # box x, y (up), z (front)
    try:
        free_yaw, tilt = world_yaw(lift_box(kp, K)[0], cam2world)
    except (ValueError, np.linalg.LinAlgError):
        free_yaw, tilt = float("nan"), float("nan")
    return UprightFit(yaw_deg=float(yaw_deg), confidence=conf, rms_px=float(rms_best), rms_rel=float(rms_rel),
                      separation=separation, size=np.array([size_box[0], size_box[2], size_box[1]]),
                      centre_cam=p[1:4] * k, tilt_deg=float(tilt), free_yaw_deg=float(free_yaw),
                      score=float(score))


def _solve_upright(Rb: np.ndarray, ab: np.ndarray, kp: np.ndarray, K: np.ndarray):
    """For n box rotations (n, 3, 3): the half-sizes h (n, 3) and centres t (n, 3) (unit
    distance) solving the 18 linear projection equations ``r . (R (h * signs) + t) = 0`` (r =
    (1, 0, -a) and (0, 1, -b) for each keypoint's normalised point (a, b)), and each solution's
    reprojection RMS in pixels (inf where a half-size is not positive or a point is behind)."""
    n = len(Rb)
    r = np.zeros((9, 2, 3))
    r[:, 0, 0], r[:, 1, 1] = 1.0, 1.0
    r[:, 0, 2], r[:, 1, 2] = -ab[:, 0], -ab[:, 1]
    coef_h = np.einsum("nji,kcj->nkci", Rb, r) * BOX_SIGNS[None, :, None, :]           # (n, 9, 2, 3)
    A = np.concatenate([coef_h, np.broadcast_to(r, (n, 9, 2, 3))], 3).reshape(n, 18, 6)
    _, _, vt = np.linalg.svd(A)
    v = vt[:, -1]
    v = v * np.where(v[:, 5:6] < 0, -1.0, 1.0)                          # centre in front
    v = v / np.linalg.norm(v[:, 3:6], axis=1, keepdims=True)
    h, t = v[:, :3], v[:, 3:6]
    X = np.einsum("nij,nkj->nki", Rb, BOX_SIGNS[None] * h[:, None]) + t[:, None]       # (n, 9, 3)
    err = _project(X, K) - kp
    rms = np.sqrt(np.mean(np.sum(err ** 2, -1), -1))
    ok = (h > 0).all(1) & (X[..., 2] > 0).all(1) & np.isfinite(rms)
    return h, t, np.where(ok, rms, np.inf)


def yaw_prior(keypoints_px, K, cam2world, score: float = 1.0) -> tuple[float, float]:
    """(world yaw in degrees, confidence in [0, 1]) of a chair's front from its 9 Objectron
    keypoints (pixel centres), the intrinsics K and the camera pose (cam2world, OpenCV camera,
    world z up). The yaw is the catalogue's: the object's pose is ``Rz(yaw)`` applied to its
    frame (front +y), so the chair's front points along (-sin yaw, cos yaw). ``score``: the
    model's presence score (scales the confidence). See :func:`fit_upright`."""
    f = fit_upright(keypoints_px, K, cam2world, score=score)
    return f.yaw_deg, f.confidence
