"""Mocap import on the committed excerpts (see fixtures/mocap/README.md for sources)."""
import json

import numpy as np
import pytest

from scenemi.core import retarget as rt
from scenemi.core.body import BodyModel
from scenemi.errors import InputError
from scenemi.core.io.asf_amc import asf_amc_global, read_amc, read_asf
from scenemi.core.io.bvh import bvh_global, read_bvh
from scenemi.core.motion import load_motion, save_motion
from scenemi.core.skeleton import JOINT_INDEX, JOINT_NAMES

SHARED = ["l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle",
          "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"]
# the source joint that stands for each shared SMPL joint, per source skeleton
SOURCE_OF = {kind: {n: m[n] for n in SHARED} for kind, m in rt.SOURCE_MAPS.items()}


def source_positions_bvh(path, kind):
    bvh = read_bvh(path)
    pos, _ = bvh_global(bvh)
    if kind == "cmu":
        pos = pos[1:]  # the rest-pose frame the importer drops
    return bvh.names, pos * rt.BVH_UNITS[kind] @ rt.Y_UP_TO_Z_UP.T, bvh.fps


def source_positions_asf(amc, asf):
    a = read_asf(asf)
    names, _, pos = asf_amc_global(a, read_amc(amc, a))
    return names, pos @ rt.Y_UP_TO_Z_UP.T, 120.0


def shared_error(motion, names, pos, src_fps, kind):
    step = int(round(src_fps / motion.fps))
    src = pos[::step][: len(motion)] + [0.0, 0.0, motion.meta["floor_shift_m"]]
    idx = {n: i for i, n in enumerate(names)}
    err = [np.linalg.norm(motion.joints[:, JOINT_INDEX[n]] - src[:, idx[SOURCE_OF[kind][n]]], axis=-1).max()
           for n in SHARED]
    return max(err)


def planted_frames(J, fps=30.0):
    """Frames where at least one foot (toe joint) stands still."""
    v = np.linalg.norm(np.diff(J[:, [10, 11], :2], axis=0), axis=-1).min(-1) * fps
    return np.where(v < 0.3)[0] + 1


@pytest.fixture(scope="module")
def body():
    return BodyModel.load()


CASES = [
    ("bvh", "bandai_walk_excerpt.bvh", None, "bandai"),
    ("bvh", "cmu_01_01_excerpt.bvh", None, "cmu"),
    ("asf", "hdm05_bd_squat1Reps_001_120_excerpt.amc", "hdm05_bd.asf", "asf"),
]


@pytest.mark.parametrize("fmt,name,asf,kind", CASES)
def test_retarget_keeps_shared_joints_height_and_floor(fixtures, body, fmt, name, asf, kind):
    d = fixtures / "mocap"
    if fmt == "bvh":
        motion = rt.import_motion(d / name)
        names, pos, fps = source_positions_bvh(d / name, kind)
    else:
        motion = rt.import_motion(d / name, asf=d / asf)
        names, pos, fps = source_positions_asf(d / name, d / asf)
    assert motion.fps == 30.0 and motion.meta["source_skeleton"] == kind
    expected = len(pos) if abs(fps - 30) < 0.03 else int((len(pos) - 1) / fps * 30 + 1e-6) + 1
    assert len(motion) == expected
    assert shared_error(motion, names, pos, fps, kind) < 0.03
    assert 1.4 < motion.skeleton.height() < 2.0
    J = motion.joints
    # z is up: the head is above the pelvis above the feet, in every frame
    assert (J[:, JOINT_INDEX["head"], 2] > J[:, 0, 2]).all() and (J[:, 0, 2] > J[:, 10, 2]).all()
    # frames with a planted foot: the body surface's soles within 3 cm of the floor z = 0
    st = planted_frames(J)
    assert len(st) > 10
    V = body.pose(motion.local_rotmats[st], motion.transl[st], motion.skeleton)
    assert np.abs(V[..., 2].min(-1)).max() < 0.03
    assert abs(motion.meta["floor_shift_m"]) < 0.05  # shoes and marker placement: a few cm


