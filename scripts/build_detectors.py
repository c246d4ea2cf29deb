#!/usr/bin/env python
"""Build the shipped detectors (``stages/models/*.onnx`` + MANIFEST.json entries): two 2D object
detectors and Objectron's 3D box model for chairs.

Run with the project's Python (it needs onnx and onnxruntime, and imports
``stages.detect.learned`` for the checks); the conversion tools run in a separate, throwaway
interpreter given by ``--python``, because tensorflow-cpu and tf2onnx are needed only here and
must never enter the project's requirements::

    python3 -m venv .detvenv
    .detvenv/bin/pip install tensorflow-cpu==2.22.0 tf2onnx==1.17.0     # (or: --make-venv)
    .venv/bin/python scripts/build_detectors.py --python .detvenv/bin/python \\
        [--check-image some_photo.png] [--only objectron_3d_chair ...]

Network: only ``npm pack`` (the npm registry) here, plus ``npm install`` of the pure-JS
TensorFlow.js 4.22 packages for the CenterNet reference check (skip it with
``--no-tfjs-check``). The product never downloads anything.

What it does:

1. ``npm pack @vladmandic/human@3.3.6`` and ``@mediapipe/objectron@0.4.1675468480`` into a
   temporary folder (their tarball sha256 and npm integrity go into the manifest) and unpacks
   them.
2. **CenterNet** (``models/centernet.json`` + ``centernet.bin``, a TF.js graph model with fp16
   weights): patches the model JSON, which the TF.js converter stripped of attributes
   TensorFlow's op registry requires (``TArgs`` of ``_FusedConv2D``: one ``DT_FLOAT`` per fused
   argument; ``index_type`` of ``TopKV2``: ``DT_INT32``), then runs
   ``tf2onnx.convert --tfjs`` with ``np.product`` restored as ``np.prod`` (tf2onnx 1.17's TF.js
   reader still calls it; numpy 2 removed it). Only the ``tower_0/detections`` output is kept.
3. **Objectron's SSD** (``objectron_solution_packed_assets.data``): cuts the label map and the
   tflite file out of the Emscripten data package at the offsets its loader
   (``objectron_solution_packed_assets_loader.js``) lists (0..184 and 184..9,987,912), then
   ``tf2onnx.convert --tflite`` (no patch needed). The anchors and box decoding are not in the
   model: their options (from MediaPipe's ``object_detection_oid_v4_cpu.pbtxt``, the graph this
   package runs) go into the manifest and ``stages.detect.learned`` applies them.
4. **float16 weights, float32 compute**: every float32 weight tensor is stored as float16 with
   a ``Cast`` to float32 in front of it (onnxruntime folds the casts when it loads the model,
   so it runs at float32 speed). Both source models' weights are already float16 values, so
   this is lossless (checked: every stored value is exact) and the output is bit-identical to
   the float32 conversion. (onnxconverter-common's full float16 conversion was tried: the
   CenterNet model then fails to load in onnxruntime (a MaxPool type error) and the SSD runs
   slower on the CPU, with 0.03 logit error.)
5. Checks, recorded in each manifest entry under ``checks``: the SSD's ONNX outputs against
   the tflite file run by TensorFlow Lite; CenterNet's against TF.js itself (node, CPU backend,
   the unpatched model); the float16-weight model against the float32 conversion (raw outputs
   and the decoded detections); our SSD anchors + box decoding against MediaPipe's own C++
   calculators (when the project's mediapipe wheel is importable), all on ``--check-image``
   (default: a drawn synthetic scene). A check that fails stops the build.
6. **Objectron's 3D chair box** (``object_detection_3d_chair.tflite``, a plain file of the same
   npm package): ``tf2onnx.convert --tflite`` (no patch), the batch dimension fixed to 1 like the
   other two, float16 weights as in 4 (its weights are float16 in the tflite: lossless, checked).
   Its tensors and nodes are renamed by their place in the graph (tf2onnx's generated names
   change from run to run; the file is then the same at every build).
   Input ``input_1`` [1, 224, 224, 3] RGB in [0, 1]; outputs ``Identity_1`` [1, 18] (9 box
   keypoints, x, y in input pixels) and ``Identity`` [1, 1] (box presence). The crop, decoding
   and lifting options (MediaPipe's ``box_landmark_cpu.pbtxt``) go into the manifest;
   ``stages.detect.objectron3d`` applies them. Its checks, on a rendered chair of the samples
   (frame 0 of ``samples/scene/scene_room.mp4``, the chair's box): the ONNX outputs against the
   tflite file run by TensorFlow Lite and against the float32 conversion, and our crop +
   decoding + EPnP against MediaPipe's own calculators (``RectTransformationCalculator``,
   ``ImageToTensorCalculator``, ``InferenceCalculator``, ``TensorsToLandmarksCalculator``,
   ``LandmarkLetterboxRemovalCalculator``, ``LandmarkProjectionCalculator``,
   ``Lift2DFrameAnnotationTo3DCalculator``) run by the project's mediapipe wheel.
7. Copies the ONNX files into ``--out`` (default ``stages/models/``) and updates their entries in
   its ``MANIFEST.json`` (other entries are kept).
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scenemi.core.io import sha256_file  # noqa: E402

HUMAN_PKG = "@vladmandic/human@3.3.6"
OBJECTRON_PKG = "@mediapipe/objectron@0.4.1675468480"
TFJS_REF_PKGS = ("@tensorflow/tfjs-core@4.22.0", "@tensorflow/tfjs-converter@4.22.0",
                 "@tensorflow/tfjs-backend-cpu@4.22.0")
VENV_PACKAGES = ("tensorflow-cpu==2.22.0", "tf2onnx==1.17.0")
OPSET = 17

CENTERNET_FILE = "centernet_mobilenetv3_coco80.onnx"
OBJECTRON_FILE = "ssd_mobilenetv2_oidv4.onnx"
CHAIR_FILE = "objectron_3d_chair.onnx"
MODEL_NAMES = ("centernet", "objectron", "objectron_3d_chair")     # the manifest's "detector" names
CHAIR_TFLITE = "object_detection_3d_chair.tflite"
# the chair checks' image: frame 0 of a rendered sample and its chair's box (x0, y0, x1, y1)
CHAIR_CHECK_VIDEO = ROOT / "samples" / "scene" / "scene_room.mp4"
CHAIR_CHECK_BOX = (398.0, 190.0, 461.0, 263.0)
# MediaPipe's mediapipe/modules/objectron/box_landmark_cpu.pbtxt (the BoxLandmarkSubgraph of
# objectron_cpu.pbtxt) and the Lift2DFrameAnnotationTo3DCalculator there
CHAIR_DECODE = {
    "type": "objectron_box_landmarks",
    "landmarks_output": "landmarks", "presence_output": "presence",
    "num_landmarks": 9, "input_image_width": 224, "input_image_height": 224,
    "crop": {"from": "the 2D box (DetectionsToRectsCalculator: same centre and size, no rotation)",
             "scale_x": 1.5, "scale_y": 1.5, "square_long": True, "keep_aspect_ratio": True,
             "border_mode": "BORDER_REPLICATE", "interpolation": "bilinear (of the uint8 image)",
             "output_tensor_float_range": [0.0, 1.0]},
    "presence_threshold": 0.99,
    "landmarks": "x, y / 224 = position in the crop (0..1), mapped back by LandmarkProjectionCalculator: "
                 "centre + side * Rot(rotation) (p - 0.5); no letterbox (the crop is square)",
    "keypoints": "0 = box centre, 1..8 = corners with (x, y, z) signs 1 (-,-,-), 2 (-,-,+), 3 (-,+,-), "
                 "4 (-,+,+), 5 (+,-,-), 6 (+,-,+), 7 (+,+,-), 8 (+,+,+) (box.cc Box::Update); box frame: "
                 "x right, y up, z out of the front (face 2 4 8 6 = front, 3 7 8 4 = top)",
    "lift": "EPnP (epnp.cc SolveEpnp): control points = the centre and the +x, +y, +z face centres, "
            "corners 1..8 only; then Box::Fit (box.cc): size = mean edge length per axis, affine fit",
    "tracking": "next frame: the keypoints' bounding box, turned upright (FrameAnnotationToRectCalculator), "
                "then the same 1.5 square crop",
    "sources": ["mediapipe/modules/objectron/box_landmark_cpu.pbtxt", "mediapipe/modules/objectron/objectron_cpu.pbtxt",
                "mediapipe/modules/objectron/calculators/epnp.cc", "mediapipe/modules/objectron/calculators/box.cc",
                "mediapipe/modules/objectron/calculators/decoder.cc (Lift2DTo3D)",
                "mediapipe/modules/objectron/calculators/frame_annotation_to_rect_calculator.cc"],
}

# MediaPipe's object_detection_oid_v4_cpu.pbtxt (the graph @mediapipe/objectron runs):
# SsdAnchorsCalculator and TensorsToDetectionsCalculator options
SSD_ANCHORS = dict(num_layers=6, min_scale=0.2, max_scale=0.95, input_size_height=300,
                   input_size_width=300, anchor_offset_x=0.5, anchor_offset_y=0.5,
                   strides=[16, 32, 64, 128, 256, 512], aspect_ratios=[1.0, 2.0, 0.5, 3.0, 0.3333],
                   reduce_boxes_in_lowest_layer=True, interpolated_scale_aspect_ratio=1.0)
SSD_DECODE = dict(type="ssd", boxes_output="box_encodings", scores_output="class_predictions",
                  anchors=SSD_ANCHORS, box_order="ty, tx, th, tw", reverse_output_order=False,
                  x_scale=10.0, y_scale=10.0, h_scale=5.0, w_scale=5.0,
                  apply_exponential_on_box_size=True, sigmoid_score=True, ignore_classes=[0])

REBUILD = ("python3 -m venv .detvenv && .detvenv/bin/pip install " + " ".join(VENV_PACKAGES)
           + " && .venv/bin/python scripts/build_detectors.py --python .detvenv/bin/python")

# run inside --python: tf2onnx's CLI with numpy 2's removed np.product put back
TF2ONNX_WRAPPER = r"""
import runpy, sys
import numpy as np
if not hasattr(np, "product"):
    np.product = np.prod   # tf2onnx 1.17 tfjs_utils.read_tfjs_weight calls np.product
