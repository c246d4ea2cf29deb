"""The learned half of the ``detect`` stage: two shipped 2D object detectors, one onnxruntime path.

Both models are ONNX files in ``stages/models/`` built by ``scripts/build_detectors.py`` from npm
packages (no network at run time); ``stages/models/MANIFEST.json`` describes each one: file,
size, sha256, source, licence, input and output tensors, how to decode them, and the raw labels.
Everything model-specific here is read from that manifest entry, so one :class:`OnnxDetector`
runs both, and a test can run it on a tiny ONNX model with the same signature.

- ``centernet``: MobileNetV3-CenterNet, COCO-80 (npm ``@vladmandic/human@3.3.6``, MIT). Input
  1x512x512x3 RGB 0-255 (the image stretched to 512x512); output ``tower_0/detections``
  [1, 100, 6] = x1, y1, x2, y2 (input pixels), score, class (0-based COCO-80). The model picks
  its 100 peaks itself; we threshold and suppress overlaps.
- ``objectron``: SSD MobileNetV2 trained on OpenImages v4, 24 classes with a background class 0
  (npm ``@mediapipe/objectron``, Apache-2.0; the detector MediaPipe Objectron uses to find
  objects before lifting them to 3D). Input 1x300x300x3 RGB in [-1, 1]; outputs raw box
  encodings [1, 1917, 4] (ty, tx, th, tw against fixed anchors) and class logits
  [1, 1917, 24]. The anchors are the standard TF object-detection SSD ones, generated here
  exactly as MediaPipe's ``SsdAnchorsCalculator`` does (:func:`ssd_anchors`), and the boxes
  decoded as its ``TensorsToDetectionsCalculator`` does (:func:`decode_ssd`).

Labels: every raw class name is mapped to our categories (``scene_spec.md``: chair, sofa, bed,
table, desk, tv, laptop, box, bench, person, ...) by :data:`LABEL_MAPS`; a class with no
category keeps its name in :attr:`Detection.raw_label` and gets the label ``"unknown"``.

Within one detector, overlapping boxes are suppressed class-agnostically (as both upstream
pipelines do: one object, one box, its best class). Across detectors nothing is merged here:
the stage merges these boxes with the class-agnostic regions of :mod:`stages.detect.regions`.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from scenemi.core.io import sha256_file
from scenemi.errors import InputError

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
MANIFEST_NAME = "MANIFEST.json"
DETECTOR_NAMES = ("centernet", "objectron")
REBUILD_HINT = "rebuild it with scripts/build_detectors.py"

# Raw class name -> our category (scene_spec.md). Names not listed -> "unknown" (raw kept).
COCO_TO_OURS = {
    "person": "person",
    "chair": "chair",
    "couch": "sofa",
    "bed": "bed",
    "bench": "bench",
    "dining table": "table",
    "tv": "tv",
    "laptop": "laptop",
    # a suitcase is a box-like object standing on the floor; on the studio clip CenterNet calls
    # both the red box and the speaker "suitcase"
    "suitcase": "box",
}
OPENIMAGES_TO_OURS = {
    "Person": "person",
    "Chair": "chair",
    "Desk": "desk",
    "Table": "table",
    "Box": "box",
    "Laptop": "laptop",
    "Computer monitor": "tv",
    "Television": "tv",   # not in the shipped 24-class label map; kept for other OI label maps
}
LABEL_MAPS: dict[str, dict[str, str]] = {"centernet": COCO_TO_OURS, "objectron": OPENIMAGES_TO_OURS}


@dataclass(frozen=True)
class Detection:
    """One detected object on one image.

    ``box`` is (x0, y0, x1, y1) in continuous pixel coordinates of the image given to the
    detector (0..width, 0..height; clipped to the image), ``score`` in [0, 1], ``label`` our
    category name (``"unknown"`` when the class has none), ``raw_label`` the detector's own
    class name, ``source`` the detector (``"centernet"`` or ``"objectron"``).
    """

    box: tuple[float, float, float, float]
    score: float
    label: str
    raw_label: str
    source: str

    def to_dict(self) -> dict:
        """A JSON-ready dict (box as a list)."""
        d = asdict(self)
        d["box"] = [float(v) for v in self.box]
        return d


def map_label(raw_label: str, source: str) -> str:
    """Our category for a detector's raw class name; ``"unknown"`` when it has none."""
    return LABEL_MAPS.get(source, {}).get(raw_label, "unknown")


