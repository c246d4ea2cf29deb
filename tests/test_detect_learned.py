"""stages.detect.learned: the two shipped ONNX detectors through one onnxruntime path.

Preprocessing, SSD anchors and box decoding, thresholds, suppression and label mapping are
checked on tiny ONNX models built here with ``onnx.helper``: each has the input/output signature
of a shipped model and returns known raw outputs (one score follows the mean of the model input,
so the test also sees what the preprocessing fed it). The shipped models are only loaded and run
on a drawn image and on the public-domain astronaut fixture.
"""
from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from helpers import astronaut, load_script
from scenemi.errors import InputError
from stages.detect import learned
from stages.detect.learned import (Detection, OnnxDetector, decode_ssd, detect_learned, load_detectors,
                                   map_label, nms, ssd_anchors)

# ---- entries with the shipped models' signatures (checked against them below) ----------------

COCO = [f"coco{i}" for i in range(80)]
for i, name in {0: "person", 13: "bench", 28: "suitcase", 56: "chair", 57: "couch", 62: "tv",
                79: "toothbrush"}.items():
    COCO[i] = name
OI24 = ["???", "Bicycle", "Boot", "Laptop", "Person", "Chair", "Cattle", "Desk", "Cat", "Computer mouse",
        "Computer monitor", "Box", "Mug", "Coffee cup", "Stationary bicycle", "Table", "Bottle",
        "High heels", "Vehicle", "Footwear", "Dog", "Book", "Camera", "Car"]

CN_ENTRY = {
    "detector": "centernet",
    "input": {"name": "tower_0/images:0", "shape": [1, 512, 512, 3], "scale": 1.0, "offset": 0.0},
    "outputs": {"detections": {"name": "tower_0/detections", "shape": [1, 100, 6]}},
    "decode": {"type": "xyxy_score_class"},
    "defaults": {"score_threshold": 0.3, "iou_threshold": 0.4, "max_detections": 100},
    "labels": COCO,
}
SSD_ANCHOR_OPTIONS = dict(num_layers=6, min_scale=0.2, max_scale=0.95, input_size_height=300,
                          input_size_width=300, anchor_offset_x=0.5, anchor_offset_y=0.5,
                          strides=[16, 32, 64, 128, 256, 512], aspect_ratios=[1.0, 2.0, 0.5, 3.0, 0.3333],
                          reduce_boxes_in_lowest_layer=True, interpolated_scale_aspect_ratio=1.0)
SSD_ENTRY = {
    "detector": "objectron",
    "input": {"name": "normalized_input_image_tensor", "shape": [1, 300, 300, 3],
              "scale": 1.0 / 127.5, "offset": -1.0},
    "outputs": {"box_encodings": {"name": "raw_outputs/box_encodings", "shape": [1, 1917, 4]},
                "class_predictions": {"name": "raw_outputs/class_predictions", "shape": [1, 1917, 24]}},
    "decode": {"type": "ssd", "boxes_output": "box_encodings", "scores_output": "class_predictions",
               "anchors": SSD_ANCHOR_OPTIONS, "x_scale": 10.0, "y_scale": 10.0, "h_scale": 5.0, "w_scale": 5.0,
               "apply_exponential_on_box_size": True, "sigmoid_score": True, "ignore_classes": [0]},
    "defaults": {"score_threshold": 0.12, "iou_threshold": 0.4, "max_detections": 100},
    "labels": OI24,
}


def logit(p: float) -> float:
    return math.log(p / (1 - p))