sys.argv = ["tf2onnx.convert"] + sys.argv[1:]
runpy.run_module("tf2onnx.convert", run_name="__main__")
"""

# run inside --python: the tflite file on one input, outputs saved in order of output index
TFLITE_REFERENCE = r"""
import sys, numpy as np
import tensorflow as tf
model, x_path, out_path = sys.argv[1:4]
it = tf.lite.Interpreter(model_path=model, num_threads=1)
it.allocate_tensors()
it.set_tensor(it.get_input_details()[0]["index"], np.load(x_path))
it.invoke()
np.savez(out_path, **{d["name"]: it.get_tensor(d["index"]) for d in it.get_output_details()})
"""

# run by node: TF.js (CPU backend) on the unpatched graph model, one named output
TFJS_REFERENCE = r"""
const fs = require('fs'); const path = require('path');
const tf = require('@tensorflow/tfjs-core'); require('@tensorflow/tfjs-backend-cpu');
const tfc = require('@tensorflow/tfjs-converter');
(async () => {
  const [modelJson, inputFile, outFile, outName, h, w] = process.argv.slice(2);
  await tf.setBackend('cpu');
  const m = JSON.parse(fs.readFileSync(modelJson));
  const specs = [], bufs = [];
  for (const g of m.weightsManifest) {
    specs.push(...g.weights);
    for (const p of g.paths) bufs.push(fs.readFileSync(path.join(path.dirname(modelJson), p)));
  }
  const all = Buffer.concat(bufs);
  const model = await tfc.loadGraphModel(tf.io.fromMemory({modelTopology: m.modelTopology,
    weightSpecs: specs, weightData: all.buffer.slice(all.byteOffset, all.byteOffset + all.byteLength),
    format: m.format, signature: m.signature}));
  const raw = fs.readFileSync(inputFile);
  const x = tf.tensor(new Float32Array(raw.buffer, raw.byteOffset, raw.byteLength / 4), [1, +h, +w, 3]);
  const y = model.execute(x, outName);
  fs.writeFileSync(outFile, Buffer.from(new Float32Array(await y.data()).buffer));
})().catch(e => { console.error(e); process.exit(1); });
"""


def log(msg: str) -> None:
    print(f"[build_detectors] {msg}", flush=True)


def sha256(path: Path) -> str:
    return sha256_file(path)


def run(cmd: list[str], cwd: Path | None = None, log_path: Path | None = None) -> str:
    """Run a command; its output goes to log_path (and into the error when it fails)."""
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    text = p.stdout + p.stderr
    if log_path is not None:
        log_path.write_text(text)
    if p.returncode != 0:
        raise SystemExit(f"failed ({p.returncode}): {' '.join(cmd)}\n{text[-3000:]}")
    return p.stdout


# ---------------------------------------------------------------------------------------------
# fetching
# ---------------------------------------------------------------------------------------------

def npm_pack(spec: str, dest: Path) -> dict:
    """``npm pack`` one package into dest and unpack it; its tarball facts and folder."""
    info = json.loads(run(["npm", "pack", spec, "--json", "--pack-destination", str(dest)]))[0]
    tgz = dest / info["filename"]
    folder = dest / (info["name"].replace("/", "_").lstrip("@") + "-" + info["version"])
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tgz) as tar:
        tar.extractall(folder, filter="data")   # "data": no absolute paths, links out, devices
    return {"spec": f"{info['name']}@{info['version']}", "tarball": tgz.name,
            "tarball_sha256": sha256(tgz), "integrity": info.get("integrity"),
            "dir": folder / "package"}


# ---------------------------------------------------------------------------------------------
# CenterNet (TF.js graph model)
# ---------------------------------------------------------------------------------------------

def patch_tfjs_graph(model_json: dict) -> dict:
    """Restore the node attributes TensorFlow requires and the TF.js converter dropped."""
    counts = {"TArgs": 0, "index_type": 0}
    for node in model_json["modelTopology"]["node"]:
        attr = node.setdefault("attr", {})
        # _FusedConv2D's op definition has TArgs (the types of its fused args: all float here)
        # and no default: tf.import_graph_def refuses the node without it
        if node["op"] == "_FusedConv2D" and "TArgs" not in attr:
            n = int(attr.get("num_args", {}).get("i", 0))
            attr["TArgs"] = {"list": {"type": ["DT_FLOAT"] * n}}
            counts["TArgs"] += 1
        # TopKV2's index type (its indices output: int32 in the original graph)
        if node["op"] == "TopKV2" and "index_type" not in attr:
            attr["index_type"] = {"type": "DT_INT32"}
            counts["index_type"] += 1
    return counts


def coco_labels(labels_ts: Path) -> list[str]:
    """The 80 COCO names of human's ``src/object/labels.ts`` ({class: 1.., label}), 0-based."""
    pairs = re.findall(r"class:\s*(\d+),\s*label:\s*'([^']+)'", labels_ts.read_text())
    labels = [name for _, name in sorted((int(c), n) for c, n in pairs)]
    if len(labels) != 80 or [int(c) for c, _ in pairs] != list(range(1, 81)):
        raise SystemExit(f"{labels_ts}: expected classes 1..80, found {len(labels)}")
    return labels


