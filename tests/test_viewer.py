"""The evaluate stage's viewer page (stages/viewer.py) and animated scene glb (stages/gltf_export.py).

The glb is parsed here by hand: the joint world positions from the node TRS we wrote (through the
y-up root) must be ``motion.joints``; the skin must follow BodyModel.pose. The page runs in headless
Chromium (Debian's ``chromium``) and in Blender where they are installed, and is skipped, saying so,
where they are not.
"""
import base64
import json
import re
import shutil
import struct
import subprocess

import numpy as np
import pytest
import trimesh

from scenemi.core import rotations as rot
from scenemi.core.body import BodyModel
from scenemi.core.motion import Motion
from scenemi.core.skeleton import ANKLE_HEIGHT, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton
from scenemi.errors import InputError
from stages.assemble import scene_glb
from stages.gltf_export import Z_UP_TO_Y_UP, read_scene_parts, write_scene_motion_glb
from stages.viewer import write_viewer

T, FPS = 20, 30.0
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BLENDER = shutil.which("blender")


def standing_motion(x0=0.0) -> Motion:
    """Upright, facing +y and walking 1 m along it, the left arm raised (to see mirroring)."""
    R = np.tile(np.eye(3), (T, NUM_JOINTS, 1, 1))
    R[:, 0] = rot.axis_angle_to_matrix(np.array([0, 0, np.pi])) @ rot.axis_angle_to_matrix(np.array([np.pi / 2, 0, 0]))
    R[:, JOINT_INDEX["l_shoulder"]] = rot.axis_angle_to_matrix(np.array([0, 0, np.deg2rad(80)]))
    sk = Skeleton.default()
    h = -sk.rest_joints()[:, 1].min() + ANKLE_HEIGHT                 # soles on z = 0
    transl = np.c_[np.full(T, x0), np.linspace(0, 1, T), np.full(T, h)]
    return Motion(R, transl, sk, fps=FPS)


def random_motion() -> Motion:
    """Every joint rotating, a subject skeleton other than the body asset's: a real FK check."""
    rng = np.random.default_rng(0)
    aa = rng.normal(0, 0.35, (T, NUM_JOINTS, 3))
    aa[:, 0] += [np.pi / 2, 0, 0]
    transl = np.c_[np.linspace(0, 1, T), np.sin(np.linspace(0, 3, T)), np.full(T, 0.95)]
    sk = Skeleton(Skeleton.default().offsets * 1.07)
    return Motion(rot.axis_angle_to_matrix(aa), transl, sk, fps=FPS)


@pytest.fixture
def scene_files(tmp_path):
    """A table on a floor slab, as scene.ply (one mesh) and scene.glb (named nodes), as assemble writes."""
    table = trimesh.creation.box((0.8, 0.6, 0.75), trimesh.transformations.translation_matrix((1.5, 0.5, 0.375)))
    floor = trimesh.creation.box((6, 6, 0.2), trimesh.transformations.translation_matrix((0, 0, -0.1)))
    trimesh.util.concatenate([table, floor]).export(tmp_path / "scene.ply")
    t = table.copy()
    t.visual.face_colors = [70, 150, 90, 255]   # green: the pixel checks look for the orange and blue bodies
    (tmp_path / "scene.glb").write_bytes(scene_glb([("table_0", t), ("floor", floor)]))   # y up, as assemble writes
    return tmp_path / "scene.ply", tmp_path / "scene.glb"


# ---------------------------------------------------------------------------------- glb

def read_glb(path):
    data = path.read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    assert (magic, version, total) == (0x46546C67, 2, len(data))
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A
    gltf = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942
    return gltf, data[28 + jlen:28 + jlen + blen]


def accessor(gltf, binary, i):
    a = gltf["accessors"][i]
    v = gltf["bufferViews"][a["bufferView"]]
    dt = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[a["componentType"]]
    n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a["type"]]
    arr = np.frombuffer(binary, dt, a["count"] * n, v["byteOffset"])
    assert v["byteOffset"] + arr.nbytes <= v["byteOffset"] + v["byteLength"] <= len(binary)
    return arr.reshape(a["count"], n) if n > 1 else arr