def _mean_times(mask: np.ndarray, const: np.ndarray, input_name: str, out_name: str):
    """Nodes: out = const + mean(input) * mask (mean over the whole input tensor)."""
    nodes = [
        helper.make_node("ReduceMean", [input_name], ["m"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Mul", ["m", "mask"], ["mm"]),
        helper.make_node("Add", ["mm", "const"], [out_name]),
    ]
    inits = [numpy_helper.from_array(mask.astype(np.float32), "mask"),
             numpy_helper.from_array(const.astype(np.float32), "const")]
    return nodes, inits


def _save(graph, path):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


# CenterNet-like rows: x1, y1, x2, y2 (512-pixel input), score, class
CN_ROWS = [
    (10, 20, 110, 220, 0.0, 0),        # person: its score is mean(input) / 255 (see MASK)
    (200, 100, 400, 300, 0.6, 57),     # couch -> sofa
    (210, 110, 400, 300, 0.5, 57),     # same couch, lower: suppressed
    (205, 105, 395, 295, 0.55, 62),    # a tv on the couch's box: suppressed too (class-agnostic)
    (300, 350, 500, 500, 0.45, 28),    # suitcase -> box
    (0, 0, 50, 50, 0.35, 79),          # toothbrush -> unknown
    (400, 0, 500, 100, 0.1, 56),       # chair below the 0.3 default
    (100, 100, 200, 200, 0.9, np.nan),  # no class: skipped
    (-20, 480, 30, 530, 0.4, 13),      # bench, partly outside: clipped
]


@pytest.fixture(scope="module")
def tiny_centernet(tmp_path_factory):
    const = np.zeros((1, 100, 6), np.float32)
    const[0, :len(CN_ROWS)] = np.array(CN_ROWS, np.float32)
    mask = np.zeros((1, 100, 6), np.float32)
    mask[0, 0, 4] = 1.0 / 255.0
    nodes, inits = _mean_times(mask, const, "tower_0/images:0", "tower_0/detections")
    graph = helper.make_graph(
        nodes, "tiny_centernet",
        [helper.make_tensor_value_info("tower_0/images:0", TensorProto.FLOAT, [1, 512, 512, 3])],
        [helper.make_tensor_value_info("tower_0/detections", TensorProto.FLOAT, [1, 100, 6])], inits)
    return _save(graph, tmp_path_factory.mktemp("cn") / "tiny_centernet.onnx")


# SSD anchors worked out by hand from the anchor options (x_center, y_center, w, h)
S5 = math.sqrt(0.5 * 0.65)   # layer 2's interpolated scale: sqrt(scale_2 * scale_3)
HAND_ANCHORS = {
    0: (0.5 / 19, 0.5 / 19, 0.1, 0.1),                               # layer 0: 0.1 at ratio 1
    1: (0.5 / 19, 0.5 / 19, 0.2 * math.sqrt(2), 0.2 / math.sqrt(2)),  # min_scale at ratio 2
    2: (0.5 / 19, 0.5 / 19, 0.2 / math.sqrt(2), 0.2 * math.sqrt(2)),  # ratio 0.5
    5: (1.5 / 19, 0.5 / 19, 0.2 / math.sqrt(2), 0.2 * math.sqrt(2)),  # next cell in x
    3 * 19 * 19: (0.05, 0.05, 0.35, 0.35),                           # layer 1 (10x10, scale 0.35)
    3 * 19 * 19 + 5: (0.05, 0.05, math.sqrt(0.35 * 0.5), math.sqrt(0.35 * 0.5)),
    1755: (0.5, 0.5, 0.5, 0.5),                                      # layer 2 (5x5), cell (2, 2)
    1760: (0.5, 0.5, S5, S5),
    1911: (0.5, 0.5, 0.95, 0.95),                                    # layer 5 (1x1)
    1916: (0.5, 0.5, math.sqrt(0.95), math.sqrt(0.95)),
}


def encode(box, anchor):
    """The SSD box coder (the inverse of the decoding): xyxy normalised -> ty, tx, th, tw."""
    x0, y0, x1, y1 = box
    ax, ay, aw, ah = anchor
    xc, yc, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    return ((yc - ay) / ah * 10, (xc - ax) / aw * 10, 5 * math.log(h / ah), 5 * math.log(w / aw))


CHAIR_BOX = (0.15, 0.425, 0.65, 0.675)   # anchor 1755 with ty=1, tx=-2, th=5 ln 0.5, tw=0


@pytest.fixture(scope="module")
def tiny_ssd(tmp_path_factory):
    boxes = np.zeros((1, 1917, 4), np.float32)
    logits = np.full((1, 1917, 24), -10.0, np.float32)
    mask = np.zeros((1, 1917, 24), np.float32)
    boxes[0, 1755] = (1.0, -2.0, 5 * math.log(0.5), 0.0)
    logits[0, 1755, 5] = 0.0
    mask[0, 1755, 5] = logit(0.9)          # Chair: 0.9 on a white image (input mean 1), 0.1 on black
    boxes[0, 1760] = encode((0.16, 0.425, 0.66, 0.675), HAND_ANCHORS[1760])
    logits[0, 1760, 15] = logit(0.7)       # Table on the chair's box: suppressed
    logits[0, 0, 0] = 5.0                  # background: never a detection
    logits[0, 1916, 10] = logit(0.4)       # Computer monitor (-> tv), the anchor's own box
    logits[0, 5, 19] = logit(0.3)          # Footwear (-> unknown), clipped at the top
    logits[0, 7, 4] = logit(0.05)          # Person below every threshold used here
    nodes, inits = _mean_times(mask, logits, "normalized_input_image_tensor", "raw_outputs/class_predictions")
    nodes.append(helper.make_node("Identity", ["enc"], ["raw_outputs/box_encodings"]))
    inits.append(numpy_helper.from_array(boxes, "enc"))
    graph = helper.make_graph(
        nodes, "tiny_ssd",
        [helper.make_tensor_value_info("normalized_input_image_tensor", TensorProto.FLOAT, [1, 300, 300, 3])],
        [helper.make_tensor_value_info("raw_outputs/box_encodings", TensorProto.FLOAT, [1, 1917, 4]),
         helper.make_tensor_value_info("raw_outputs/class_predictions", TensorProto.FLOAT, [1, 1917, 24])], inits)
    return _save(graph, tmp_path_factory.mktemp("ssd") / "tiny_ssd.onnx")


def uniform(value: int, w: int, h: int) -> np.ndarray:
    return np.full((h, w, 3), value, np.uint8)


# ---- anchors, decoding, NMS, labels -----------------------------------------------------------

def test_ssd_anchors_match_hand_computed_ones():
    a = ssd_anchors(**SSD_ANCHOR_OPTIONS)
    # 19x19x3 + (10x10 + 5x5 + 3x3 + 2x2 + 1x1) x 6: the model's 1917 boxes
    assert a.shape == (1917, 4) and a.dtype == np.float32
    for i, want in HAND_ANCHORS.items():
        np.testing.assert_allclose(a[i], want, rtol=0, atol=2e-6, err_msg=f"anchor {i}")
    fixed = ssd_anchors(**{**SSD_ANCHOR_OPTIONS, "fixed_anchor_size": True})
    assert np.all(fixed[:, 2:] == 1.0) and np.array_equal(fixed[:, :2], a[:, :2])
    with pytest.raises(ValueError, match="strides"):
        ssd_anchors(**{**SSD_ANCHOR_OPTIONS, "num_layers": 5})


def test_decode_ssd_known_anchor_and_offsets_give_known_box():
    anchors = np.array([HAND_ANCHORS[1755], HAND_ANCHORS[1916]], np.float32)
    raw = np.array([[1.0, -2.0, 5 * math.log(0.5), 0.0], [0, 0, 0, 0]], np.float32)
    scores = np.full((2, 4), -10.0, np.float32)
    scores[0, 0] = 9.0                      # background: ignored even though it is the largest
    scores[0, 2] = logit(0.8)
    scores[1, 3] = logit(0.25)
    boxes, s, c = decode_ssd(raw, scores, anchors)
    np.testing.assert_allclose(boxes[0], CHAIR_BOX, atol=1e-6)
    r = math.sqrt(0.95) / 2
    np.testing.assert_allclose(boxes[1], (0.5 - r, 0.5 - r, 0.5 + r, 0.5 + r), atol=1e-6)
    np.testing.assert_allclose(s, (0.8, 0.25), atol=1e-6)
    assert c.tolist() == [2, 3]
    # (tx, ty, tw, th) order, and no background class to ignore
    boxes2, _, c2 = decode_ssd(raw[:, [1, 0, 3, 2]], scores, anchors, reverse_output_order=True, ignore_classes=())
    np.testing.assert_allclose(boxes2, boxes, atol=1e-6)
    assert c2[0] == 0
    with pytest.raises(ValueError, match="anchors"):
        decode_ssd(raw, scores, anchors[:1])


def test_nms_greedy_classes_ties_and_limit():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 10]], np.float32)
    scores = np.array([0.9, 0.8, 0.7, 0.9])
    assert nms(boxes, scores, 0.5).tolist() == [0, 2]                 # 3 ties with 0: the lower index wins
    assert nms(boxes, scores, 0.5, classes=np.array([0, 1, 0, 0])).tolist() == [0, 1, 2]
    assert nms(boxes, scores, 0.95).tolist() == [0, 1, 2]              # IoU(0, 1) = 0.82 is kept apart
    assert nms(boxes, scores, 0.5, max_detections=1).tolist() == [0]
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []


def test_label_mapping():
    assert map_label("couch", "centernet") == "sofa"
    assert map_label("dining table", "centernet") == "table"
    assert map_label("suitcase", "centernet") == "box"
    assert map_label("Computer monitor", "objectron") == "tv"
    assert map_label("Desk", "objectron") == "desk"
    assert map_label("Footwear", "objectron") == "unknown"
    assert map_label("Chair", "centernet") == "unknown"        # names are per detector
    spec = {"chair", "armchair", "sofa", "stool", "bench", "table", "desk", "bed", "storage", "box", "tv",
            "laptop", "speaker", "person", "unknown"}
    assert all(v in spec for m in learned.LABEL_MAPS.values() for v in m.values())


# ---- the tiny models through OnnxDetector -----------------------------------------------------

def test_preprocessing_stretches_and_scales(tiny_centernet, tiny_ssd):
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, :320] = (255, 0, 0)
    img[:, 320:] = (0, 0, 255)
    cn, ssd = OnnxDetector(tiny_centernet, CN_ENTRY), OnnxDetector(tiny_ssd, SSD_ENTRY)
    x = cn.preprocess(img)
    assert x.shape == (1, 512, 512, 3) and x.dtype == np.float32 and x.flags.c_contiguous
    assert x[0, 100, 50].tolist() == [255, 0, 0] and x[0, 400, 500].tolist() == [0, 0, 255]
    y = ssd.preprocess(img)
    assert y.shape == (1, 300, 300, 3)
    np.testing.assert_allclose(y[0, 150, 20], (1, -1, -1), atol=1e-6)
    np.testing.assert_allclose(y[0, 150, 280], (-1, -1, 1), atol=1e-6)
    for bad in (np.zeros((10, 10)), np.zeros((10, 10, 4)), np.zeros((0, 10, 3))):
        with pytest.raises(ValueError, match="RGB image"):
            cn.preprocess(bad)