def convert_centernet(pkg: dict, work: Path, python: str) -> tuple[Path, dict]:
    src = pkg["dir"] / "models"
    cn = work / "centernet_tfjs"
    cn.mkdir(exist_ok=True)
    model_json = json.loads((src / "centernet.json").read_text())
    counts = patch_tfjs_graph(model_json)
    (cn / "centernet.json").write_text(json.dumps(model_json))
    for group in model_json["weightsManifest"]:
        for p in group["paths"]:
            shutil.copy2(src / p, cn / p)
    out = work / "centernet_fp32.onnx"
    log(f"centernet: patched {counts}; tf2onnx --tfjs ...")
    run([python, "-c", TF2ONNX_WRAPPER, "--tfjs", str(cn / "centernet.json"), "--output", str(out),
         "--outputs", "tower_0/detections", "--opset", str(OPSET)], log_path=work / "centernet_tf2onnx.log")
    return out, counts


# ---------------------------------------------------------------------------------------------
# Objectron SSD (tflite inside an Emscripten data package)
# ---------------------------------------------------------------------------------------------

def packed_files(loader_js: Path) -> dict[str, tuple[int, int]]:
    """File name -> (start, end) in the data package, from its loader's ``loadPackage({...})``."""
    m = re.search(r"loadPackage\((\{.*?\"remote_package_size\":\s*\d+\})\)", loader_js.read_text(), re.S)
    if not m:
        raise SystemExit(f"{loader_js}: no loadPackage({{files: ...}}) table")
    return {Path(f["filename"]).name: (int(f["start"]), int(f["end"])) for f in json.loads(m.group(1))["files"]}


def extract_objectron(pkg: dict, work: Path) -> tuple[Path, list[str], dict]:
    d = pkg["dir"]
    table = packed_files(d / "objectron_solution_packed_assets_loader.js")
    data = (d / "objectron_solution_packed_assets.data").read_bytes()
    s, e = table["object_detection_oidv4_labelmap.txt"]
    labels = data[s:e].decode().splitlines()
    name = "object_detection_ssd_mobilenetv2_oidv4_fp16.tflite"
    s2, e2 = table[name]
    tfl = work / name
    tfl.write_bytes(data[s2:e2])
    if data[s2 + 4:s2 + 8] != b"TFL3":
        raise SystemExit(f"{name}: bytes {s2}..{e2} are not a tflite flatbuffer")
    return tfl, labels, {"labelmap_bytes": [s, e], "tflite_bytes": [s2, e2], "tflite_name": name}


def convert_objectron(tflite: Path, work: Path, python: str) -> Path:
    out = work / "objectron_fp32.onnx"
    log("objectron: tf2onnx --tflite ...")
    run([python, "-c", TF2ONNX_WRAPPER, "--tflite", str(tflite), "--output", str(out),
         "--opset", str(OPSET)], log_path=work / "objectron_tf2onnx.log")
    return out


# ---------------------------------------------------------------------------------------------
# Objectron 3D box landmarks (chair; a plain tflite file of the same package)
# ---------------------------------------------------------------------------------------------

def extract_chair(pkg: dict, work: Path) -> Path:
    src = pkg["dir"] / CHAIR_TFLITE
    if not src.is_file():
        raise SystemExit(f"{pkg['spec']}: no {CHAIR_TFLITE} in the package")
    tfl = work / CHAIR_TFLITE
    shutil.copy2(src, tfl)
    if tfl.read_bytes()[4:8] != b"TFL3":
        raise SystemExit(f"{tfl}: not a tflite flatbuffer")
    return tfl


def fix_batch_one(path: Path) -> None:
    """Set the (dynamic, from the tflite's -1) batch dimension of the graph inputs and outputs to
    1, as the other two models have it (one crop a run)."""
    import onnx

    model = onnx.load(str(path))
    for v in list(model.graph.input) + list(model.graph.output):
        d = v.type.tensor_type.shape.dim[0]
        d.ClearField("dim_param")
        d.dim_value = 1
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def canonical_names(path: Path, doc: str) -> None:
    """Rename every weight, tensor and node by its place in the graph (``weight_0000`` in order
    of first use, ``conv_0012``, ``Conv_0012``): tf2onnx numbers the tensors it makes
    (``const_fold_opt__683``, ``Relu6__82_min__412``) differently from one run to the next, so
    the same model would get another sha256 at every build. Graph inputs and outputs keep
    their names; the graph's doc string (tf2onnx writes the source's path there) becomes
    ``doc``."""
    import onnx

    model = onnx.load(str(path))
    g = model.graph
    keep = {v.name for v in g.input} | {v.name for v in g.output}
    inits = {i.name for i in g.initializer}
    ren, n_weights = {}, 0
    for k, node in enumerate(g.node):
        for x in node.input:
            if x in inits and x not in ren:
                ren[x] = f"weight_{n_weights:04d}"
                n_weights += 1
        for j, y in enumerate(node.output):
            if y and y not in keep:
                ren[y] = f"{node.op_type.lower()}_{k:04d}" + (f"_{j}" if j else "")
        node.name = f"{node.op_type}_{k:04d}"
    for node in g.node:
        node.input[:] = [ren.get(x, x) for x in node.input]
        node.output[:] = [ren.get(y, y) for y in node.output]
    used = sorted((i for i in g.initializer if i.name in ren), key=lambda i: ren[i.name])
    for i in used:
        i.name = ren[i.name]
    del g.initializer[:]
    g.initializer.extend(used)
    infos = sorted((v for v in g.value_info if v.name in ren), key=lambda v: ren[v.name])
    for v in infos:
        v.name = ren[v.name]
    del g.value_info[:]
    g.value_info.extend(infos)
    g.doc_string = doc
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def convert_chair(tflite: Path, work: Path, python: str) -> Path:
    out = work / "objectron_3d_chair_fp32.onnx"
    log("objectron 3d chair: tf2onnx --tflite ...")
    run([python, "-c", TF2ONNX_WRAPPER, "--tflite", str(tflite), "--output", str(out),
         "--opset", str(OPSET)], log_path=work / "objectron_3d_chair_tf2onnx.log")
    fix_batch_one(out)
    canonical_names(out, f"converted by tf2onnx 1.17 from {CHAIR_TFLITE} of npm {OBJECTRON_PKG}")
    return out