def world_matrices(gltf, binary, frame):
    """Every node's world matrix (glTF space) at ``frame``, from the node TRS and the animation."""
    trs = {i: [np.array(n.get("translation", [0, 0, 0]), float), np.array(n.get("rotation", [0, 0, 0, 1]), float)]
           for i, n in enumerate(gltf["nodes"])}
    anim = gltf["animations"][0]
    for ch in anim["channels"]:
        out = accessor(gltf, binary, anim["samplers"][ch["sampler"]]["output"])
        trs[ch["target"]["node"]][0 if ch["target"]["path"] == "translation" else 1] = out[frame].astype(float)
    world = {}

    def walk(i, parent):
        t, (x, y, z, w) = trs[i]
        L = np.eye(4)
        L[:3, :3] = rot.quaternion_to_matrix(np.array([w, x, y, z]))
        L[:3, 3] = t
        world[i] = parent @ L
        for c in gltf["nodes"][i].get("children", []):
            walk(c, world[i])

    for r in gltf["scenes"][gltf["scene"]]["nodes"]:
        walk(r, np.eye(4))
    return world


@pytest.mark.parametrize("which", ["glb", "ply"])
def test_glb_animation_matches_the_motion(scene_files, tmp_path, which):
    ply, glb = scene_files
    m = random_motion()
    out = tmp_path / "scene_motion.glb"
    rec = write_scene_motion_glb(out, glb if which == "glb" else ply, m, name="refined")
    assert rec["frames"] == T and rec["channels"] == NUM_JOINTS + 1
    gltf, binary = read_glb(out)
    names = [n["name"] for n in gltf["nodes"]]
    assert set(rec["scene_parts"]) == ({"table_0", "floor"} if which == "glb" else {"scene"})
    assert set(rec["scene_parts"]) <= set(names) and set(JOINT_NAMES) <= set(names)

    # one animation: pelvis translation + 22 rotations, key times = frame / fps
    anim = gltf["animations"][0]
    assert len(anim["channels"]) == 23 and len(anim["samplers"]) == 23
    paths = sorted(c["target"]["path"] for c in anim["channels"])
    assert paths.count("rotation") == 22 and paths.count("translation") == 1
    for s in anim["samplers"]:
        times = accessor(gltf, binary, s["input"])
        np.testing.assert_allclose(times, np.arange(T) / FPS, atol=1e-6)
        assert gltf["accessors"][s["input"]]["max"][0] == pytest.approx((T - 1) / FPS, abs=1e-6)
        assert len(accessor(gltf, binary, s["output"])) == T
    # the skin: 22 joints in SMPL order and hierarchy
    skin = gltf["skins"][0]
    joints = skin["joints"]
    assert [gltf["nodes"][j]["name"] for j in joints] == list(JOINT_NAMES)
    for j in range(1, NUM_JOINTS):
        assert joints[j] in gltf["nodes"][joints[PARENTS[j]]]["children"]

    body = BodyModel.load()
    prim = next(mm for mm in gltf["meshes"] if mm["name"] == "refined_body")["primitives"][0]
    V = accessor(gltf, binary, prim["attributes"]["POSITION"]).astype(float)
    J = accessor(gltf, binary, prim["attributes"]["JOINTS_0"])
    Wt = accessor(gltf, binary, prim["attributes"]["WEIGHTS_0"]).astype(float)
    np.testing.assert_allclose(Wt.sum(1), 1, atol=1e-5)
    ibm = accessor(gltf, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1).astype(float)
    for k in (0, 7, T - 1):
        world = world_matrices(gltf, binary, k)
        P = np.array([world[j][:3, 3] for j in joints])
        # glTF y up back to our z up: p_z = C^T p_y with C the -90 deg x rotation
        np.testing.assert_allclose(P @ Z_UP_TO_Y_UP, m.joints[k], atol=1e-3)
        np.testing.assert_allclose(P, m.joints[k] @ Z_UP_TO_Y_UP.T, atol=1e-3)   # y = z_world
        # linear blend skinning with our inverse bind matrices follows BodyModel.pose (the subject
        # T-pose bind differs from the asset's rigging by a few mm where bone lengths differ)
        JM = np.array([world[j] for j in joints]) @ ibm
        Vh = np.c_[V, np.ones(len(V))]
        X = sum(Wt[:, c:c + 1] * np.einsum("vij,vj->vi", JM[J[:, c]], Vh)[:, :3] for c in range(4))
        ref = body.pose(m.local_rotmats[k], m.transl[k], m.skeleton)
        err = np.linalg.norm(X @ Z_UP_TO_Y_UP - ref, axis=1)
        assert err.mean() < 0.005 and err.max() < 0.04

    # trimesh reads the file back as a scene with every part and the body
    s = trimesh.load(out)
    assert isinstance(s, trimesh.Scene)
    assert set(rec["scene_parts"]) | {"refined_body"} <= set(s.geometry)


