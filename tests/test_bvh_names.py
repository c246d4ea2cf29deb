"""BVH import by joint-name heuristics: the tests write their own small BVH files (10 frames) in
the conventions of the common exporters, all from one body with a known pose, and check where the
imported SMPL-22 joints land (metres, z up, left on +x)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scenemi.core import retarget as rt
from scenemi.core.io.joint_names import match_joints, parse_name
from scenemi.core.skeleton import JOINT_INDEX
from scenemi.errors import InputError

T = 10
PELVIS_HEIGHT = 0.95
# one body, y up, x = the body's left, z = its forward, metres, pelvis at the origin
BODY = {
    "pelvis": (0, 0, 0), "spine1": (0, 0.10, 0), "spine2": (0, 0.22, 0), "spine3": (0, 0.34, 0),
    "neck": (0, 0.50, 0), "head": (0, 0.62, 0.02), "head_top": (0, 0.78, 0.02),
    "l_collar": (0.05, 0.44, 0), "l_shoulder": (0.18, 0.45, 0), "l_elbow": (0.45, 0.45, 0),
    "l_wrist": (0.70, 0.45, 0), "l_finger": (0.78, 0.45, 0),
    "l_hip": (0.09, -0.08, 0), "l_knee": (0.09, -0.50, 0), "l_ankle": (0.09, -0.88, 0),
    "l_foot": (0.09, -0.94, 0.13), "l_toe_end": (0.09, -0.94, 0.20),
}
BODY.update({"r" + k[1:]: (-x, y, z) for k, (x, y, z) in list(BODY.items()) if k.startswith("l_")})
BODY = {k: np.array(v, float) for k, v in BODY.items()}
# the pose, ramping over the frames to its last value: the left knee bends 90 deg (the shin
# swings back), the left elbow 90 deg (the forearm swings forward), the body walks forward
KNEE = np.linspace(0, 90, T)
ELBOW = np.linspace(0, 90, T)
WALK = np.linspace(0, 0.18, T)
# y-up body frame -> z-up world: left stays +x, forward becomes -y
A = rt.Y_UP_TO_Z_UP


def truth() -> dict[str, np.ndarray]:
    """(T, 3) world positions (m, z up) of the body's landmarks in the pose."""
    out = {}
    for t in range(T):
        P = {k: v.copy() for k, v in BODY.items()}
        k = np.deg2rad(KNEE[t])
        Rx = np.array([[1, 0, 0], [0, np.cos(k), -np.sin(k)], [0, np.sin(k), np.cos(k)]])
        for n in ("l_ankle", "l_foot", "l_toe_end"):
            P[n] = BODY["l_knee"] + Rx @ (BODY[n] - BODY["l_knee"])
        e = np.deg2rad(-ELBOW[t])
        Ry = np.array([[np.cos(e), 0, np.sin(e)], [0, 1, 0], [-np.sin(e), 0, np.cos(e)]])
        for n in ("l_wrist", "l_finger"):
            P[n] = BODY["l_elbow"] + Ry @ (BODY[n] - BODY["l_elbow"])
        for n, p in P.items():
            out.setdefault(n, []).append(A @ (p + [0, PELVIS_HEIGHT, WALK[t]]))
    return {n: np.array(v) for n, v in out.items()}


TRUTH = truth()