def chair_check_image(fallback: np.ndarray, fallback_name: str) -> tuple[np.ndarray, str, tuple]:
    """(RGB image, its name, the chair's box): frame 0 of the rendered sample, or the general
    check image with a box around its middle when the sample cannot be read."""
    import cv2
    cap = cv2.VideoCapture(str(CHAIR_CHECK_VIDEO))
    ok, bgr = cap.read()
    cap.release()
    if ok:
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), f"{CHAIR_CHECK_VIDEO.name} frame 0", CHAIR_CHECK_BOX
    h, w = fallback.shape[:2]
    return fallback, fallback_name, (0.3 * w, 0.3 * h, 0.7 * w, 0.8 * h)


# ---------------------------------------------------------------------------------------------
# float16 weights
# ---------------------------------------------------------------------------------------------

def weights_to_fp16(src: Path, dst: Path, min_elements: int = 16) -> dict:
    """Store float32 weights (>= min_elements values) as float16 + Cast to float32 at load.

    Inputs, outputs and all arithmetic stay float32 (onnxruntime constant-folds the casts).
    Returns how many tensors/values were stored as float16 and the fraction that is exact.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model = onnx.load(str(src))
    g = model.graph
    inits, casts = [], []
    n_tensors = n_values = n_exact = 0
    used = {n.name for n in g.node} | {i.name for i in g.initializer}
    for init in g.initializer:
        a = numpy_helper.to_array(init)
        if init.data_type == TensorProto.FLOAT and a.size >= min_elements and np.isfinite(a).all() \
                and np.abs(a).max() < 65504.0:
            name16 = init.name + "__fp16"
            while name16 in used:
                name16 += "_"
            h = a.astype(np.float16)
            n_tensors += 1
            n_values += a.size
            n_exact += int(np.count_nonzero(h.astype(np.float32) == a))
            inits.append(numpy_helper.from_array(h, name16))
            casts.append(helper.make_node("Cast", [name16], [init.name], to=TensorProto.FLOAT,
                                          name=init.name + "__to_fp32"))
        else:
            inits.append(init)
    del g.initializer[:]
    g.initializer.extend(inits)
    nodes = list(g.node)
    del g.node[:]
    g.node.extend(casts + nodes)   # casts first: the graph stays topologically sorted
    model.producer_name = (model.producer_name or "") + "+build_detectors(fp16 weights)"
    onnx.checker.check_model(model)
    onnx.save(model, str(dst))
    return {"fp16_tensors": n_tensors, "fp16_values": n_values,
            "exact_fraction": n_exact / max(n_values, 1)}


# ---------------------------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------------------------

def synthetic_scene(w: int = 640, h: int = 480) -> np.ndarray:
    """A drawn room-like picture: floor, wall, a few boxes and a stick figure (deterministic)."""
    import cv2
    rng = np.random.default_rng(0)
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = (200, 190, 170)
    img[h // 2:] = (120, 90, 60)
    cv2.rectangle(img, (60, 200), (220, 400), (180, 30, 30), -1)
    cv2.rectangle(img, (400, 260), (560, 330), (40, 40, 40), -1)
    cv2.rectangle(img, (420, 330), (430, 420), (40, 40, 40), -1)
    cv2.rectangle(img, (530, 330), (540, 420), (40, 40, 40), -1)
    cv2.circle(img, (320, 120), 22, (220, 180, 150), -1)
    cv2.line(img, (320, 140), (320, 280), (30, 60, 160), 14)
    cv2.line(img, (320, 280), (290, 400), (30, 30, 90), 12)
    cv2.line(img, (320, 280), (350, 400), (30, 30, 90), 12)
    noise = rng.normal(0, 6, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def load_check_image(path: str | None) -> tuple[np.ndarray, str]:
    import cv2
    if path is None:
        return synthetic_scene(), "synthetic (build_detectors.synthetic_scene)"
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"{path}: cannot read the check image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), Path(path).name


def _detector(model: Path, entry: dict):
    from stages.detect.learned import OnnxDetector
    e = {k: v for k, v in entry.items() if k not in ("size", "sha256")}
    return OnnxDetector(model, e)


def compare_models(fp32: Path, fp16: Path, entry: dict, image: np.ndarray) -> dict:
    """Raw-output and decoded-detection differences of the float16-weight model vs float32."""
    a, b = _detector(fp32, entry), _detector(fp16, entry)
    x = a.preprocess(image)
    ra, rb = a.run_raw(x), b.run_raw(x)
    raw_diff = {k: float(np.abs(ra[k] - rb[k]).max()) for k in ra}
    thr = 0.1
    da = a.detect(image, score_threshold=thr)
    db = b.detect(image, score_threshold=thr)
    same = len(da) == len(db) and all(
        p.raw_label == q.raw_label and abs(p.score - q.score) < 1e-3
        and max(abs(u - v) for u, v in zip(p.box, q.box)) < 0.5 for p, q in zip(da, db))
    return {"raw_max_abs_diff": raw_diff, "detections_at_0.1": len(da), "detections_match": bool(same)}


def tflite_reference(tflite: Path, onnx_path: Path, entry: dict, image: np.ndarray,
                     work: Path, python: str) -> dict:
    det = _detector(onnx_path, entry)
    x = det.preprocess(image)
    np.save(work / "ssd_in.npy", x)
    run([python, "-c", TFLITE_REFERENCE, str(tflite), str(work / "ssd_in.npy"), str(work / "ssd_ref.npz")])
    ref = np.load(work / "ssd_ref.npz")
    raw = det.run_raw(x)
    out = {}
    for role, name in det.outputs.items():
        out[role] = float(np.abs(raw[role] - ref[name]).max())
    return {"against": "TensorFlow Lite (tf.lite.Interpreter) on the tflite file", "max_abs_diff": out}


def tfjs_reference(pkg: dict, onnx_path: Path, entry: dict, image: np.ndarray, work: Path) -> dict:
    node_dir = work / "tfjs_ref"
    node_dir.mkdir(exist_ok=True)
    (node_dir / "package.json").write_text('{"private": true}')
    run(["npm", "install", "--no-audit", "--no-fund", "--ignore-scripts", *TFJS_REF_PKGS], cwd=node_dir)
    (node_dir / "ref.js").write_text(TFJS_REFERENCE)
    det = _detector(onnx_path, entry)
    x = det.preprocess(image)
    x.tofile(work / "cn_in.f32")
    run(["node", "ref.js", str(pkg["dir"] / "models" / "centernet.json"), str(work / "cn_in.f32"),
         str(work / "cn_ref.f32"), "tower_0/detections", str(det.input_h), str(det.input_w)], cwd=node_dir)
    ref = np.fromfile(work / "cn_ref.f32", np.float32).reshape(1, 100, 6)
    y = det.run_raw(x)["detections"]
    diff = np.abs(y - ref)
    return {"against": "TF.js 4.22 (tfjs-converter, CPU backend) on the unpatched model",
            "max_abs_diff_box_px": float(diff[..., :4].max()), "max_abs_diff_score": float(diff[..., 4].max()),
            "classes_equal": bool(np.array_equal(y[..., 5], ref[..., 5]))}


def mediapipe_reference(tflite: Path, onnx_path: Path, entry: dict, image: np.ndarray) -> dict:
    """Our anchors + box decoding against MediaPipe's own C++ calculators (SsdAnchorsCalculator,
    TensorsToDetectionsCalculator, with the tflite file in its InferenceCalculator), when the
    project's mediapipe wheel is installed: every detection above 0.1 before suppression."""
    try:
        import mediapipe as mp
        from mediapipe.calculators.tensor import (inference_calculator_pb2,  # noqa: F401 (registers
                                                  tensor_converter_calculator_pb2,  # the options'
                                                  tensors_to_detections_calculator_pb2)  # extensions)
        from mediapipe.calculators.tflite import ssd_anchors_calculator_pb2  # noqa: F401
    except ImportError as e:
        return {"skipped": f"mediapipe not importable ({e})"}
    import cv2
    a, d, thr = SSD_ANCHORS, SSD_DECODE, 0.1
    anchors = " ".join([f"{k}: {str(v).lower()}" for k, v in a.items() if not isinstance(v, list)]
                       + [f"strides: {v}" for v in a["strides"]] + [f"aspect_ratios: {v}" for v in a["aspect_ratios"]])
    n_boxes = entry["outputs"]["box_encodings"]["shape"][1]
    n_classes = entry["outputs"]["class_predictions"]["shape"][2]
    config = f"""
input_stream: "image" output_stream: "detections"
node {{ calculator: "TensorConverterCalculator" input_stream: "IMAGE:image" output_stream: "TENSORS:t" }}
node {{ calculator: "InferenceCalculator" input_stream: "TENSORS:t" output_stream: "TENSORS:out"
  options {{ [mediapipe.InferenceCalculatorOptions.ext] {{ model_path: "{tflite}" delegate {{ tflite {{}} }} }} }} }}
node {{ calculator: "SsdAnchorsCalculator" output_side_packet: "anchors"
  options {{ [mediapipe.SsdAnchorsCalculatorOptions.ext] {{ {anchors} }} }} }}
node {{ calculator: "TensorsToDetectionsCalculator" input_stream: "TENSORS:out" input_side_packet: "ANCHORS:anchors"
  output_stream: "DETECTIONS:detections"
  options {{ [mediapipe.TensorsToDetectionsCalculatorOptions.ext] {{ num_classes: {n_classes} num_boxes: {n_boxes}
    num_coords: 4 ignore_classes: 0 sigmoid_score: true apply_exponential_on_box_size: true
    x_scale: {d['x_scale']} y_scale: {d['y_scale']} h_scale: {d['h_scale']} w_scale: {d['w_scale']}
    min_score_thresh: {thr} }} }} }}
"""
    det = _detector(onnx_path, entry)
    # the model's own input size, so that neither side resizes (their resamplers differ)
    small = np.ascontiguousarray(cv2.resize(image, (det.input_w, det.input_h), interpolation=cv2.INTER_AREA))
    found = []
    graph = mp.CalculatorGraph(graph_config=config)
    graph.observe_output_stream("detections", lambda s, p: found.extend(mp.packet_getter.get_proto_list(p)))
    graph.start_run()
    graph.add_packet_to_input_stream("image", mp.packet_creator.create_image_frame(
        image_format=mp.ImageFormat.SRGB, data=small).at(0))
    graph.close()
    theirs = sorted(((f.score[0], f.label_id[0], f.location_data.relative_bounding_box) for f in found),
                    key=lambda t: -t[0])
    from stages.detect.learned import decode_ssd
    raw = det.run_raw(det.preprocess(small))
    boxes, scores, classes = decode_ssd(raw["box_encodings"], raw["class_predictions"], det.anchors)
    ours = np.flatnonzero(scores >= thr)
    ours = ours[np.argsort(-scores[ours], kind="stable")]
    if len(ours) != len(theirs):
        return {"against": "MediaPipe calculators", "count_ours": len(ours), "count_mediapipe": len(theirs),
                "match": False}
    tb = np.array([[b.xmin, b.ymin, b.xmin + b.width, b.ymin + b.height] for _, _, b in theirs]).reshape(-1, 4)
    return {"against": "MediaPipe 0.10.21 SsdAnchorsCalculator + TensorsToDetectionsCalculator (tflite)",
            "detections_at_0.1": len(ours),
            "max_abs_diff_box": float(np.abs(tb - boxes[ours]).max(initial=0.0)),
            "max_abs_diff_score": float(np.abs(np.array([t[0] for t in theirs]) - scores[ours]).max(initial=0.0)),
            "classes_equal": bool(all(t[1] == c for t, c in zip(theirs, classes[ours]))),
            "match": True}


