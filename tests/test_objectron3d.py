"""stages.detect.objectron3d: Objectron's 3D chair box, decoded, lifted and turned into a yaw prior.

The crop and decoding are checked on a tiny ONNX model built here with ``onnx.helper``: it has
the shipped model's input/output signature and returns known keypoints (and, as its presence
score, the mean of its input, so the test sees what the crop fed it). The lifting and the yaw
are checked on the projections of known boxes; the shipped model is only loaded and run once
on the rendered sample chair.
"""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from helpers import REPO, load_script
from scenemi.errors import InputError
from stages.detect import objectron3d as o3
from stages.detect.objectron3d import (ChairBox3D, crop_image, crop_matrix, crop_rect, decode_landmarks,
                                       epnp_vertices, fit_upright, keypoints_rect, lift_box, yaw_prior)

ENTRY = {
    "detector": "objectron_3d_chair",
    "input": {"name": "input_1", "shape": [1, 224, 224, 3], "scale": 1.0 / 255.0, "offset": 0.0},
    "outputs": {"landmarks": {"name": "Identity_1", "shape": [1, 18]},
                "presence": {"name": "Identity", "shape": [1, 1]}},
    "decode": {"type": "objectron_box_landmarks", "num_landmarks": 9,
               "crop": {"scale_x": 1.5, "scale_y": 1.5, "square_long": True}, "presence_threshold": 0.99},
}
# known raw outputs: the 9 keypoints in input pixels (0..224)
RAW = np.array([[112, 112], [60, 150], [40, 200], [62, 30], [41, 70], [170, 148], [190, 205], [168, 28],
                [192, 72]], np.float32)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """input_1 [1, 224, 224, 3] -> Identity_1 = RAW (+ 0 * mean), Identity = mean(input)."""
    nodes = [
        helper.make_node("ReduceMean", ["input_1"], ["m"], axes=[1, 2, 3], keepdims=0),     # (1,)
        helper.make_node("Reshape", ["m", "shape11"], ["Identity"]),                        # (1, 1)
        helper.make_node("Mul", ["Identity", "zero"], ["m0"]),
        helper.make_node("Add", ["m0", "raw"], ["Identity_1"]),                            # (1, 18)
    ]
    inits = [numpy_helper.from_array(np.array([1, 1], np.int64), "shape11"),
             numpy_helper.from_array(np.zeros((1, 1), np.float32), "zero"),
             numpy_helper.from_array(RAW.reshape(1, 18), "raw")]
    graph = helper.make_graph(
        nodes, "tiny_chair", [helper.make_tensor_value_info("input_1", TensorProto.FLOAT, [1, 224, 224, 3])],
        [helper.make_tensor_value_info("Identity_1", TensorProto.FLOAT, [1, 18]),
         helper.make_tensor_value_info("Identity", TensorProto.FLOAT, [1, 1])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = tmp_path_factory.mktemp("tiny") / "chair.onnx"
    onnx.save(model, str(path))
    return path


# ---- crop and decoding ------------------------------------------------------------------------

def test_decoder_returns_the_known_keypoints(tiny_model):
    m = ChairBox3D(tiny_model, ENTRY)
    img = np.full((360, 640, 3), 51, np.uint8)
    box = (100.0, 50.0, 180.0, 170.0)              # 80 x 120 px: a 180 px square crop
    kp, score = m.box_keypoints(img, box)
    centre = np.array([139.5, 109.5])              # the box's centre in pixel-centre coordinates
    assert kp.shape == (9, 2)
    np.testing.assert_allclose(kp, centre + 180.0 * (RAW / 224.0 - 0.5), atol=1e-4)
    np.testing.assert_allclose(kp[0], centre, atol=1e-4)         # raw (112, 112): the crop's middle
    # the crop is 51 / 255 everywhere (onnxruntime's float32 ReduceMean over 150528 values: 1e-4)
    assert score == pytest.approx(0.2, abs=1e-3)
    assert crop_rect(box) == (139.5, 109.5, 180.0, 0.0)


def test_crop_feeds_the_model_the_box_and_replicates_edges(tiny_model):
    m = ChairBox3D(tiny_model, ENTRY)
    img = np.zeros((360, 640, 3), np.uint8)
    img[50:170, 100:180] = 255                     # the box itself white: 80 x 120 of a 180 x 180 crop
    _, score = m.box_keypoints(img, (100, 50, 180, 170))
    assert score == pytest.approx(80 * 120 / 180 ** 2, abs=0.01)
    # a box in the corner: what lies beyond the image is its edge pixels repeated, not black
    img = np.full((100, 100, 3), 200, np.uint8)
    _, score = m.box_keypoints(img, (0, 0, 40, 40))
    assert score == pytest.approx(200 / 255, abs=1e-3)


def test_crop_and_decode_are_one_mapping_also_turned():
    """A crop pixel shows the image point that decoding its coordinates gives (rotated crops too):
    an image whose values are its own pixel coordinates is cropped, and compared."""
    H, W = 300, 400
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.stack([xs, ys, np.zeros_like(xs)], -1)
    for rect in [(200.0, 150.0, 120.0, 0.0), (180.5, 140.0, 100.0, math.radians(25.0))]:
        crop = crop_image(img, rect)
        q = np.array([[0.0, 0.0], [10.0, 200.0], [223.0, 17.0], [111.0, 112.0]])
        got = crop[q[:, 1].astype(int), q[:, 0].astype(int), :2]
        np.testing.assert_allclose(got, decode_landmarks(np.r_[q.ravel(), np.zeros(10)], rect)[:4], atol=0.02)
        M = crop_matrix(rect)
        np.testing.assert_allclose(q @ M[:, :2].T + M[:, 2], got, atol=0.02)


def test_next_pass_crop_stands_the_box_upright():
    # a box whose vertical edges lean 20 degrees clockwise on the image
    up = np.array([math.sin(math.radians(20)), -math.cos(math.radians(20))])
    kp = np.zeros((9, 2))
    kp[o3.BOTTOM] = [[100, 200], [110, 210], [160, 200], [170, 210]]
    kp[o3.TOP] = kp[o3.BOTTOM] + 80 * up
    kp[0] = kp[1:].mean(0)
    cx, cy, side, rot = keypoints_rect(kp)
    assert math.degrees(rot) == pytest.approx(20.0, abs=1e-6)
    lo, hi = kp.min(0), kp.max(0)
    assert (cx, cy) == pytest.approx(tuple((lo + hi) / 2))
    assert side == pytest.approx(1.5 * max(hi - lo))


def test_model_file_errors_name_the_file(tiny_model, tmp_path):
    with pytest.raises(InputError, match="missing"):
        ChairBox3D(tmp_path / "nope.onnx", ENTRY)
    with pytest.raises(InputError, match="sha256"):
        ChairBox3D(tiny_model, {**ENTRY, "size": tiny_model.stat().st_size, "sha256": "0" * 64})
    with pytest.raises(InputError, match="lacks the tensors"):
        ChairBox3D(tiny_model, {**ENTRY, "outputs": {"landmarks": {"name": "x"}, "presence": {"name": "Identity"}}})


# ---- lifting -----------------------------------------------------------------------------------

def look_at(eye, target) -> np.ndarray:
    """cam2world of an OpenCV camera at ``eye`` looking at ``target`` (world z up, no roll)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, np.cross(z, x), z, eye
    return M


K = np.array([[554.26, 0.0, 319.5], [0.0, 554.26, 179.5], [0.0, 0.0, 1.0]])
C2W = look_at(np.array([0.5, -5.6, 2.0]), np.array([0.8, 0.0, 0.5]))


def chair_keypoints(yaw_deg: float, size=(0.44, 0.58, 0.82), at=(1.15, -0.85), c2w=C2W, k=K) -> np.ndarray:
    """The 9 keypoints of a chair's box (catalogue frame: width x, front +y, up z; pose Rz(yaw) +
    (x, y, 0)) in MediaPipe's order: centre, then corners with (x, y, z) box signs where the box's
    y is up (the catalogue's z) and its z is the front (the catalogue's +y), its x the catalogue's -x."""
    w, d, h = size
    s = o3.BOX_SIGNS
    obj = np.stack([-s[:, 0] * w / 2, s[:, 2] * d / 2, (1 + s[:, 1]) * h / 2], 1)
    c, sn = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    Pw = obj @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]).T + np.array([at[0], at[1], 0.0])
    w2c = np.linalg.inv(c2w)
    Pc = Pw @ w2c[:3, :3].T + w2c[:3, 3]
    uv = Pc @ k.T
    return uv[:, :2] / uv[:, 2:3]