def test_scene_parts_keep_names_and_colours(scene_files):
    ply, glb = scene_files
    parts = {p.name: p for p in read_scene_parts(glb)}
    assert set(parts) == {"table_0", "floor"}
    assert parts["table_0"].rgba[:3] == (70, 150, 90) and parts["floor"].rgba[:3] == (200, 200, 200)
    assert parts["table_0"].vertices[:, 2].max() == pytest.approx(0.75)   # back in z up
    assert [p.name for p in read_scene_parts(ply)] == ["scene"]


def test_scene_glb_is_y_up_and_reads_back_z_up(scene_files):
    """The glb is y up as glTF requires (the table's 0.75 m height along +y, read raw); both
    readers give it back in z up, at the coordinates scene.ply holds."""
    from scenemi.core.scene import load_scene

    ply, glb = scene_files
    raw = trimesh.load(glb)
    tf, gname = raw.graph["table_0"]
    Vy = trimesh.transform_points(raw.geometry[gname].vertices, tf)
    assert Vy[:, 1].min() == pytest.approx(0.0, abs=1e-6) and Vy[:, 1].max() == pytest.approx(0.75, abs=1e-6)
    assert np.ptp(Vy[:, 1]) == pytest.approx(0.75, abs=1e-6)        # the height is along y
    assert Vy[:, 2].max() == pytest.approx(-0.2, abs=1e-6)          # world y in [0.2, 0.8] -> glTF z = -y
    assert raw.graph.transforms.parents["table_0"] == "scenemi_world"
    parts = {p.name: p for p in read_scene_parts(glb)}
    ref = trimesh.load(ply, force="mesh", process=False)
    V = np.concatenate([parts["table_0"].vertices, parts["floor"].vertices])
    np.testing.assert_allclose(V, ref.vertices, atol=1e-6)
    q = np.array([[1.5, 0.5, 0.3], [1.5, 0.5, 1.0], [0.0, 0.0, -0.1], [0.0, 0.0, 0.5]])
    np.testing.assert_allclose(load_scene(glb).sdf(q), load_scene(ply).sdf(q), atol=1e-6)
    assert load_scene(glb).sdf(q[:1])[0] < 0 and load_scene(glb).sdf(q[1:2])[0] > 0


def test_bad_inputs_say_which_file(tmp_path):
    with pytest.raises(InputError, match="no such scene mesh"):
        write_scene_motion_glb(tmp_path / "a.glb", tmp_path / "missing.ply", standing_motion())
    (tmp_path / "junk.ply").write_text("not a mesh")
    with pytest.raises(InputError, match="junk.ply"):
        write_viewer(tmp_path / "v.html", tmp_path / "junk.ply", {"raw": standing_motion()})
    with pytest.raises(InputError, match="no motions"):
        write_viewer(tmp_path / "v.html", None, {})
    assert not (tmp_path / "a.glb").exists() and not (tmp_path / "v.html").exists()