def test_centernet_like_decoding_thresholds_nms_labels(tiny_centernet):
    det = OnnxDetector(tiny_centernet, CN_ENTRY)
    assert det.name == "centernet" and det.score_threshold == 0.3
    out = det.detect(uniform(204, 1024, 768))               # person score = 204 / 255 = 0.8
    assert all(isinstance(d, Detection) and d.source == "centernet" for d in out)
    got = [(d.label, d.raw_label, round(d.score, 4)) for d in out]
    assert got == [("person", "person", 0.8), ("sofa", "couch", 0.6), ("box", "suitcase", 0.45),
                   ("bench", "bench", 0.4), ("unknown", "toothbrush", 0.35)]
    # boxes: 512-input pixels scaled by 1024/512 in x and 768/512 in y, clipped to the image
    np.testing.assert_allclose(out[0].box, (20, 30, 220, 330), atol=1e-3)
    np.testing.assert_allclose(out[3].box, (0, 720, 60, 768), atol=1e-3)
    # a lower threshold lets the chair in; a black image gives the person score 0 (the input is
    # 0-255 as is, not normalised)
    low = det.detect(uniform(0, 1024, 768), score_threshold=0.05)
    assert "person" not in [d.label for d in low] and ("chair", "chair") in [(d.label, d.raw_label) for d in low]
    # no suppression at IoU 0.99: the second couch and the tv come back
    assert len(det.detect(uniform(204, 1024, 768), iou_threshold=0.99)) == 7
    assert out[0].to_dict() == {"box": [20.0, 30.0, 220.0, 330.0], "score": pytest.approx(0.8),
                                "label": "person", "raw_label": "person", "source": "centernet"}