def rotation_angle_deg(A, B) -> float:
    return math.degrees(math.acos(np.clip((np.trace(A.T @ B) - 1) / 2, -1.0, 1.0)))


def test_lift_recovers_a_known_box_up_to_scale():
    rng = np.random.default_rng(3)
    for _ in range(5):
        # a box in front of the camera: random rotation, size and distance
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        a, b, c, d = q
        R = np.array([[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                      [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
                      [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d]])
        size = rng.uniform(0.3, 1.0, 3)
        t = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(3.0, 6.0)])
        P = o3.box_points(R, t, size)
        uv = P @ K.T
        kp = uv[:, :2] / uv[:, 2:3]
        # MediaPipe's EPnP alone: the true points up to scale
        E = epnp_vertices(kp, K)
        np.testing.assert_allclose(E / np.linalg.norm(E[0]), P / np.linalg.norm(t), atol=1e-6)
        R2, t2, s2 = lift_box(kp, K)
        assert rotation_angle_deg(R, R2) < 0.1
        np.testing.assert_allclose(t2, t / np.linalg.norm(t), atol=1e-6)
        np.testing.assert_allclose(s2, size / np.linalg.norm(t), rtol=1e-4)
        # 1 px of noise: the rotation within a few degrees, the yaw within 2
        R3, _, _ = lift_box(kp + rng.normal(0, 1.0, kp.shape), K)
        assert rotation_angle_deg(R, R3) < 5.0