def write_bvh(path, joints, unit_m, up, end_sites=True, floor_root=False):
    """``joints``: (name, landmark, parent name or None), parents first. Each joint sits at its
    landmark; rotations: Xrotation at the left knee, a rotation about the body's vertical at the
    left elbow; the root carries the walk. A leaf gets an End Site at the next landmark below it
    (``end_sites``). ``floor_root``: the root stands on the floor under the pelvis (Unreal)."""
    conv = np.eye(3) if up == "y" else A  # body (y up) -> file axes
    where = {n: BODY[lm] for n, lm, _ in joints}
    parent = {n: p for n, _, p in joints}
    kids = {n: [c for c, _, p in joints if p == n] for n, _, _ in joints}
    root = joints[0][0]
    if floor_root:
        where[root] = np.array([0.0, -PELVIS_HEIGHT, 0.0])
    ends = {"head": "head_top", "l_wrist": "l_finger", "r_wrist": "r_finger", "l_ankle": "l_foot",
            "r_ankle": "r_foot", "l_foot": "l_toe_end", "r_foot": "r_toe_end", "neck": "head"}
    lm_of = {n: lm for n, lm, _ in joints}
    vertical = "Y" if up == "y" else "Z"
    lines = ["HIERARCHY"]
    order = []

    def emit(n, depth):
        ind = "  " * depth
        # the root's place is in its position channels
        off = conv @ (where[n] - where[parent[n]] if parent[n] else np.zeros(3)) / unit_m
        lines.append(f"{ind}{'ROOT' if parent[n] is None else 'JOINT'} {n}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        chans = "Xposition Yposition Zposition " if parent[n] is None else ""
        lines.append(f"{ind}  CHANNELS {6 if parent[n] is None else 3} {chans}Zrotation Xrotation Yrotation")
        order.append(n)
        for c in kids[n]:
            emit(c, depth + 1)
        if not kids[n] and end_sites and lm_of[n] in ends:
            e = conv @ (BODY[ends[lm_of[n]]] - where[n]) / unit_m
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}",
                          f"{ind}  }}"])
        lines.append(f"{ind}}}")

    emit(root, 0)
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1 / 30:.8f}"]
    for t in range(T):
        row = []
        for n in order:
            if parent[n] is None:
                p = conv @ (where[n] + [0, PELVIS_HEIGHT, WALK[t]]) / unit_m
                row += list(p)
            angles = {"X": 0.0, "Y": 0.0, "Z": 0.0}
            if lm_of[n] == "l_knee":
                angles["X"] = KNEE[t]
            if lm_of[n] == "l_elbow":
                angles[vertical] = -ELBOW[t]
            row += [angles["Z"], angles["X"], angles["Y"]]
        lines.append(" ".join(f"{v:.6f}" for v in row))
    path.write_text("\n".join(lines) + "\n")
    return path


def limbs(fmt, spine_parent, leg_parent=None, toe=True):
    """Arm and leg joints of both sides: fmt(side, part) -> name; parts collar, shoulder
    (upper arm), elbow, wrist, hip (thigh), knee, ankle, foot (toe base)."""
    out = []
    for s in ("l", "r"):
        prev = spine_parent
        for part in ("collar", "shoulder", "elbow", "wrist"):
            if fmt(s, part):
                out.append((fmt(s, part), f"{s}_{part}", prev))
                prev = fmt(s, part)
        prev = leg_parent
        for part in ("hip", "knee", "ankle") + (("foot",) if toe else ()):
            out.append((fmt(s, part), f"{s}_{part}", prev))
            prev = fmt(s, part)
    return out


def mixamo(ns="mixamorig:"):
    m = {"collar": "Shoulder", "shoulder": "Arm", "elbow": "ForeArm", "wrist": "Hand", "hip": "UpLeg",
         "knee": "Leg", "ankle": "Foot", "foot": "ToeBase"}
    n = lambda x: ns + x  # noqa: E731
    side = {"l": "Left", "r": "Right"}
    joints = [(n("Hips"), "pelvis", None), (n("Spine"), "spine1", n("Hips")), (n("Spine1"), "spine2", n("Spine")),
              (n("Spine2"), "spine3", n("Spine1")), (n("Neck"), "neck", n("Spine2")), (n("Head"), "head", n("Neck")),
              (n("HeadTop_End"), "head_top", n("Head"))]
    joints += limbs(lambda s, p: n(side[s] + m[p]), n("Spine2"), n("Hips"))
    # a finger and a toe end, which must not be taken for the hand / the toe
    joints += [(n(f"{side[s]}HandIndex1"), f"{s}_finger", n(f"{side[s]}Hand")) for s in "lr"]
    joints += [(n(f"{side[s]}Toe_End"), f"{s}_toe_end", n(f"{side[s]}ToeBase")) for s in "lr"]
    return joints


def biovision(toe_end_site=True):
    m = {"collar": "Collar", "shoulder": "Shoulder", "elbow": "Elbow", "wrist": "Wrist", "hip": "Hip",
         "knee": "Knee", "ankle": "Ankle"}
    side = {"l": "Left", "r": "Right"}
    joints = [("Hips", "pelvis", None), ("Chest", "spine1", "Hips"), ("Chest2", "spine3", "Chest"),
              ("Neck", "neck", "Chest2"), ("Head", "head", "Neck")]
    return joints + limbs(lambda s, p: side[s] + m[p], "Chest2", "Hips", toe=False)


def smpl_names():
    m = {"collar": "Collar", "shoulder": "Shoulder", "elbow": "Elbow", "wrist": "Wrist", "hip": "Hip",
         "knee": "Knee", "ankle": "Ankle", "foot": "Foot"}
    joints = [("Pelvis", "pelvis", None), ("Spine1", "spine1", "Pelvis"), ("Spine2", "spine2", "Spine1"),
              ("Spine3", "spine3", "Spine2"), ("Neck", "neck", "Spine3"), ("Head", "head", "Neck")]
    return joints + limbs(lambda s, p: f"{s.upper()}_{m[p]}", "Spine3", "Pelvis")