def test_ssd_like_decoding_thresholds_nms_labels(tiny_ssd):
    det = OnnxDetector(tiny_ssd, SSD_ENTRY)
    out = det.detect(uniform(255, 640, 480))                # input mean 1: the chair's logit is logit(0.9)
    got = [(d.label, d.raw_label, round(d.score, 4)) for d in out]
    assert got == [("chair", "Chair", 0.9), ("tv", "Computer monitor", 0.4), ("unknown", "Footwear", 0.3)]
    np.testing.assert_allclose(out[0].box, (0.15 * 640, 0.425 * 480, 0.65 * 640, 0.675 * 480), atol=1e-3)
    r = math.sqrt(0.95) / 2
    np.testing.assert_allclose(out[1].box, ((0.5 - r) * 640, (0.5 - r) * 480, (0.5 + r) * 640, (0.5 + r) * 480),
                               atol=1e-3)
    ax, ay, aw, ah = HAND_ANCHORS[5]
    np.testing.assert_allclose(out[2].box, ((ax - aw / 2) * 640, 0.0, (ax + aw / 2) * 640, (ay + ah / 2) * 480),
                               atol=1e-3)
    # black image: input mean -1, the chair falls to 0.1, below the default 0.12
    assert [d.raw_label for d in det.detect(uniform(0, 640, 480))] == ["Table", "Computer monitor", "Footwear"]
    assert [d.raw_label for d in det.detect(uniform(255, 640, 480), score_threshold=0.5)] == ["Chair"]


def test_detect_learned_runs_every_detector_with_its_threshold(tiny_centernet, tiny_ssd):
    dets = [OnnxDetector(tiny_centernet, CN_ENTRY), OnnxDetector(tiny_ssd, SSD_ENTRY)]
    img = uniform(255, 640, 480)
    out = detect_learned(img, dets, {"centernet": 0.5})
    assert [(d.source, d.raw_label) for d in out] == [
        ("centernet", "person"), ("centernet", "couch"),
        ("objectron", "Chair"), ("objectron", "Computer monitor"), ("objectron", "Footwear")]
    assert len(detect_learned(img, dets)) == 5 + 3
    assert detect_learned(img, [], {}) == []


# ---- loading and its errors -------------------------------------------------------------------

def _models_dir(tmp_path, tiny_centernet, tiny_ssd, with_sha=True):
    d = tmp_path / "models"
    d.mkdir()
    assets = {}
    for src, entry, name in ((tiny_centernet, CN_ENTRY, "cn.onnx"), (tiny_ssd, SSD_ENTRY, "ssd.onnx")):
        shutil.copy(src, d / name)
        e = dict(entry)
        if with_sha:
            e["size"] = (d / name).stat().st_size
            e["sha256"] = learned.sha256_file(d / name)
        assets[name] = e
    (d / "MANIFEST.json").write_text(json.dumps({"assets": assets}))
    return d