def test_lift_of_a_projected_chair_box_gives_its_yaw():
    for yaw in (160.0, 30.0, -75.0):
        R, t, size = lift_box(chair_keypoints(yaw), K)
        got, tilt = o3.world_yaw(R, C2W)
        assert abs(o3._wrap_deg(got - yaw)) < 2.0 and tilt < 1.0
        # up to scale: the box's proportions (width, height, depth along its x, y, z) are the chair's
        np.testing.assert_allclose(size / size[1], np.array([0.44, 0.82, 0.58]) / 0.82, rtol=1e-4)


def test_yaw_prior_returns_the_world_yaw():
    rng = np.random.default_rng(0)
    for yaw in (160.0, 0.0, 45.0, -100.0, 95.0):
        kp = chair_keypoints(yaw)
        got, conf = yaw_prior(kp, K, C2W)
        assert abs(o3._wrap_deg(got - yaw)) < 0.1 and conf > 0.9
        got, conf = yaw_prior(kp + rng.normal(0, 1.5, kp.shape), K, C2W)
        assert abs(o3._wrap_deg(got - yaw)) < 2.0 and conf > 0.3
    # another camera: the yaw is the world's, not the camera's
    c2w = look_at(np.array([-3.4, -3.6, 2.6]), np.array([0.3, 0.5, 0.4]))
    got, _ = yaw_prior(chair_keypoints(200.0, at=(0.35, 1.35), c2w=c2w), K, c2w)
    assert abs(o3._wrap_deg(got - 200.0)) < 0.1
    # the presence score lowers the confidence (MediaPipe keeps boxes from 0.99)
    f = fit_upright(chair_keypoints(160.0), K, C2W, score=0.9)
    assert f.confidence == 0.0 and abs(o3._wrap_deg(f.yaw_deg - 160.0)) < 0.1
    assert f.size / f.size[2] == pytest.approx(np.array([0.44, 0.58, 0.82]) / 0.82, rel=1e-3)


def test_yaw_prior_rejects_what_is_not_a_box_in_front():
    with pytest.raises(ValueError):
        yaw_prior(np.zeros((8, 2)), K, C2W)
    with pytest.raises(ValueError):
        yaw_prior(chair_keypoints(10.0), K, np.eye(2))


# ---- the build script's entry and the shipped model ---------------------------------------------

def test_build_script_entry_has_the_signature_used_here():
    build = load_script("scripts/build_detectors.py")
    e = build.chair_entry({"spec": "@mediapipe/objectron@0", "tarball": "x.tgz", "tarball_sha256": "0",
                           "integrity": None})
    assert e["input"]["name"] == ENTRY["input"]["name"] and e["input"]["shape"] == ENTRY["input"]["shape"]
    assert e["input"]["scale"] == pytest.approx(1 / 255) and e["input"]["offset"] == 0.0
    assert {r: o["name"] for r, o in e["outputs"].items()} == {r: o["name"] for r, o in ENTRY["outputs"].items()}
    assert e["decode"]["crop"]["scale_x"] == 1.5 and e["decode"]["crop"]["square_long"]
    assert e["licence"].startswith("Apache-2.0") and e["source"].startswith("npm ")


def test_shipped_model_on_the_rendered_sample_chair():
    """The shipped model (size and sha256 checked against MANIFEST.json) has the tiny model's
    signature, and on frame 0 of samples/scene/scene_room.mp4 finds the chair's yaw (160 deg in
    the world; 2.7 deg off when built)."""
    m = ChairBox3D()
    ins = {i.name: i.shape for i in m.session.get_inputs()}
    outs = {o.name: o.shape for o in m.session.get_outputs()}
    assert ins == {"input_1": [1, 224, 224, 3]} and outs == {"Identity_1": [1, 18], "Identity": [1, 1]}
    cap = cv2.VideoCapture(str(REPO / "samples" / "scene" / "scene_room.mp4"))
    ok, bgr = cap.read()
    cap.release()
    assert ok
    cam = json.loads((REPO / "samples" / "ground_truth" / "scene_room.camera.json").read_text())
    kp, score = m.box_keypoints(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), (398, 190, 461, 263))
    yaw, conf = yaw_prior(kp, np.array(cam["K"]), np.array(cam["cam2world"]), score=score)
    assert score > 0.99 and abs(o3._wrap_deg(yaw - 160.0)) < 10.0 and conf > 0.2