BLENDER_SCRIPT = r'''
import json, sys
import bpy
glb, out = sys.argv[sys.argv.index("--") + 1:]
try:
    import numpy
except ImportError:                     # Blender's glTF importer needs numpy in Blender's Python
    json.dump({"skip": "Blender's Python has no numpy (Debian: apt-get install python3-numpy)"}, open(out, "w"))
    sys.exit(0)
if not hasattr(numpy, "bool"):          # Blender 3.4's importer still says np.bool (gone in numpy 1.24)
    numpy.bool = bool
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps = 30       # the importer turns key times into frames at the scene's rate
bpy.ops.import_scene.gltf(filepath=glb)
arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
res = {"objects": {o.name: o.type for o in bpy.context.scene.objects},
       "action": arm.animation_data.action.name if arm.animation_data and arm.animation_data.action else None}
for f in (0, 7, 19):
    bpy.context.scene.frame_set(f)
    bpy.context.view_layer.update()
    res[f] = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
json.dump(res, open(out, "w"))
'''


@pytest.mark.skipif(BLENDER is None, reason="no blender on the PATH")
def test_blender_imports_the_glb_as_an_animated_armature(scene_files, tmp_path):
    m = random_motion()
    write_scene_motion_glb(tmp_path / "sm.glb", scene_files[1], m)
    (tmp_path / "s.py").write_text(BLENDER_SCRIPT)
    subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(tmp_path / "s.py"), "--",
                    str(tmp_path / "sm.glb"), str(tmp_path / "out.json")], check=True, capture_output=True, timeout=120)
    res = json.loads((tmp_path / "out.json").read_text())
    if "skip" in res:
        pytest.skip(res["skip"])
    assert res["objects"]["refined"] == "ARMATURE" and res["objects"]["refined_body"] == "MESH"
    assert res["objects"]["table_0"] == "MESH" and res["action"]
    for f in ("0", "7", "19"):   # Blender's world is z up like ours: its importer undoes our root rotation
        P = np.array([res[f][n] for n in JOINT_NAMES])
        np.testing.assert_allclose(P, m.joints[int(f)], atol=1e-3)


BLENDER_SCENE_SCRIPT = r'''
import json, sys
import bpy
glb, out = sys.argv[sys.argv.index("--") + 1:]
try:
    import numpy
except ImportError:
    json.dump({"skip": "Blender's Python has no numpy (Debian: apt-get install python3-numpy)"}, open(out, "w"))
    sys.exit(0)
if not hasattr(numpy, "bool"):
    numpy.bool = bool
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=glb)
bpy.context.view_layer.update()
res = {o.name: [list(o.matrix_world @ v.co) for v in o.data.vertices]
       for o in bpy.context.scene.objects if o.type == "MESH"}
json.dump(res, open(out, "w"))
'''


@pytest.mark.skipif(BLENDER is None, reason="no blender on the PATH")
def test_blender_imports_scene_glb_upright(scene_files, tmp_path):
    """assemble's scene.glb in Blender (z up): the table stands on the floor, 0.75 m tall along z."""
    (tmp_path / "s.py").write_text(BLENDER_SCENE_SCRIPT)
    subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(tmp_path / "s.py"), "--",
                    str(scene_files[1]), str(tmp_path / "out.json")], check=True, capture_output=True, timeout=120)
    res = json.loads((tmp_path / "out.json").read_text())
    if "skip" in res:
        pytest.skip(res["skip"])
    V = np.array(res["table_0"])
    np.testing.assert_allclose([V.min(0), V.max(0)], [[1.1, 0.2, 0.0], [1.9, 0.8, 0.75]], atol=1e-5)
    assert np.array(res["floor"])[:, 2].max() == pytest.approx(0.0, abs=1e-5)


# ---------------------------------------------------------------------------------- viewer page

def page_data(html_text):
    blob = re.search(r'<script id="viewer-data" type="application/json">(.*?)</script>', html_text, re.S).group(1)
    return json.loads(blob)