def unreal():
    m = {"collar": "clavicle", "shoulder": "upperarm", "elbow": "lowerarm", "wrist": "hand", "hip": "thigh",
         "knee": "calf", "ankle": "foot", "foot": "ball"}
    # UE5: five spine joints between the pelvis and the neck, a root on the floor
    joints = [("root", "pelvis", None), ("pelvis", "pelvis", "root"), ("spine_01", "spine1", "pelvis"),
              ("spine_02", "spine2", "spine_01"), ("spine_03", "spine2", "spine_02"),
              ("spine_04", "spine3", "spine_03"), ("spine_05", "spine3", "spine_04"),
              ("neck_01", "neck", "spine_05"), ("head", "head", "neck_01")]
    return joints + limbs(lambda s, p: f"{m[p]}_{s}", "spine_05", "pelvis")


def biped():
    m = {"collar": "Clavicle", "shoulder": "UpperArm", "elbow": "Forearm", "wrist": "Hand", "hip": "Thigh",
         "knee": "Calf", "ankle": "Foot", "foot": "Toe0"}
    # 3ds Max Biped: a Bip01 root above the pelvis, legs hanging from the Spine
    joints = [("Bip01", "pelvis", None), ("Bip01 Pelvis", "pelvis", "Bip01"), ("Bip01 Spine", "spine1", "Bip01 Pelvis"),
              ("Bip01 Spine1", "spine2", "Bip01 Spine"), ("Bip01 Spine2", "spine3", "Bip01 Spine1"),
              ("Bip01 Neck", "neck", "Bip01 Spine2"), ("Bip01 Head", "head", "Bip01 Neck")]
    return joints + limbs(lambda s, p: f"Bip01 {s.upper()} {m[p]}", "Bip01 Spine2", "Bip01 Spine")


# SMPL joints that sit exactly on a source joint in every style here
EXACT = ["pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "neck", "head",
         "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"]

STYLES = [  # name, joints, unit (m per file unit), up, expected unit name, extra exact joints
    ("mixamo", mixamo(), 0.01, "y", "cm", ["l_foot", "r_foot", "spine1", "spine2", "spine3", "l_collar"]),
    ("mixamo-armature", mixamo("Armature|mixamorig:"), 0.01, "y", "cm", ["l_foot", "l_collar"]),
    ("biovision", biovision(), 0.0254, "y", "inch", ["l_collar", "r_collar"]),
    ("smpl-names", smpl_names(), 1.0, "z", "m", ["l_foot", "r_foot", "spine1", "spine2", "spine3", "l_collar"]),
    ("unreal", unreal(), 0.01, "z", "cm", ["l_foot", "r_foot", "l_collar"]),
    ("biped", biped(), 0.001, "y", "mm", ["l_foot", "spine1", "spine2", "spine3", "l_collar"]),
]


def joint(m, n):
    return m.joints[:, JOINT_INDEX[n]]


@pytest.mark.parametrize("style,joints,unit,up,unit_name,extra", STYLES, ids=[s[0] for s in STYLES])
def test_styles_import_to_the_known_pose(tmp_path, style, joints, unit, up, unit_name, extra):
    p = write_bvh(tmp_path / f"{style}.bvh", joints, unit, up, floor_root=(style == "unreal"))
    m = rt.import_motion(p, ground=False)
    assert len(m) == T and m.fps == 30.0
    assert m.meta["source_unit"] == unit_name and m.meta["source_up"] == up
    assert m.meta["unit_inferred"] and m.meta["up_inferred"]
    for n in EXACT + extra:
        err = np.linalg.norm(joint(m, n) - TRUTH[n], axis=-1).max()
        assert err < 0.01, (n, err)
    # the knee bent 90 deg in the last frame: the ankle straight behind the knee (+y is back),
    # at its height, one shin length away
    knee, ankle = joint(m, "l_knee")[-1], joint(m, "l_ankle")[-1]
    np.testing.assert_allclose(ankle - knee, [0.0, 0.38, 0.0], atol=0.01)
    np.testing.assert_allclose(joint(m, "pelvis")[:, 2], PELVIS_HEIGHT, atol=0.005)
    assert 1.6 < m.skeleton.height() < 1.9
    # left is left: the left hip on +x, the left wrist (forearm forward) in front of the left elbow
    assert (joint(m, "l_hip")[:, 0] > 0.05).all() and (joint(m, "r_hip")[:, 0] < -0.05).all()
    assert joint(m, "l_wrist")[-1, 1] < joint(m, "l_elbow")[-1, 1] - 0.2
    assert json.dumps(m.meta)  # the meta is JSON for the .npz