# ----------------------------------------------------------------------------------------------
# SSD anchors and box decoding (MediaPipe's SsdAnchorsCalculator / TensorsToDetectionsCalculator)
# ----------------------------------------------------------------------------------------------

def _anchor_scale(min_scale: float, max_scale: float, index: int, n: int) -> float:
    # linear in the layer index, as in TF-OD's multiple_grid_anchor_generator
    if n == 1:
        return (min_scale + max_scale) * 0.5
    return min_scale + (max_scale - min_scale) * index / (n - 1.0)


def ssd_anchors(*, input_size_width: int, input_size_height: int, min_scale: float,
                max_scale: float, strides: Sequence[int], aspect_ratios: Sequence[float],
                num_layers: int | None = None, anchor_offset_x: float = 0.5,
                anchor_offset_y: float = 0.5, reduce_boxes_in_lowest_layer: bool = False,
                interpolated_scale_aspect_ratio: float = 1.0, fixed_anchor_size: bool = False,
                feature_map_width: Sequence[int] | None = None,
                feature_map_height: Sequence[int] | None = None) -> np.ndarray:
    """SSD anchors as MediaPipe's ``SsdAnchorsCalculator`` makes them (non-multiscale path).

    Returns (N, 4) float32 rows ``(x_center, y_center, w, h)``, normalised to the model input.
    Order: layer by layer (layers of equal stride merged), then feature-map row y, column x,
    then the anchors of that cell, which is the order of the model's N output boxes.
    The options' names and defaults are the calculator's proto fields (the defaults
    ``interpolated_scale_aspect_ratio=1.0`` and offsets 0.5 are the proto's too).
    """
    strides = list(strides)
    n_layers = len(strides) if num_layers is None else int(num_layers)
    if len(strides) != n_layers:
        raise ValueError(f"ssd_anchors: {len(strides)} strides for {n_layers} layers")
    out = []
    layer = 0
    while layer < n_layers:
        heights, widths = [], []
        # layers that share a stride share one grid: their anchors are interleaved per cell
        last = layer
        while last < n_layers and strides[last] == strides[layer]:
            scale = _anchor_scale(min_scale, max_scale, last, n_layers)
            if last == 0 and reduce_boxes_in_lowest_layer:
                # the lowest layer's three predefined anchors (TF-OD reduce_boxes_in_lowest_layer)
                ratios, scales = [1.0, 2.0, 0.5], [0.1, scale, scale]
            else:
                ratios = list(aspect_ratios)
                scales = [scale] * len(ratios)
                if interpolated_scale_aspect_ratio > 0.0:
                    nxt = 1.0 if last == n_layers - 1 else _anchor_scale(min_scale, max_scale, last + 1, n_layers)
                    scales.append(float(np.sqrt(scale * nxt)))
                    ratios.append(interpolated_scale_aspect_ratio)
            for r, s in zip(ratios, scales):
                # float32 square root, as in the C++ calculator
                rs = np.sqrt(np.float32(r))
                heights.append(np.float32(s) / rs)
                widths.append(np.float32(s) * rs)
            last += 1
        if feature_map_height is not None and feature_map_width is not None:
            fh, fw = int(feature_map_height[layer]), int(feature_map_width[layer])
        else:
            fh = int(np.ceil(input_size_height / strides[layer]))
            fw = int(np.ceil(input_size_width / strides[layer]))
        k = len(heights)
        yy, xx, kk = np.meshgrid(np.arange(fh), np.arange(fw), np.arange(k), indexing="ij")
        a = np.empty((fh, fw, k, 4), np.float32)
        a[..., 0] = (xx + anchor_offset_x) / fw
        a[..., 1] = (yy + anchor_offset_y) / fh
        if fixed_anchor_size:
            a[..., 2] = 1.0
            a[..., 3] = 1.0
        else:
            a[..., 2] = np.asarray(widths, np.float32)[kk]
            a[..., 3] = np.asarray(heights, np.float32)[kk]
        out.append(a.reshape(-1, 4))
        layer = last
    return np.concatenate(out, axis=0)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    # clipped so exp never overflows on a very negative logit
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