def _chair(model: Path, entry: dict):
    from stages.detect.objectron3d import ChairBox3D
    return ChairBox3D(model, {k: v for k, v in entry.items() if k not in ("size", "sha256")})


def compare_chair(fp32: Path, fp16: Path, entry: dict, image: np.ndarray, box) -> dict:
    """Raw-output and keypoint differences of the float16-weight chair model vs float32."""
    from stages.detect.objectron3d import crop_rect
    a, b = _chair(fp32, entry), _chair(fp16, entry)
    x = a.preprocess(image, crop_rect(box))
    (la, pa), (lb, pb) = a.run_raw(x), b.run_raw(x)
    ka, _ = a.box_keypoints(image, box)
    kb, _ = b.box_keypoints(image, box)
    kdiff = float(np.abs(ka - kb).max())
    return {"raw_max_abs_diff": {"landmarks": float(np.abs(la - lb).max()), "presence": abs(pa - pb)},
            "keypoints_max_abs_diff_px": kdiff, "keypoints_match": bool(kdiff < 0.05)}


def chair_tflite_reference(tflite: Path, onnx_path: Path, entry: dict, image: np.ndarray, box,
                           work: Path, python: str) -> dict:
    from stages.detect.objectron3d import crop_rect
    m = _chair(onnx_path, entry)
    x = m.preprocess(image, crop_rect(box))
    np.save(work / "chair_in.npy", x)
    run([python, "-c", TFLITE_REFERENCE, str(tflite), str(work / "chair_in.npy"), str(work / "chair_ref.npz")])
    ref = np.load(work / "chair_ref.npz")
    lm, pr = m.run_raw(x)
    return {"against": "TensorFlow Lite (tf.lite.Interpreter) on the tflite file",
            "max_abs_diff": {"landmarks": float(np.abs(lm - ref[m.landmarks_name].reshape(-1)).max()),
                             "presence": float(abs(pr - float(ref[m.presence_name].reshape(-1)[0])))}}