def test_viewer_page_is_self_contained_and_carries_the_motions(scene_files, tmp_path):
    refined, raw = standing_motion(), standing_motion(0.6)
    out = tmp_path / "viewer.html"
    rec = write_viewer(out, scene_files[0], {"refined": refined, "raw": raw}, title="tiny <room>")
    text = out.read_text()
    assert rec["frames"] == T and rec["motions"] == ["refined", "raw"] and rec["bytes"] == len(text.encode())
    assert rec["bytes"] < 5e6 and rec["scene_faces"] > 0
    # no network: nothing fetched, no external script, style, image or font
    assert not re.search(r"https?://|<script[^>]+src=|<link|<img|@import|fetch\(|XMLHttpRequest", text)
    assert "<title>tiny &lt;room&gt;</title>" in text
    d = page_data(text)
    assert d["nFrames"] == T and [m["name"] for m in d["motions"]] == ["refined", "raw"]
    J = np.frombuffer(base64.b64decode(d["motions"][1]["joints"]), "<f4").reshape(T, NUM_JOINTS, 3)
    np.testing.assert_allclose(J, raw.joints, atol=1e-6)
    # the floor's triangles are grey and lie at z = 0; the slab's sides and bottom are dropped
    V = np.frombuffer(base64.b64decode(d["scene"]["v"]), "<f4").reshape(-1, 3)
    F = np.frombuffer(base64.b64decode(d["scene"]["f"]), "<u4").reshape(-1, 3)
    fl = np.frombuffer(base64.b64decode(d["scene"]["floor"]), np.uint8).astype(bool)
    assert fl.any() and (~fl).any() and np.abs(V[F[fl]][..., 2]).max() < 1e-3 and V[:, 2].min() > -1e-3


def test_viewer_decimates_a_big_scene(tmp_path):
    ball = trimesh.creation.icosphere(subdivisions=6, radius=0.5)
    ball.apply_translation((1, 1, 0.5))
    ball.export(tmp_path / "ball.ply")
    rec = write_viewer(tmp_path / "v.html", tmp_path / "ball.ply", {"raw": standing_motion()})
    assert rec["scene_source_faces"] == len(ball.faces) > 80000
    assert rec["scene_faces"] <= 9000


def chromium(url, tmp_path, *args):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
           "--disable-extensions", "--mute-audio", "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}",
           "--virtual-time-budget=3000", *args, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on the PATH (Debian: apt-get install chromium)")
def test_viewer_draws_and_reacts_in_headless_chromium(scene_files, tmp_path):
    import cv2

    out = tmp_path / "viewer.html"
    write_viewer(out, scene_files[1], {"refined": standing_motion(), "raw": standing_motion(0.6)}, title="tiny")
    # scripted: first draw, slider to frame 10, hide "raw", play 0.5 s
    r = chromium(out.as_uri() + "#test=1&frame=10&hide=raw", tmp_path, "--dump-dom")
    m = re.search(r'<pre id="viewer-state"[^>]*>(.*?)</pre>', r.stdout, re.S)
    assert m, r.stderr[-2000:]
    assert 'data-test-done="1"' in r.stdout
    st = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    s0, s1, s2, s3 = st["steps"]
    assert s0["loaded"] and s0["nFrames"] == T and s0["frame"] == 0 and s0["drawnTriangles"] > 1000
    assert s1["frame"] == 10 and s1["draws"] > s0["draws"]
    assert [x["visible"] for x in s2["motions"]] == [True, False] and 0 < s2["drawnTriangles"] < s1["drawnTriangles"]
    assert set(s2["screenJoints"]) == {"refined"}
    assert s3["playing"] and s3["draws"] > s2["draws"] and s3["frame"] != 10
    # upright and not mirrored: the camera opens in front of the person, so on screen (y down) the
    # head is above the pelvis above the ankles, and their left shoulder is on the viewer's right
    P = np.array(s0["screenJoints"]["refined"], float)
    assert P[JOINT_INDEX["head"], 1] < P[0, 1] < P[JOINT_INDEX["l_ankle"], 1]
    assert P[JOINT_INDEX["l_shoulder"], 0] > P[JOINT_INDEX["r_shoulder"], 0]
    assert P[JOINT_INDEX["l_wrist"], 1] < P[JOINT_INDEX["head"], 1]                 # the raised left arm

    png = tmp_path / "viewer.png"
    chromium(out.as_uri() + "#frame=10", tmp_path, f"--screenshot={png}", "--window-size=1000,700")
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (700, 1000)
    b, g, rr = (img[..., c].astype(int) for c in range(3))
    assert ((rr - b > 60) & (rr > 120)).sum() > 2000     # the orange "refined" body
    assert ((b - rr > 50) & (b > 110)).sum() > 2000      # the blue "raw" body