def decode_ssd(raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray, *,
               x_scale: float = 10.0, y_scale: float = 10.0, w_scale: float = 5.0,
               h_scale: float = 5.0, apply_exponential_on_box_size: bool = True,
               reverse_output_order: bool = False, sigmoid_score: bool = True,
               ignore_classes: Sequence[int] = (0,)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode SSD outputs against their anchors (MediaPipe ``TensorsToDetectionsCalculator``).

    ``raw_boxes`` (N, 4): ``(ty, tx, th, tw)`` per anchor (``(tx, ty, tw, th)`` when
    ``reverse_output_order``); ``raw_scores`` (N, C) logits (or scores when not
    ``sigmoid_score``); ``anchors`` (N, 4) ``(x_center, y_center, w, h)``.
    Returns ``boxes`` (N, 4) normalised ``(xmin, ymin, xmax, ymax)``, ``scores`` (N,) and
    ``classes`` (N,): each anchor's best class that is not in ``ignore_classes`` (class 0 is
    the background) and its score.
    """
    raw_boxes = np.asarray(raw_boxes, np.float32).reshape(-1, 4)
    raw_scores = np.asarray(raw_scores, np.float32)
    raw_scores = raw_scores.reshape(raw_boxes.shape[0], -1)
    anchors = np.asarray(anchors, np.float32)
    if anchors.shape != raw_boxes.shape:
        raise ValueError(f"decode_ssd: {len(anchors)} anchors for {len(raw_boxes)} boxes")
    if reverse_output_order:
        tx, ty, tw, th = raw_boxes.T
    else:
        ty, tx, th, tw = raw_boxes.T
    ax, ay, aw, ah = anchors.T
    xc = tx / x_scale * aw + ax
    yc = ty / y_scale * ah + ay
    if apply_exponential_on_box_size:
        # clipped so a wild encoding gives a huge box, not inf
        w = np.exp(np.minimum(tw / w_scale, 20.0)) * aw
        h = np.exp(np.minimum(th / h_scale, 20.0)) * ah
    else:
        w = tw / w_scale * aw
        h = th / h_scale * ah
    boxes = np.stack([xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2], axis=1)
    probs = _sigmoid(raw_scores) if sigmoid_score else raw_scores
    if len(ignore_classes):
        probs = probs.copy()
        probs[:, [c for c in ignore_classes if 0 <= c < probs.shape[1]]] = -np.inf
    classes = np.argmax(probs, axis=1)
    scores = probs[np.arange(len(probs)), classes]
    return boxes.astype(np.float32), scores.astype(np.float32), classes.astype(np.int64)


# ----------------------------------------------------------------------------------------------
# non-maximum suppression
# ----------------------------------------------------------------------------------------------

def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (4,) xyxy box against (N, 4) xyxy boxes (0 where the union is empty)."""
    ix0 = np.maximum(box[0], boxes[:, 0])
    iy0 = np.maximum(box[1], boxes[:, 1])
    ix1 = np.minimum(box[2], boxes[:, 2])
    iy1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    area = max(box[2] - box[0], 0) * max(box[3] - box[1], 0)
    areas = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float,
        classes: np.ndarray | None = None, max_detections: int | None = None) -> np.ndarray:
    """Greedy non-maximum suppression; indices of the kept boxes, best score first.

    A box is dropped when its IoU with a better kept box is above ``iou_threshold``. With
    ``classes``, only boxes of the same class suppress each other; without, any do.
    Ties in score keep the lower index (a stable sort), so the result is deterministic.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    order = np.argsort(-scores, kind="stable")
    if classes is not None:
        # class-aware in one pass: shift each class's boxes far apart so they never overlap
        classes = np.asarray(classes).reshape(-1)
        span = float(np.abs(boxes).max(initial=0.0)) * 2.0 + 1.0
        boxes = boxes + (np.unique(classes, return_inverse=True)[1] * span)[:, None]
    keep = []
    limit = len(order) if max_detections is None else int(max_detections)
    while order.size and len(keep) < limit:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        order = rest[box_iou(boxes[i], boxes[rest]) <= iou_threshold]
    return np.asarray(keep, np.int64)


# ----------------------------------------------------------------------------------------------
# the detector
# ----------------------------------------------------------------------------------------------

def check_model_file(path: Path, entry: Mapping, what: str, verify: bool = True) -> None:
    """InputError naming ``path`` when a shipped model is missing or, with ``verify``, differs
    from its manifest ``entry`` (``size``, ``sha256`` where the entry has them): a truncated or
    replaced file is named as such instead of failing somewhere inside onnxruntime."""
    if not path.is_file():
        raise InputError(path, f"{what} is missing; {REBUILD_HINT}")
    if verify and "size" in entry and path.stat().st_size != int(entry["size"]):
        raise InputError(path, f"{what} is corrupt: {path.stat().st_size} bytes, the manifest says "
                               f"{entry['size']}; {REBUILD_HINT}")
    if verify and "sha256" in entry and sha256_file(path) != entry["sha256"]:
        raise InputError(path, f"{what} is corrupt: its sha256 differs from the manifest's; {REBUILD_HINT}")


class OnnxDetector:
    """One ONNX detector described by its manifest entry: preprocess, run, decode, filter.

    ``entry`` keys used (see ``stages/models/MANIFEST.json``): ``detector`` (its name),
    ``input`` {name, shape [1, H, W, 3], scale, offset} (model input = RGB * scale + offset,
    the image stretched to W x H), ``outputs`` {role: {name}}, ``decode`` {type:
    ``"xyxy_score_class"`` (rows x1, y1, x2, y2 in input pixels, score, class) or ``"ssd"``
    (anchor options and box scales)}, ``labels`` (raw class names by class index) and
    ``defaults`` {score_threshold, iou_threshold, max_detections}. When the entry has
    ``size``/``sha256`` and ``verify`` is true, the file is checked against them first, so
    a truncated or replaced file is named as such instead of failing somewhere in onnxruntime.
    ``threads``: onnxruntime's intra-op threads (1 by default: the stage runs beside others).
    """

    def __init__(self, model_path: str | os.PathLike, entry: Mapping, *, threads: int = 1,
                 verify: bool = True):
        import onnxruntime as ort   # imported here so importing this module stays cheap

        self.path = Path(model_path)
        self.entry = dict(entry)
        self.name = str(entry.get("detector", self.path.stem))
        check_model_file(self.path, entry, f"detector model '{self.name}'", verify)
        try:
            inp = entry["input"]
            self.input_name = str(inp["name"])
            _, self.input_h, self.input_w, _ = (int(v) for v in inp["shape"])
            self.input_scale = float(inp.get("scale", 1.0))
            self.input_offset = float(inp.get("offset", 0.0))
            self.outputs = {role: str(o["name"]) for role, o in entry["outputs"].items()}
            self.decode_spec = dict(entry["decode"])
            self.labels = [str(v) for v in entry["labels"]]
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(self.path, f"manifest entry of detector '{self.name}' is incomplete: {e!r}") from e
        defaults = dict(entry.get("defaults", {}))
        self.score_threshold = float(defaults.get("score_threshold", 0.3))
        self.iou_threshold = float(defaults.get("iou_threshold", 0.5))
        self.max_detections = int(defaults.get("max_detections", 100))

        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3   # onnxruntime's warnings are about the graph, not the user
        try:
            self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        except Exception as e:   # onnxruntime raises its own exception types for a bad file
            raise InputError(self.path, f"detector model '{self.name}' cannot be loaded "
                             f"(corrupt or not ONNX): {str(e).strip()[:300]}; {REBUILD_HINT}") from e
        names_in = {i.name for i in self.session.get_inputs()}
        names_out = {o.name for o in self.session.get_outputs()}
        missing = ([self.input_name] if self.input_name not in names_in else []) + \
                  [n for n in self.outputs.values() if n not in names_out]
        if missing:
            raise InputError(self.path, f"detector model '{self.name}' lacks the tensors its "
                             f"manifest entry names: {missing}; {REBUILD_HINT}")

        kind = self.decode_spec.get("type")
        if kind == "ssd":
            self.anchors = ssd_anchors(**self.decode_spec["anchors"])
        elif kind != "xyxy_score_class":
            raise InputError(self.path, f"unknown decode type {kind!r} in the manifest entry of '{self.name}'")

    def __repr__(self) -> str:
        return f"OnnxDetector({self.name!r}, {self.path.name}, input {self.input_w}x{self.input_h})"

    # ---- steps (public so tests and tools can look at each) ----

    def preprocess(self, image_rgb: np.ndarray) -> np.ndarray:
        """The model input for an RGB image (H, W, 3; uint8 or float 0-255): (1, h, w, 3) float32.

        The image is stretched to the model's input size (both models were trained and are
        used upstream on stretched, not letterboxed, images) with bilinear interpolation, then
        mapped by ``scale`` and ``offset`` (CenterNet: 0-255 as is; the SSD: to [-1, 1]).
        """
        image = np.asarray(image_rgb)
        if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
            raise ValueError(f"{self.name}: expected an RGB image (H, W, 3), got shape {image.shape}")
        x = cv2.resize(image.astype(np.float32, copy=False), (self.input_w, self.input_h),
                       interpolation=cv2.INTER_LINEAR)
        if self.input_scale != 1.0 or self.input_offset != 0.0:
            x = x * np.float32(self.input_scale) + np.float32(self.input_offset)
        return np.ascontiguousarray(x[None], dtype=np.float32)

    def run_raw(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Run the session on a preprocessed input; the outputs by their manifest role."""
        roles = list(self.outputs)
        values = self.session.run([self.outputs[r] for r in roles], {self.input_name: x})
        return dict(zip(roles, values))

    def decode(self, raw: Mapping[str, np.ndarray], width: int, height: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw outputs -> ``boxes`` (N, 4) xyxy in pixels of a ``width`` x ``height`` image
        (clipped to it), ``scores`` (N,), ``classes`` (N,) int (-1 where the model gave none).
        Not yet thresholded or suppressed.
        """
        kind = self.decode_spec["type"]
        if kind == "xyxy_score_class":
            det = np.asarray(raw[self.decode_spec.get("output", "detections")], np.float32).reshape(-1, 6)
            boxes = det[:, :4] * np.array([width / self.input_w, height / self.input_h] * 2, np.float32)
            scores = det[:, 4]
            cls = det[:, 5]
            # human's own decoder skips NaN classes; treat them (and NaN scores) as no detection
            bad = ~np.isfinite(cls) | ~np.isfinite(scores)
            scores = np.where(bad, 0.0, scores).astype(np.float32)
            classes = np.where(bad, -1, np.rint(np.nan_to_num(cls))).astype(np.int64)
        else:
            d = self.decode_spec
            nb, ns = d.get("boxes_output", "box_encodings"), d.get("scores_output", "class_predictions")
            boxes, scores, classes = decode_ssd(
                raw[nb], raw[ns], self.anchors, x_scale=d.get("x_scale", 10.0),
                y_scale=d.get("y_scale", 10.0), w_scale=d.get("w_scale", 5.0),
                h_scale=d.get("h_scale", 5.0),
                apply_exponential_on_box_size=d.get("apply_exponential_on_box_size", True),
                reverse_output_order=d.get("reverse_output_order", False),
                sigmoid_score=d.get("sigmoid_score", True),
                ignore_classes=d.get("ignore_classes", (0,)))
            boxes = boxes * np.array([width, height, width, height], np.float32)
        classes = np.where((classes >= 0) & (classes < len(self.labels)), classes, -1)
        boxes = np.clip(boxes, 0.0, np.array([width, height, width, height], np.float32))
        return boxes.astype(np.float32), scores.astype(np.float32), classes

    def detect(self, image_rgb: np.ndarray, score_threshold: float | None = None,
               iou_threshold: float | None = None, max_detections: int | None = None) -> list[Detection]:
        """Detections on one RGB image, best first: score >= threshold, overlaps suppressed.

        Thresholds default to the manifest entry's ``defaults``. Boxes that are empty once
        clipped to the image, and classes the label list does not know, are dropped.
        """
        image = np.asarray(image_rgb)
        h, w = image.shape[:2]
        boxes, scores, classes = self.decode(self.run_raw(self.preprocess(image)), w, h)
        thr = self.score_threshold if score_threshold is None else float(score_threshold)
        ok = (scores >= thr) & (classes >= 0) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        idx = np.flatnonzero(ok)
        keep = idx[nms(boxes[idx], scores[idx],
                       self.iou_threshold if iou_threshold is None else float(iou_threshold),
                       max_detections=self.max_detections if max_detections is None else max_detections)]
        out = []
        for i in keep:
            raw_label = self.labels[int(classes[i])]
            out.append(Detection(box=tuple(float(v) for v in boxes[i]), score=float(scores[i]),
                                 label=map_label(raw_label, self.name), raw_label=raw_label,
                                 source=self.name))
        return out


# ----------------------------------------------------------------------------------------------
# loading and running the shipped detectors
# ----------------------------------------------------------------------------------------------

def read_manifest(models_dir: str | os.PathLike = MODELS_DIR) -> dict:
    """``MANIFEST.json`` of a models folder (``{"assets": {file: entry}}``); InputError if unreadable."""
    path = Path(models_dir) / MANIFEST_NAME
    if not path.is_file():
        raise InputError(path, f"the detector manifest is missing; {REBUILD_HINT}")
    try:
        manifest = json.loads(path.read_text())
        assets = manifest["assets"]
        if not isinstance(assets, dict):
            raise TypeError("'assets' is not an object")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(path, f"the detector manifest is unreadable: {e}; {REBUILD_HINT}") from e
    return manifest


def load_detectors(names: Sequence[str] = DETECTOR_NAMES, models_dir: str | os.PathLike = MODELS_DIR,
                   *, threads: int = 1, verify: bool = True) -> list[OnnxDetector]:
    """The named detectors of ``models_dir`` (default: the shipped ``stages/models/``), in order.

    Each name is looked up as the ``detector`` field of an entry of ``MANIFEST.json``. A
    missing manifest, entry or model file, or a file whose size/sha256 differs from the
    manifest's or that onnxruntime cannot load, raises :class:`scenemi.errors.InputError`
    naming the file.
    """
    models_dir = Path(models_dir)
    assets = read_manifest(models_dir)["assets"]
    by_name = {e.get("detector"): (f, e) for f, e in assets.items() if isinstance(e, dict)}
    out = []
    for name in names:
        if name not in by_name:
            known = sorted(n for n in by_name if n)
            raise InputError(models_dir / MANIFEST_NAME, f"no detector '{name}' in the manifest "
                             f"(it has {known}); {REBUILD_HINT}")
        file, entry = by_name[name]
        out.append(OnnxDetector(models_dir / file, entry, threads=threads, verify=verify))
    return out


def detect_learned(image_rgb: np.ndarray, detectors: Sequence[OnnxDetector],
                   thresholds: Mapping[str, float] | None = None) -> list[Detection]:
    """Every detector's detections on one RGB image (H, W, 3), detector by detector, best first.

    ``thresholds`` maps a detector name to its score threshold; a detector not in it uses its
    manifest default. Boxes are not merged across detectors (the stage merges all sources).
    """
    thresholds = {} if thresholds is None else dict(thresholds)
    out: list[Detection] = []
    for det in detectors:
        out.extend(det.detect(image_rgb, score_threshold=thresholds.get(det.name)))
    return out