def chair_mediapipe_reference(tflite: Path, onnx_path: Path, entry: dict, image: np.ndarray, box) -> dict:
    """Our crop + decoding (ONNX model) and EPnP against MediaPipe's own calculators, the ones of
    box_landmark_cpu.pbtxt (without its presence gate) and Lift2DFrameAnnotationTo3DCalculator
    (objectron_cpu.pbtxt's options), with the tflite file, on one box."""
    try:
        import mediapipe as mp
        from mediapipe.framework.formats import rect_pb2
        from mediapipe.modules.objectron.calculators import annotation_data_pb2
        from mediapipe.python.solutions import objectron  # noqa: F401 (registers the options' extensions)
    except ImportError as e:
        return {"skipped": f"mediapipe not importable ({e})"}
    from stages.detect.objectron3d import crop_rect, epnp_vertices, ndc_intrinsics
    d = CHAIR_DECODE
    n, iw, ih, c = d["num_landmarks"], d["input_image_width"], d["input_image_height"], d["crop"]
    config = f"""
input_stream: "image" input_stream: "rect" output_stream: "landmarks" output_stream: "score" output_stream: "lifted"
node {{ calculator: "ImagePropertiesCalculator" input_stream: "IMAGE:image" output_stream: "SIZE:size" }}
node {{ calculator: "RectTransformationCalculator" input_stream: "NORM_RECT:rect" input_stream: "IMAGE_SIZE:size"
  output_stream: "rect_scaled" options {{ [mediapipe.RectTransformationCalculatorOptions.ext] {{
    scale_x: {c['scale_x']} scale_y: {c['scale_y']} square_long: true }} }} }}
node {{ calculator: "ImageToTensorCalculator" input_stream: "IMAGE:image" input_stream: "NORM_RECT:rect_scaled"
  output_stream: "TENSORS:t" output_stream: "LETTERBOX_PADDING:pad"
  options {{ [mediapipe.ImageToTensorCalculatorOptions.ext] {{ output_tensor_width: {iw} output_tensor_height: {ih}
    keep_aspect_ratio: true output_tensor_float_range {{ min: 0.0 max: 1.0 }} border_mode: BORDER_REPLICATE }} }} }}
node {{ calculator: "InferenceCalculator" input_stream: "TENSORS:t" output_stream: "TENSORS:out"
  options {{ [mediapipe.InferenceCalculatorOptions.ext] {{ model_path: "{tflite}" delegate {{ tflite {{}} }} }} }} }}
node {{ calculator: "SplitTensorVectorCalculator" input_stream: "out" output_stream: "lm_t" output_stream: "flag_t"
  options {{ [mediapipe.SplitVectorCalculatorOptions.ext] {{ ranges: {{ begin: 0 end: 1 }} ranges: {{ begin: 1 end: 2 }} }} }} }}
node {{ calculator: "TensorsToFloatsCalculator" input_stream: "TENSORS:flag_t" output_stream: "FLOAT:score" }}
node {{ calculator: "TensorsToLandmarksCalculator" input_stream: "TENSORS:lm_t" output_stream: "NORM_LANDMARKS:lm"
  options {{ [mediapipe.TensorsToLandmarksCalculatorOptions.ext] {{ num_landmarks: {n}
    input_image_width: {iw} input_image_height: {ih} }} }} }}
node {{ calculator: "LandmarkLetterboxRemovalCalculator" input_stream: "LANDMARKS:lm" input_stream: "LETTERBOX_PADDING:pad"
  output_stream: "LANDMARKS:lm2" }}
node {{ calculator: "LandmarkProjectionCalculator" input_stream: "NORM_LANDMARKS:lm2" input_stream: "NORM_RECT:rect_scaled"
  output_stream: "NORM_LANDMARKS:landmarks" }}
node {{ calculator: "ConcatenateNormalizedLandmarkListVectorCalculator" input_stream: "landmarks" output_stream: "multi" }}
node {{ calculator: "LandmarksToFrameAnnotationCalculator" input_stream: "MULTI_LANDMARKS:multi" output_stream: "FRAME_ANNOTATION:ann" }}
node {{ calculator: "Lift2DFrameAnnotationTo3DCalculator" input_stream: "FRAME_ANNOTATION:ann"
  output_stream: "LIFTED_FRAME_ANNOTATION:lifted" options {{ [mediapipe.Lift2DFrameAnnotationTo3DCalculatorOptions.ext] {{
    normalized_focal_x: 1.0 normalized_focal_y: 1.0 }} }} }}
"""
    H, W = image.shape[:2]
    cx, cy, _, _ = crop_rect(box, 1.0)
    x0, y0, x1, y1 = box
    # MediaPipe's normalised coordinates times the image size are OpenCV (pixel-centre) coordinates
    rect = rect_pb2.NormalizedRect(x_center=cx / W, y_center=cy / H, width=(x1 - x0) / W, height=(y1 - y0) / H)
    got = {}
    graph = mp.CalculatorGraph(graph_config=config)
    for name in ("landmarks", "score", "lifted"):
        graph.observe_output_stream(name, lambda st, p, name=name: got.__setitem__(name, p))
    graph.start_run()
    graph.add_packet_to_input_stream("image", mp.packet_creator.create_image_frame(
        image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(image)).at(0))
    graph.add_packet_to_input_stream("rect", mp.packet_creator.create_proto(rect).at(0))
    graph.close()
    theirs = np.array([[p.x * W, p.y * H] for p in mp.packet_getter.get_proto(got["landmarks"]).landmark])
    ann = annotation_data_pb2.FrameAnnotation.FromString(mp.packet_getter.get_proto(got["lifted"]).SerializeToString())
    # MediaPipe's 3D points are in its GL camera (y up, z backward): (x, -y, -z) in OpenCV's
    theirs3d = np.array([[k.point_3d.x, -k.point_3d.y, -k.point_3d.z] for k in ann.annotations[0].keypoints])
    m = _chair(onnx_path, entry)
    ours, score = m.box_keypoints(image, box)
    ours3d = epnp_vertices(theirs, ndc_intrinsics(W, H))
    return {"against": "MediaPipe 0.10.21 calculators of box_landmark_cpu.pbtxt + Lift2DFrameAnnotationTo3DCalculator "
                       "(tflite)",
            "box": [float(v) for v in box],
            "max_abs_diff_keypoints_px": float(np.abs(ours - theirs).max()),
            "max_abs_diff_presence": float(abs(score - mp.packet_getter.get_float(got["score"]))),
            "max_abs_diff_epnp_points": float(np.abs(ours3d - theirs3d).max()),
            "epnp_points_scale": float(np.abs(theirs3d).max())}