def test_shoulder_ambiguity_resolved_by_the_chain(tmp_path):
    mx = rt.import_motion(write_bvh(tmp_path / "m.bvh", mixamo(), 0.01, "y"), ground=False).meta
    assert mx["source_skeleton"] == "mixamo"
    assert mx["joint_map"]["l_collar"] == "mixamorig:LeftShoulder"
    assert mx["joint_map"]["l_shoulder"] == "mixamorig:LeftArm"
    assert mx["joint_map"]["l_knee"] == "mixamorig:LeftLeg" and mx["joint_map"]["l_ankle"] == "mixamorig:LeftFoot"
    assert mx["joint_map"]["l_foot"] == "mixamorig:LeftToeBase" and mx["joint_map"]["head"] == "mixamorig:Head"
    bv = rt.import_motion(write_bvh(tmp_path / "b.bvh", biovision(), 0.0254, "y"), ground=False).meta
    assert bv["source_skeleton"] == "biovision"
    assert bv["joint_map"]["l_collar"] == "LeftCollar" and bv["joint_map"]["l_shoulder"] == "LeftShoulder"
    assert bv["joint_map_how"]["l_shoulder"] == "chain"
    # the toe from the ankle's End Site; spine1-3 between Hips, Chest, Chest2 and Neck
    assert bv["joint_map"]["l_foot"] == "LeftAnkle@end" and bv["joint_map_how"]["l_foot"] == "end site"
    assert bv["joint_map_how"]["spine2"] == "interpolated" and set(bv["joint_map"]["spine2"]) <= {"Hips", "Chest", "Chest2", "Neck"}
    sm = rt.import_motion(write_bvh(tmp_path / "s.bvh", smpl_names(), 1.0, "z"), ground=False).meta
    assert sm["joint_map"]["l_ankle"] == "L_Ankle" and sm["joint_map"]["l_foot"] == "L_Foot"
    assert sm["joint_map"]["l_shoulder"] == "L_Shoulder" and sm["joint_map"]["spine3"] == "Spine3"
    # a collarless arm: LeftShoulder-LeftElbow-LeftWrist, the shoulder is the upper arm
    names = ["Hips", "Chest", "Neck", "Head", "LeftShoulder", "LeftElbow", "LeftWrist"]
    match = match_joints(names, [-1, 0, 1, 2, 1, 4, 5])
    assert match.joint_map["l_shoulder"] == {"LeftShoulder": 1.0}
    assert match.how["l_collar"] == "blend"


@pytest.mark.parametrize("name,side,key", [
    ("mixamorig:LeftUpLeg", "l", "upleg"), ("mixamorigRightArm", "r", "arm"), ("mixamorig_Spine1", None, "spine1"),
    ("Armature|mixamorig:LeftShoulder", "l", "shoulder"), ("left_hip", "l", "hip"), ("l_upperleg", "l", "upperleg"),
    ("LeftUpperLeg", "l", "upperleg"), ("Thigh_L", "l", "thigh"), ("upperarm_l", "l", "upperarm"),
    ("Bip01 L Thigh", "l", "thigh"), ("Bip01 R Toe0", "r", "toe0"), ("spine_01", None, "spine1"),
    ("DEF-forearm.R", "r", "forearm"), ("m_avg_L_Knee", "l", "knee"), ("lefthand", "l", "hand"),
    ("Pelvis_X", None, "pelvisx"), ("LeftHandIndex1", "l", "handindex1"),
])
def test_parse_name_variants(name, side, key):
    assert parse_name(name) == (side, key)


def _renamed_left_leg(tmp_path):
    """Mixamo with a left leg named in German: no heuristic knows these."""
    ren = {"mixamorig:LeftUpLeg": "Bein_oben", "mixamorig:LeftLeg": "Knie", "mixamorig:LeftFoot": "Fuss",
           "mixamorig:LeftToeBase": "Zeh", "mixamorig:LeftToe_End": "Zeh_Ende"}
    joints = [(ren.get(n, n), lm, ren.get(p, p)) for n, lm, p in mixamo()]
    return write_bvh(tmp_path / "german.bvh", joints, 0.01, "y")