def test_not_mirrored(fixtures):
    # right-handed and upright: the toes point where left x up says forward is
    m = rt.import_motion(fixtures / "mocap" / "cmu_01_01_excerpt.bvh")
    J = m.joints
    left = J[:, JOINT_INDEX["l_hip"]] - J[:, JOINT_INDEX["r_hip"]]
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    toes = J[:, JOINT_INDEX["l_foot"]] - J[:, JOINT_INDEX["l_ankle"]]
    assert ((toes * fwd).sum(-1) > 0).mean() > 0.9
    # and the rest skeleton agrees: SMPL's left is +x in the canonical frame
    assert m.skeleton.rest_joints()[JOINT_INDEX["l_hip"], 0] > 0


def test_bvh_npz_bvh_npz_round_trip_below_1mm(fixtures, tmp_path):
    m0 = rt.import_motion(fixtures / "mocap" / "bandai_walk_excerpt.bvh")
    rt.export_motion(tmp_path / "a.npz", m0)
    m1 = load_motion(tmp_path / "a.npz")
    rt.export_motion(tmp_path / "b.bvh", m1)
    m2 = rt.import_motion(tmp_path / "b.bvh")
    assert m2.meta["source_skeleton"] == "smpl22"
    rt.export_motion(tmp_path / "c.npz", m2)
    m3 = load_motion(tmp_path / "c.npz")
    for m in (m1, m2, m3):
        assert np.abs(m.joints - m0.joints).max() < 1e-3
    # the exported BVH is a standard one: y up, root with 6 channels, 3 on the others
    bvh = read_bvh(tmp_path / "b.bvh")
    assert sorted(bvh.names) == sorted(JOINT_NAMES) and bvh.names[0] == "pelvis"
    assert len(bvh.channels[0]) == 6 and all(len(c) == 3 for c in bvh.channels[1:])
    pos, _ = bvh_global(bvh)
    assert pos[:, JOINT_INDEX["head"], 1].min() > pos[:, JOINT_INDEX["l_ankle"], 1].max()


def test_npz_has_every_key_and_meta(fixtures, tmp_path):
    m = rt.import_motion(fixtures / "mocap" / "cmu_01_01_excerpt.bvh")
    save_motion(tmp_path / "m.npz", m)
    z = np.load(tmp_path / "m.npz")
    T = len(m)
    shapes = {"transl": (T, 3), "global_orient": (T, 3), "body_pose": (T, 21, 3), "joints": (T, 22, 3),
              "shape": (7,), "fps": (), "valid": (T,), "offsets": (22, 3)}
    for k, s in shapes.items():
        assert z[k].shape == s, k
    meta = json.loads(str(z["meta"]))
    assert meta["frame"] == "world" and meta["units"] == "m" and meta["fps"] == 30.0
    assert meta["source"] == "cmu_01_01_excerpt.bvh" and meta["source_skeleton"] == "cmu"


def test_unknown_skeleton_and_bad_files(fixtures, tmp_path):
    text = (fixtures / "mocap" / "bandai_walk_excerpt.bvh").read_text()
    bad = tmp_path / "renamed.bvh"
    bad.write_text(text.replace("Hips", "Pelvis_X"))
    with pytest.raises(InputError, match="renamed.bvh: unknown skeleton"):
        rt.import_motion(bad)
    with pytest.raises(InputError, match="needs its skeleton"):
        rt.import_motion(fixtures / "mocap" / "hdm05_bd_squat1Reps_001_120_excerpt.amc")
    (tmp_path / "x.fbx").write_text("")
    with pytest.raises(InputError, match="unknown motion format"):
        rt.import_motion(tmp_path / "x.fbx")
    with pytest.raises(InputError, match="no such file"):
        rt.import_motion(tmp_path / "missing.bvh")


def test_bad_npz(tmp_path):
    p = tmp_path / "bad.npz"
    np.savez(p, transl=np.zeros((4, 3)), global_orient=np.zeros((4, 3)), body_pose=np.full((4, 21, 3), np.nan))
    with pytest.raises(InputError, match="bad.npz: 'body_pose' contains NaN"):
        load_motion(p)
    np.savez(p, transl=np.zeros((4, 3)))
    with pytest.raises(InputError, match="missing keys"):
        load_motion(p)
    p.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable"):
        load_motion(p)
    np.savez(p, transl=np.zeros((4, 3)), global_orient=np.zeros((4, 3)), body_pose=np.zeros((4, 21, 3)),
             meta=np.array(json.dumps({"units": "cm"})))
    with pytest.raises(InputError, match="metres"):
        load_motion(p)