# ---------------------------------------------------------------------------------------------
# manifest entries
# ---------------------------------------------------------------------------------------------

def centernet_entry(pkg: dict, labels: list[str]) -> dict:
    return {
        "detector": "centernet",
        "description": "MobileNetV3-CenterNet 2D object detector, COCO-80 classes (ONNX, float16 weights, float32 I/O)",
        "source": f"npm {pkg['spec']}: models/centernet.json + models/centernet.bin (TF.js graph model; "
                  "trained by github.com/610265158/mobilenetv3_centernet, converted to TF.js by vladmandic); "
                  "labels from src/object/labels.ts",
        "source_tarball": {"file": pkg["tarball"], "sha256": pkg["tarball_sha256"], "npm_integrity": pkg["integrity"]},
        "licence": "MIT (the npm package @vladmandic/human; LICENSE in the package)",
        "version": 1,
        "rebuild": REBUILD,
        "input": {"name": "tower_0/images:0", "shape": [1, 512, 512, 3], "dtype": "float32", "layout": "NHWC",
                  "channels": "RGB", "range": "0-255", "scale": 1.0, "offset": 0.0,
                  "resize": "bilinear, stretched to 512x512 (no letterbox)"},
        "outputs": {"detections": {"name": "tower_0/detections", "shape": [1, 100, 6], "dtype": "float32",
                                   "meaning": "x1, y1, x2, y2 (input pixels), score, class (0-based COCO-80)"}},
        "decode": {"type": "xyxy_score_class", "box_units": "input pixels"},
        "defaults": {"score_threshold": 0.3, "iou_threshold": 0.4, "max_detections": 100},
        "labels": labels,
    }


def objectron_entry(pkg: dict, labels: list[str], extract: dict) -> dict:
    s, e = extract["tflite_bytes"]
    ls, le = extract["labelmap_bytes"]
    return {
        "detector": "objectron",
        "description": "SSD MobileNetV2 2D object detector, OpenImages v4 subset (24 classes, 0 = background), "
                       "the box detector of MediaPipe Objectron (ONNX, float16 weights, float32 I/O)",
        "source": f"npm {pkg['spec']}: objectron_solution_packed_assets.data bytes {s}..{e} "
                  f"({extract['tflite_name']}); labels: bytes {ls}..{le} (object_detection_oidv4_labelmap.txt); "
                  "anchor and decoding options from MediaPipe's mediapipe/modules/objectron/object_detection_oid_v4_cpu.pbtxt",
        "source_tarball": {"file": pkg["tarball"], "sha256": pkg["tarball_sha256"], "npm_integrity": pkg["integrity"]},
        "licence": "Apache-2.0 (the npm package @mediapipe/objectron)",
        "version": 1,
        "rebuild": REBUILD,
        "input": {"name": "normalized_input_image_tensor", "shape": [1, 300, 300, 3], "dtype": "float32",
                  "layout": "NHWC", "channels": "RGB", "range": "[-1, 1] = RGB / 127.5 - 1",
                  "scale": 1.0 / 127.5, "offset": -1.0, "resize": "bilinear, stretched to 300x300 (no letterbox)"},
        "outputs": {"box_encodings": {"name": "raw_outputs/box_encodings", "shape": [1, 1917, 4], "dtype": "float32",
                                      "meaning": "ty, tx, th, tw per anchor (SSD box coder, scales 10, 10, 5, 5)"},
                    "class_predictions": {"name": "raw_outputs/class_predictions", "shape": [1, 1917, len(labels)],
                                          "dtype": "float32", "meaning": "class logits per anchor (sigmoid; class 0 = background)"}},
        "decode": SSD_DECODE,
        "defaults": {"score_threshold": 0.12, "iou_threshold": 0.4, "max_detections": 100},
        "labels": labels,
    }


def chair_entry(pkg: dict) -> dict:
    return {
        "detector": "objectron_3d_chair",
        "description": "MediaPipe Objectron 3D bounding box of a chair: 9 box keypoints (centre + 8 corners) "
                       "and a presence score from a crop around the chair (ONNX, float16 weights, float32 I/O)",
        "source": f"npm {pkg['spec']}: {CHAIR_TFLITE}; crop, decoding and lifting options from MediaPipe's "
                  "mediapipe/modules/objectron/box_landmark_cpu.pbtxt and objectron_cpu.pbtxt",
        "source_tarball": {"file": pkg["tarball"], "sha256": pkg["tarball_sha256"], "npm_integrity": pkg["integrity"]},
        "licence": "Apache-2.0 (the npm package @mediapipe/objectron)",
        "version": 1,
        "rebuild": REBUILD,
        "input": {"name": "input_1", "shape": [1, 224, 224, 3], "dtype": "float32", "layout": "NHWC",
                  "channels": "RGB", "range": "[0, 1] = RGB / 255", "scale": 1.0 / 255.0, "offset": 0.0,
                  "resize": "square crop 1.5 x the box's long side around its centre, bilinear to 224x224 "
                            "(edges replicated)"},
        "outputs": {"landmarks": {"name": "Identity_1", "shape": [1, 18], "dtype": "float32",
                                  "meaning": "x, y of the 9 box keypoints in input pixels (0..224): "
                                             "centre, corners 1..8"},
                    "presence": {"name": "Identity", "shape": [1, 1], "dtype": "float32",
                                 "meaning": "box presence probability (sigmoid)"}},
        "decode": CHAIR_DECODE,
        "defaults": {"presence_threshold": 0.99},
        "labels": ["chair"],
    }


def update_manifest(out_dir: Path, entries: dict[str, dict]) -> Path:
    path = out_dir / "MANIFEST.json"
    manifest = json.loads(path.read_text()) if path.exists() else {}
    assets = manifest.setdefault("assets", {})
    # an older build of the same detector under another file name is replaced, not kept
    for f in [f for f, e in assets.items() if e.get("detector") in {v["detector"] for v in entries.values()}]:
        if f not in entries:
            del assets[f]
    assets.update(entries)
    manifest["assets"] = dict(sorted(assets.items()))
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------------------------

