"""BVH parser, forward kinematics and writer (raw file level)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenemi.errors import InputError
from scenemi.core.io import bvh as bvh_mod
from scenemi.core.io.bvh import bvh_global, end_site_positions, local_transforms, read_bvh, write_bvh
from scenemi.core.rotations import axis_angle_to_matrix

FIX = Path(__file__).parent / "fixtures" / "mocap"
BANDAI = FIX / "bandai_walk_excerpt.bvh"
CMU = FIX / "cmu_01_01_excerpt.bvh"
CMU_UNIT_M = 0.0254 / 0.45  # Acclaim units of the cgspeed conversion


# ---------------------------------------------------------------- real files


def test_bandai_structure_and_lengths():
    b = read_bvh(BANDAI)
    assert len(b.names) == 22 and b.names[:2] == ["joint_Root", "Hips"]
    assert b.parents[0] == -1 and all(p < j for j, p in enumerate(b.parents))
    assert b.motion.shape == (40, 22 * 6) and b.motion.dtype == np.float64
    assert b.fps == pytest.approx(30.0, rel=1e-4)
    # position channels on every joint
    assert all(ch[:3] == ["Xposition", "Yposition", "Zposition"] for ch in b.channels)
    assert all(ch[3:] == ["Zrotation", "Xrotation", "Yrotation"] for ch in b.channels)
    assert set(b.end_sites) == {b.names.index(n) for n in ("Head", "Hand_L", "Hand_R", "Toes_L", "Toes_R")}
    pos, rot = bvh_global(b)
    assert pos.shape == (40, 22, 3) and rot.shape == (40, 22, 3, 3)
    i = b.names.index
    thigh = np.linalg.norm(pos[:, i("LowerLeg_L")] - pos[:, i("UpperLeg_L")], axis=-1)
    shin = np.linalg.norm(pos[:, i("Foot_L")] - pos[:, i("LowerLeg_L")], axis=-1)
    np.testing.assert_allclose(thigh, 39.08, atol=0.1)  # centimetres
    np.testing.assert_allclose(shin, 40.99, atol=0.1)
    # y up: head above hips above the feet
    y = pos[..., 1]
    assert (y[:, i("Head")] > y[:, i("Hips")] + 30).all()
    assert (y[:, i("Hips")] > y[:, i("Foot_L")] + 50).all()
    # rotations are proper
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)


def test_position_channels_replace_offsets():
    b = read_bvh(BANDAI)
    trans, _ = local_transforms(b)
    j = b.names.index("Hips")
    sl = b.channel_slices()[j]
    np.testing.assert_array_equal(trans[:, j], b.motion[:, sl.start:sl.start + 3])
    assert not np.allclose(trans[:, j], b.offsets[j])  # the Hips offset is the rest pose only


def test_cmu_structure_and_units():
    b = read_bvh(CMU)
    assert len(b.names) == 31 and b.names[0] == "Hips"
    assert b.channels[0] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
    assert all(ch == ["Zrotation", "Yrotation", "Xrotation"] for ch in b.channels[1:])
    assert b.motion.shape == (120, 6 + 30 * 3)
    assert b.fps == pytest.approx(120.0, rel=1e-4)
    femur = np.linalg.norm(b.offsets[b.names.index("LeftLeg")])
    assert femur == pytest.approx(7.158, abs=1e-2)  # file units
    assert 0.35 < femur * CMU_UNIT_M < 0.5  # metres
    pos, rot = bvh_global(b)
    ends = end_site_positions(b, pos, rot)
    assert len(ends) == 7 and all(v.shape == (120, 3) for v in ends.values())
    head_top = ends[b.names.index("Head")][:, 1]
    feet = pos[:, [b.names.index("LeftToeBase"), b.names.index("RightToeBase")], 1].min(-1)
    assert ((head_top - feet) * CMU_UNIT_M > 1.4).all()
    # a joint's end site rides on its bone: its distance to the joint never changes
    d = np.linalg.norm(ends[b.names.index("Head")] - pos[:, b.names.index("Head")], axis=-1)
    np.testing.assert_allclose(d, np.linalg.norm(b.end_sites[b.names.index("Head")]), atol=1e-9)


def test_fk_matches_a_direct_loop():
    b = read_bvh(CMU)
    pos, rot = bvh_global(b)
    t = 37
    from scipy.spatial.transform import Rotation

    P, G = {}, {}
    for j, p in enumerate(b.parents):
        vals = b.motion[t, b.channel_slices()[j]]
        rch = [(c[0], v) for c, v in zip(b.channels[j], vals) if c.endswith("rotation")]
        L = Rotation.from_euler("".join(a for a, _ in rch), [v for _, v in rch], degrees=True).as_matrix()
        off = vals[:3] if j == 0 else b.offsets[j]
        if p < 0:
            P[j], G[j] = off, L
        else:
            P[j], G[j] = P[p] + G[p] @ off, G[p] @ L
    np.testing.assert_allclose(pos[t], np.array([P[j] for j in range(len(P))]), atol=1e-9)
    np.testing.assert_allclose(rot[t], np.array([G[j] for j in range(len(G))]), atol=1e-12)


# ---------------------------------------------------------------- writing


def _fk(parents, offsets, root_pos, R):
    T, J = R.shape[:2]
    P, G = np.zeros((T, J, 3)), np.zeros((T, J, 3, 3))
    done: set[int] = set()
    while len(done) < J:
        for j, p in enumerate(parents):
            if j in done or (p >= 0 and p not in done):
                continue
            if p < 0:
                P[:, j], G[:, j] = root_pos, R[:, j]
            else:
                P[:, j] = P[:, p] + G[:, p] @ offsets[j]
                G[:, j] = G[:, p] @ R[:, j]
            done.add(j)
    return P, G


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "ZYX", "YZX"])
def test_write_round_trip_random(tmp_path, order):
    rng = np.random.default_rng(7)
    names = ["pelvis", "spine", "head", "l_leg", "l_foot", "r_arm"]
    parents = [-1, 0, 1, 0, 3, 1]  # not depth first: r_arm comes after l_foot
    offsets = rng.normal(size=(6, 3)) * 20
    T = 9
    R = axis_angle_to_matrix(rng.normal(size=(T, 6, 3)) * 1.2)
    root = rng.normal(size=(T, 3)) * 100
    out = tmp_path / "rt.bvh"
    write_bvh(out, names, parents, offsets, root, R, 1 / 30, order=order, end_sites={2: [0, 5.0, 0]})
    b = read_bvh(out)
    assert sorted(b.names) == sorted(names) and b.num_frames == T and b.fps == pytest.approx(30)
    assert b.channels[0] == ["Xposition", "Yposition", "Zposition"] + [f"{a}rotation" for a in order]
    pos, rot = bvh_global(b)
    ref_p, ref_g = _fk(parents, offsets, root, R)
    idx = [b.names.index(n) for n in names]
    assert np.abs(pos[:, idx] - ref_p).max() < 1e-4
    assert np.abs(rot[:, idx] - ref_g).max() < 1e-5
    ends = b.end_sites
    np.testing.assert_allclose(ends[b.names.index("head")], [0, 5, 0])
    assert set(ends) == {b.names.index(n) for n in ("head", "l_foot", "r_arm")}


def test_write_round_trip_of_a_real_file(tmp_path):
    b = read_bvh(CMU)
    pos, rot = bvh_global(b)
    trans, L = local_transforms(b)
    out = tmp_path / "cmu_copy.bvh"
    write_bvh(out, b.names, b.parents, b.offsets, trans[:, 0], L, b.frame_time, order="ZYX",
              end_sites=b.end_sites)
    c = read_bvh(out)
    assert c.names == b.names and c.parents == b.parents
    p2, r2 = bvh_global(c)
    assert np.abs(p2 - pos).max() < 1e-4
    e1, e2 = end_site_positions(b, pos, rot), end_site_positions(c, p2, r2)
    assert max(np.abs(e1[k] - e2[k]).max() for k in e1) < 1e-4


def test_write_rejects_nan_and_leaves_no_file(tmp_path):
    R = np.broadcast_to(np.eye(3), (4, 2, 3, 3)).copy()
    R[2, 1, 0, 0] = np.nan
    out = tmp_path / "bad.bvh"
    with pytest.raises(InputError, match="bad.bvh: local_rotmats contains NaN"):
        write_bvh(out, ["a", "b"], [-1, 0], np.ones((2, 3)), np.zeros((4, 3)), R, 1 / 30)
    with pytest.raises(InputError, match="not rotation matrices"):
        write_bvh(out, ["a", "b"], [-1, 0], np.ones((2, 3)), np.zeros((4, 3)), 2 * np.ones((4, 2, 3, 3)), 1 / 30)
    with pytest.raises(InputError, match="exactly one root"):
        write_bvh(out, ["a", "b"], [-1, -1], np.ones((2, 3)), np.zeros((4, 3)), np.broadcast_to(np.eye(3), R.shape), 1 / 30)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    def half_then_fail(self, text, *a, **k):
        with open(self, "w") as f:
            f.write(text[: len(text) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_text", half_then_fail)
    R = np.broadcast_to(np.eye(3), (3, 2, 3, 3))
    with pytest.raises(OSError, match="disk full"):
        write_bvh(tmp_path / "x.bvh", ["a", "b"], [-1, 0], np.ones((2, 3)), np.zeros((3, 3)), R, 0.01)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- bad input


def _lines(p=CMU):
    return p.read_text().splitlines()


def _motion_start(lines):
    return next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION") + 3


def _write(tmp_path, lines, name="broken.bvh"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _err(path, *fragments):
    with pytest.raises(InputError) as e:
        read_bvh(path)
    msg = str(e.value)
    assert msg.startswith(str(path) + ": ") or str(path) in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_missing_and_not_bvh(tmp_path):
    _err(tmp_path / "nope.bvh", "file not found")
    p = tmp_path / "notes.bvh"
    p.write_text("hello world\n")
    _err(p, "not a BVH file")
    p.write_text("")
    _err(p, "empty file")
    _err(_write(tmp_path, _lines()[:50], "cut_header.bvh"), "no MOTION")


def test_truncated_frames(tmp_path):
    lines = _lines()
    s = _motion_start(lines)
    _err(_write(tmp_path, lines[: s + 100]), "truncated", "Frames: 120", "100 frame lines")
    cut = lines[:]
    cut[-1] = cut[-1][: len(cut[-1]) // 2]
    _err(_write(tmp_path, cut), f"line {len(cut)}: expected 96 values, found", "cut short")
    _err(_write(tmp_path, lines + [lines[-1]]), "Frames: 120", "121 frame lines")


def test_wrong_value_count(tmp_path):
    lines = _lines()
    s = _motion_start(lines)
    lines[s + 10] = " ".join(lines[s + 10].split()[:-2])
    _err(_write(tmp_path, lines), f"line {s + 11}: expected 96 values, found 94")


@pytest.mark.parametrize("bad,problem", [("abc", "cannot parse number 'abc'"), ("nan", "NaN/inf"),
                                         ("-inf", "NaN/inf")])
def test_bad_numbers(tmp_path, bad, problem):
    lines = _lines()
    s = _motion_start(lines)
    v = lines[s + 3].split()
    v[7] = bad
    lines[s + 3] = " ".join(v)
    _err(_write(tmp_path, lines), f"line {s + 4}: value 8", problem)


def test_bad_offset_number(tmp_path):
    lines = _lines()
    k = next(i for i, ln in enumerate(lines) if "OFFSET" in ln and i > 5)
    lines[k] = "OFFSET 1 nan 2"
    _err(_write(tmp_path, lines), f"line {k + 1}: OFFSET", "not finite")


def test_zero_frames_and_frame_time(tmp_path):
    lines = _lines()
    s = _motion_start(lines)
    _err(_write(tmp_path, lines[: s - 2] + ["Frames: 0", "Frame Time: 0.01"]), "zero frames")
    for ft in ("0", "-0.01", "abc"):
        bad = lines[:]
        bad[s - 1] = f"Frame Time: {ft}"
        _err(_write(tmp_path, bad), f"line {s}:", "Frame Time")


def test_bad_joint_names(tmp_path):
    lines = _lines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "JOINT LeftLeg")
    dup = lines[:]
    dup[k] = dup[k].replace("LeftLeg", "LeftUpLeg")
    _err(_write(tmp_path, dup), f"line {k + 1}: duplicate joint name 'LeftUpLeg'")
    anon = lines[:]
    anon[k] = "\t\t\tJOINT"
    _err(_write(tmp_path, anon), f"line {k + 1}: JOINT without a name")


def test_unbalanced_braces(tmp_path):
    lines = _lines()
    s = _motion_start(lines) - 3
    k = max(i for i in range(s) if lines[i].strip() == "}")
    _err(_write(tmp_path, lines[:k] + lines[k + 1:]), "unbalanced braces")
    _err(_write(tmp_path, lines[:k] + ["}"] + lines[k:]), "unbalanced braces")


def test_module_exports():
    assert set(bvh_mod.__all__) >= {"BVH", "read_bvh", "bvh_global", "end_site_positions", "write_bvh"}