def test_unknown_skeleton_lists_matched_and_missing(tmp_path):
    p = _renamed_left_leg(tmp_path)
    with pytest.raises(InputError) as e:
        rt.import_motion(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: unknown skeleton: no joint found for l_hip, l_knee, l_ankle")
    assert "matched: pelvis=mixamorig:Hips" in msg and "r_knee=mixamorig:RightLeg" in msg
    assert "missing: l_hip, l_knee, l_ankle, l_foot" in msg and "mapping" in msg


def test_mapping_file_and_dict(tmp_path):
    p = _renamed_left_leg(tmp_path)
    pins = {"Bein_oben": "l_hip", "Knie": "l_knee", "Fuss": "l_ankle", "Zeh": "l_foot"}
    f = tmp_path / "map.json"
    f.write_text(json.dumps({**pins, "up": "y", "unit_m": 0.01}))
    m = rt.import_motion(p, ground=False, mapping=f)
    assert m.meta["joint_map"]["l_knee"] == "Knie" and m.meta["joint_map_how"]["l_knee"] == "mapping"
    assert m.meta["joint_map_file"] == str(f) and not m.meta["unit_inferred"] and not m.meta["up_inferred"]
    for n in EXACT + ["l_foot"]:
        assert np.linalg.norm(joint(m, n) - TRUTH[n], axis=-1).max() < 0.01, n
    m2 = rt.import_motion(p, ground=False, mapping=pins)  # a dict; unit and up inferred
    np.testing.assert_allclose(m2.joints, m.joints, atol=1e-9)
    # a pin overrides the heuristics: here the (wrong) upper arm as the collar
    m3 = rt.import_motion(p, ground=False, mapping={**pins, "mixamorig:LeftArm": "l_collar"})
    assert m3.meta["joint_map"]["l_collar"] == "mixamorig:LeftArm"
    with pytest.raises(InputError, match="'Nope', which is not a joint of this file"):
        rt.import_motion(p, mapping={"Nope": "l_hip"})
    with pytest.raises(InputError, match="is not an SMPL joint"):
        rt.import_motion(p, mapping={"Knie": "left_knee"})
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(InputError, match="bad.json: the joint mapping is not valid JSON"):
        rt.import_motion(p, mapping=tmp_path / "bad.json")


def test_overrides_and_synthesized_toes(tmp_path):
    # no toe joint and no End Site: the toe base rides on the ankle, forward (-y) and down
    p = write_bvh(tmp_path / "bv.bvh", biovision(), 0.0254, "y", end_sites=False)
    m = rt.import_motion(p, ground=False)
    assert m.meta["joint_map_how"]["l_foot"] == "synthesized"
    d = (joint(m, "r_foot") - joint(m, "r_ankle"))[0]
    assert d[1] < -0.1 and d[2] < -0.03
    # explicit unit and up win over the inference (and a wrong unit shows)
    m2 = rt.import_motion(p, ground=False, unit_m=0.0254, up="y")
    np.testing.assert_allclose(m2.joints, m.joints, atol=1e-9)
    m3 = rt.import_motion(p, ground=False, unit_m=0.01)
    assert m3.skeleton.height() < 1.0
    with pytest.raises(InputError, match="up must be 'y' or 'z'"):
        rt.import_motion(p, up="x")
    (tmp_path / "x.npz").write_bytes(b"")
    with pytest.raises(InputError, match="apply to .bvh files only"):
        rt.import_motion(tmp_path / "x.npz", mapping={})


def test_grounded_import(tmp_path):
    m = rt.import_motion(write_bvh(tmp_path / "u.bvh", unreal(), 0.01, "z", floor_root=True))
    assert abs(m.meta["floor_shift_m"]) < 0.1
    assert joint(m, "r_foot")[:, 2].min() < 0.1


def test_maya_style_offsets_use_the_frames(fixtures, tmp_path):
    # the Bandai offsets lie along each bone's own x axis (no standing rest pose): renamed so the
    # fixed Bandai map does not apply, the heuristics take up axis, unit and spine from the frames
    # and agree with the fixed map wherever both name the same joint
    src = fixtures / "mocap" / "bandai_walk_excerpt.bvh"
    p = tmp_path / "renamed.bvh"
    p.write_text(src.read_text().replace("Hips", "Pelvis"))
    m = rt.import_motion(p, ground=False)
    ref = rt.import_motion(src, ground=False)
    assert m.meta["reference_pose"] == "frames" and m.meta["source_unit"] == "cm" and m.meta["source_up"] == "y"
    same = [JOINT_INDEX[n] for n in JOINT_INDEX if n != "spine1"]  # the fixed map puts spine1 on Spine itself
    assert np.abs(m.joints[:, same] - ref.joints[:, same]).max() < 0.01