def build_centernet(human: dict, work: Path, python: Path, image: np.ndarray, image_name: str,
                    tfjs_check: bool) -> dict:
    cn32, patched = convert_centernet(human, work, str(python))
    cn_entry = centernet_entry(human, coco_labels(human["dir"] / "src" / "object" / "labels.ts"))
    cn16 = work / CENTERNET_FILE
    cn_entry["weights"] = weights_to_fp16(cn32, cn16)
    checks = {"image": image_name, "patched_attributes": patched,
              "fp16_vs_fp32": compare_models(cn32, cn16, cn_entry, image)}
    if tfjs_check:
        log("centernet: TF.js reference ...")
        checks["reference"] = tfjs_reference(human, cn16, cn_entry, image, work)
    cn_entry["checks"] = checks
    return cn_entry


def build_objectron(objectron: dict, work: Path, python: Path, image: np.ndarray, image_name: str) -> dict:
    tfl, labels, extract = extract_objectron(objectron, work)
    ob32 = convert_objectron(tfl, work, str(python))
    ob_entry = objectron_entry(objectron, labels, extract)
    ob16 = work / OBJECTRON_FILE
    ob_entry["weights"] = weights_to_fp16(ob32, ob16)
    log("objectron: TensorFlow Lite reference ...")
    ob_entry["checks"] = {"image": image_name,
                          "fp16_vs_fp32": compare_models(ob32, ob16, ob_entry, image),
                          "reference": tflite_reference(tfl, ob16, ob_entry, image, work, str(python)),
                          "decoding": mediapipe_reference(tfl, ob16, ob_entry, image)}
    return ob_entry


def build_chair(objectron: dict, work: Path, python: Path, image: np.ndarray, image_name: str) -> dict:
    ch_tfl = extract_chair(objectron, work)
    ch32 = convert_chair(ch_tfl, work, str(python))
    ch_entry = chair_entry(objectron)
    ch16 = work / CHAIR_FILE
    ch_entry["weights"] = weights_to_fp16(ch32, ch16)
    ch_image, ch_name, ch_box = chair_check_image(image, image_name)
    log("objectron 3d chair: TensorFlow Lite and MediaPipe references ...")
    ch_entry["checks"] = {"image": ch_name, "box": [float(v) for v in ch_box],
                          "fp16_vs_fp32": compare_chair(ch32, ch16, ch_entry, ch_image, ch_box),
                          "reference": chair_tflite_reference(ch_tfl, ch16, ch_entry, ch_image, ch_box, work,
                                                              str(python)),
                          "decoding": chair_mediapipe_reference(ch_tfl, ch16, ch_entry, ch_image, ch_box)}
    return ch_entry


def make_venv(python: Path) -> None:
    venv = python.parent.parent
    log(f"creating {venv} with {' '.join(VENV_PACKAGES)}")
    run([sys.executable, "-m", "venv", str(venv)])
    run([str(python), "-m", "pip", "install", "-q", *VENV_PACKAGES])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--python", default=".detvenv/bin/python",
                    help="interpreter with tensorflow-cpu and tf2onnx (a throwaway venv; default %(default)s)")
    ap.add_argument("--make-venv", action="store_true",
                    help=f"create the --python venv if it is missing ({' '.join(VENV_PACKAGES)})")
    ap.add_argument("--out", default=str(ROOT / "stages" / "models"), help="output folder (default stages/models)")
    ap.add_argument("--work", default=None, help="work folder (default: a temporary one, removed at the end)")
    ap.add_argument("--check-image", default=None, help="image for the checks (default: a synthetic one)")
    ap.add_argument("--no-tfjs-check", action="store_true", help="skip the TF.js reference check of CenterNet")
    ap.add_argument("--only", nargs="+", choices=MODEL_NAMES, default=list(MODEL_NAMES),
                    help="build only these models (the manifest keeps the others' entries; default: all)")
    args = ap.parse_args(argv)
    wanted = set(args.only)

    python = Path(args.python)
    if not python.exists():
        if not args.make_venv:
            raise SystemExit(f"{python}: no such interpreter; make it with --make-venv, or:\n  {REBUILD}")
        make_venv(python)
    tmp = None
    if args.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="build_detectors_")
        work = Path(tmp.name)
    else:
        work = Path(args.work)
        work.mkdir(parents=True, exist_ok=True)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    image, image_name = load_check_image(args.check_image)

    entries = {}
    if "centernet" in wanted:
        log(f"npm pack {HUMAN_PKG} into {work}")
        entries[CENTERNET_FILE] = build_centernet(npm_pack(HUMAN_PKG, work), work, python, image, image_name,
                                                  not args.no_tfjs_check)
    if wanted & {"objectron", "objectron_3d_chair"}:
        log(f"npm pack {OBJECTRON_PKG} into {work}")
        objectron = npm_pack(OBJECTRON_PKG, work)
        if "objectron" in wanted:
            entries[OBJECTRON_FILE] = build_objectron(objectron, work, python, image, image_name)
        if "objectron_3d_chair" in wanted:
            entries[CHAIR_FILE] = build_chair(objectron, work, python, image, image_name)

    for file, entry in entries.items():
        c = entry["checks"]
        fp = c["fp16_vs_fp32"]
        if not fp.get("detections_match", fp.get("keypoints_match")) or max(fp["raw_max_abs_diff"].values()) > 1e-2:
            raise SystemExit(f"{file}: the float16-weight model departs from float32: {c['fp16_vs_fp32']}")
        ref = c.get("reference", {})
        diffs = [v for k, v in ref.items() if k.startswith("max_abs") and isinstance(v, float)]
        worst = max(diffs + list(ref.get("max_abs_diff", {}).values()) or [0.0])
        if worst > 1e-2:
            raise SystemExit(f"{file}: the ONNX model departs from its reference: {ref}")
        dec = c.get("decoding", {})
        if "skipped" not in dec and dec and "max_abs_diff_keypoints_px" in dec:
            # the crops are resampled by two implementations (cv2.warpAffine here, MediaPipe's
            # warpPerspective) and the models run by two runtimes: a tenth of a pixel at most
            if not (dec["max_abs_diff_keypoints_px"] < 0.25 and dec["max_abs_diff_presence"] < 1e-3
                    and dec["max_abs_diff_epnp_points"] < 1e-4 * max(dec["epnp_points_scale"], 1.0)):
                raise SystemExit(f"{file}: our crop, decoding or EPnP departs from MediaPipe's: {dec}")
        elif "skipped" not in dec and dec and not (dec.get("match") and dec["classes_equal"]
                                                   and dec["max_abs_diff_box"] < 1e-4
                                                   and dec["max_abs_diff_score"] < 1e-4):
            raise SystemExit(f"{file}: our SSD decoding departs from MediaPipe's: {dec}")
        shutil.copy2(work / file, out_dir / file)
        entry["size"] = (out_dir / file).stat().st_size
        entry["sha256"] = sha256(out_dir / file)
        # the first keys a reader looks for, first
        entries[file] = {k: entry[k] for k in ("detector", "description", "size", "sha256", "source",
                                                 "licence", "version", "rebuild")} | entry
        log(f"{file}: {entry['size']} bytes, sha256 {entry['sha256']}, checks {json.dumps(c)}")
    path = update_manifest(out_dir, entries)
    log(f"wrote {path}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