def test_load_detectors_by_name(tmp_path, tiny_centernet, tiny_ssd):
    d = _models_dir(tmp_path, tiny_centernet, tiny_ssd)
    dets = load_detectors(models_dir=d)
    assert [x.name for x in dets] == ["centernet", "objectron"]
    assert [x.name for x in load_detectors(("objectron",), d)] == ["objectron"]
    assert dets[1].session.get_session_options().intra_op_num_threads == 1
    assert "objectron" in repr(dets[1])


def test_missing_or_corrupt_models_name_the_file(tmp_path, tiny_centernet, tiny_ssd):
    d = _models_dir(tmp_path, tiny_centernet, tiny_ssd)
    with pytest.raises(InputError, match="no detector 'yolo'.*centernet"):
        load_detectors(("yolo",), d)
    (d / "ssd.onnx").write_bytes((d / "ssd.onnx").read_bytes()[:1000])       # truncated
    with pytest.raises(InputError, match=r"ssd\.onnx: .*'objectron' is corrupt: 1000 bytes"):
        load_detectors(models_dir=d)
    (d / "ssd.onnx").unlink()
    with pytest.raises(InputError, match=r"ssd\.onnx: detector model 'objectron' is missing") as e:
        load_detectors(models_dir=d)
    assert e.value.path == str(d / "ssd.onnx")
    size = (d / "cn.onnx").stat().st_size
    (d / "cn.onnx").write_bytes(b"\0" * size)                               # same size, other bytes
    with pytest.raises(InputError, match=r"cn\.onnx: .*sha256"):
        load_detectors(("centernet",), d)
    (d / "MANIFEST.json").write_text("{not json")
    with pytest.raises(InputError, match="MANIFEST.json: the detector manifest is unreadable"):
        load_detectors(models_dir=d)
    (d / "MANIFEST.json").unlink()
    with pytest.raises(InputError, match="MANIFEST.json: the detector manifest is missing"):
        load_detectors(models_dir=d)


def test_unloadable_or_mismatched_models_without_checksums(tmp_path, tiny_centernet, tiny_ssd):
    d = _models_dir(tmp_path, tiny_centernet, tiny_ssd, with_sha=False)
    (d / "cn.onnx").write_bytes(b"this is not an onnx file")
    with pytest.raises(InputError, match=r"cn\.onnx: detector model 'centernet' cannot be loaded"):
        load_detectors(models_dir=d)
    # a valid model whose tensors are not the ones the entry names
    with pytest.raises(InputError, match="lacks the tensors"):
        OnnxDetector(tiny_ssd, {**CN_ENTRY})
    with pytest.raises(InputError, match="incomplete"):
        OnnxDetector(tiny_ssd, {k: v for k, v in SSD_ENTRY.items() if k != "labels"})


# ---- the shipped models -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def shipped():
    return load_detectors()       # checks size and sha256 against stages/models/MANIFEST.json


def test_shipped_models_have_the_tiny_models_signatures(shipped):
    assets = learned.read_manifest()["assets"]
    for det, entry in zip(shipped, (CN_ENTRY, SSD_ENTRY)):
        assert det.name == entry["detector"]
        ins = {i.name: i.shape for i in det.session.get_inputs()}
        outs = {o.name: o.shape for o in det.session.get_outputs()}
        assert ins == {entry["input"]["name"]: entry["input"]["shape"]}
        assert outs == {o["name"]: o["shape"] for o in entry["outputs"].values()}
        assert det.decode_spec["type"] == entry["decode"]["type"]
        assert len(det.labels) == len(entry["labels"])
    m = next(e for e in assets.values() if e["detector"] == "objectron")
    assert m["decode"]["anchors"] == SSD_ANCHOR_OPTIONS and m["labels"] == OI24
    assert all(e["licence"] and e["source"].startswith("npm ") for e in assets.values())


def _drawn_room() -> np.ndarray:
    img = np.full((360, 480, 3), (200, 190, 170), np.uint8)
    img[200:] = (120, 90, 60)
    cv2.rectangle(img, (40, 150), (160, 300), (180, 30, 30), -1)
    cv2.rectangle(img, (300, 180), (440, 230), (40, 40, 40), -1)
    cv2.circle(img, (240, 80), 18, (220, 180, 150), -1)
    return img


def test_shipped_models_run_and_return_well_formed_detections(shipped):
    img = _drawn_room()
    out = detect_learned(img, shipped, {"centernet": 0.05, "objectron": 0.05})
    assert {d.source for d in out} == {"centernet", "objectron"}   # (10 boxes when built)
    labels = set(learned.COCO_TO_OURS.values()) | set(learned.OPENIMAGES_TO_OURS.values()) | {"unknown"}
    for d in out:
        x0, y0, x1, y1 = d.box
        assert 0 <= x0 < x1 <= 480 and 0 <= y0 < y1 <= 360
        assert 0.05 <= d.score <= 1.0 and d.label in labels and d.source in ("centernet", "objectron")
        assert d.label == map_label(d.raw_label, d.source)
    assert out == detect_learned(img, shipped, {"centernet": 0.05, "objectron": 0.05})   # deterministic


def test_shipped_models_find_the_astronaut():
    """The public-domain NASA portrait: both detectors find the person (0.63 and 0.62 when built)."""
    img = cv2.cvtColor(astronaut(), cv2.COLOR_BGR2RGB)
    for det in load_detectors():
        best = det.detect(img)[0]
        assert best.label == "person" and best.score > 0.5, (det.name, best)
        assert best.box[2] - best.box[0] > 250 and best.box[3] - best.box[1] > 400


# ---- the build script's pure parts ------------------------------------------------------------

def test_build_script_patches_and_lossless_fp16(tmp_path):
    build = load_script("scripts/build_detectors.py")
    graph = {"modelTopology": {"node": [
        {"op": "_FusedConv2D", "attr": {"num_args": {"i": "2"}}},
        {"op": "FusedDepthwiseConv2dNative", "attr": {"num_args": {"i": "1"}}},
        {"op": "TopKV2", "attr": {}}]}}
    assert build.patch_tfjs_graph(graph) == {"TArgs": 1, "index_type": 1}
    nodes = graph["modelTopology"]["node"]
    assert nodes[0]["attr"]["TArgs"] == {"list": {"type": ["DT_FLOAT", "DT_FLOAT"]}}
    assert "TArgs" not in nodes[1]["attr"] and nodes[2]["attr"]["index_type"] == {"type": "DT_INT32"}
    # float16 storage of weights that are float16 values is exact, and I/O stays float32
    w = np.random.default_rng(0).normal(size=(3, 4)).astype(np.float16).astype(np.float32)
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2, 3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2, 4])],
                              [numpy_helper.from_array(w, "w")])
    src = _save(graph, tmp_path / "a.onnx")
    info = build.weights_to_fp16(src, tmp_path / "b.onnx", min_elements=4)
    assert info == {"fp16_tensors": 1, "fp16_values": 12, "exact_fraction": 1.0}
    import onnxruntime as ort
    x = np.random.default_rng(1).normal(size=(2, 3)).astype(np.float32)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    ya = ort.InferenceSession(str(src), so).run(None, {"x": x})[0]
    yb = ort.InferenceSession(str(tmp_path / "b.onnx"), so).run(None, {"x": x})[0]
    assert yb.dtype == np.float32 and np.array_equal(ya, yb)
    m = onnx.load(str(tmp_path / "b.onnx"))
    assert m.graph.initializer[0].data_type == TensorProto.FLOAT16
    loader = tmp_path / "loader.js"
    loader.write_text('x; loadPackage({"files": [{"filename": "/a.txt", "start": 0, "end": 5}, '
                      '{"filename": "/m/b.tflite", "start": 5, "end": 9}], "remote_package_size": 9}); y')
    assert build.packed_files(loader) == {"a.txt": (0, 5), "b.tflite": (5, 9)}
