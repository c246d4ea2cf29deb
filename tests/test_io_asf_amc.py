"""ASF/AMC parser and forward kinematics (HDM05 fixture)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from scenemi.errors import InputError
from scenemi.core.io.asf_amc import asf_amc_global, read_amc, read_asf

FIX = Path(__file__).parent / "fixtures" / "mocap"
ASF_PATH = FIX / "hdm05_bd.asf"
AMC_PATH = FIX / "hdm05_bd_squat1Reps_001_120_excerpt.amc"


@pytest.fixture(scope="module")
def asf():
    return read_asf(ASF_PATH)


@pytest.fixture(scope="module")
def amc(asf):
    return read_amc(AMC_PATH, asf)


def test_read_asf(asf):
    assert len(asf.names) == 30 and asf.names[:2] == ["lhipjoint", "lfemur"]
    assert asf.units == {"mass": 1.0, "length": 0.45, "angle": "deg"}
    assert asf.root_order == ["TX", "TY", "TZ", "RX", "RY", "RZ"] and asf.root_axis == "XYZ"
    i = asf.index
    assert asf.parents[i("lhipjoint")] == -1 and asf.parents[i("lowerback")] == -1
    assert asf.parents[i("lfemur")] == i("lhipjoint")
    assert asf.parents[i("lthumb")] == i("lwrist") and asf.parents[i("lclavicle")] == i("thorax")
    assert asf.dof[i("lfemur")] == ["rx", "ry", "rz"] and asf.dof[i("lfoot")] == ["rx", "rz"]
    assert asf.dof[i("lhipjoint")] == []
    assert asf.limits[i("lfemur")] == [(-160.0, 20.0), (-70.0, 70.0), (-60.0, 70.0)]
    np.testing.assert_allclose(asf.axis[i("lfemur")], [0, 0, 20])
    assert asf.axis_order[i("lfemur")] == "XYZ"
    assert asf.length[i("lfemur")] == pytest.approx(7.34031)
    np.testing.assert_allclose(np.linalg.norm(asf.direction, axis=1), 1.0, atol=1e-5)
    assert asf.metres_per_unit == pytest.approx(0.056444, abs=1e-6)


def test_read_amc(asf, amc):
    assert amc.num_frames == 120
    np.testing.assert_array_equal(amc.frames, np.arange(1, 121))
    assert ":FULLY-SPECIFIED" in amc.header and ":DEGREES" in amc.header
    assert amc.root.shape == (120, 6)
    np.testing.assert_allclose(amc.root[0], [-1.30653, 17.149, 2.13089, 168.3, -0.56844, -174.497])
    assert amc.bones["lfoot"].shape == (120, 2) and amc.bones["ltibia"].shape == (120, 1)
    assert amc.bones["lhipjoint"].shape == (120, 0)
    assert set(amc.bones) == set(asf.names)


def test_global_positions_metres(asf, amc):
    names, parents, pos = asf_amc_global(asf, amc)
    assert names[0] == "root" and len(names) == 31 and sorted(names[1:]) == sorted(asf.names)
    assert parents[0] == -1 and all(0 <= p < j for j, p in enumerate(parents) if j)
    assert pos.shape == (120, 31, 3)
    i = names.index
    np.testing.assert_allclose(pos[:, 0, 1], amc.root[:, 1] * 0.0254 / 0.45)  # root height, metres
    femur = np.linalg.norm(pos[:, i("lfemur")] - pos[:, i("lhipjoint")], axis=-1)
    assert 0.35 < femur.min() and femur.max() < 0.5
    np.testing.assert_allclose(femur, femur[0], atol=1e-9)  # rigid bone
    # y up; frame 0 is standing
    y = pos[0, :, 1]
    feet = y[[i("lfoot"), i("ltoes"), i("rfoot"), i("rtoes")]].min()
    height = y[i("head")] - feet
    assert 1.5 < height < 1.9
    assert feet < 0.1 and y[i("head")] > y[i("thorax")] > y[0] > y[i("ltibia")]
    # the squat: the head comes down by > 30 cm later in the clip
    assert pos[:, i("head"), 1].min() < y[i("head")] - 0.3


def _rot_xyz(deg):  # Acclaim XYZ: x applied first -> Rz @ Ry @ Rx
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", deg, degrees=True).as_matrix()


def test_kinematics_match_a_per_frame_reference(asf, amc):
    """A plain per-frame loop in the style of the well-known amc_parser.py."""
    names, _, pos = asf_amc_global(asf, amc)
    for f in (0, 77):
        coord = {"root": amc.root[f, :3]}
        mat = {"root": _rot_xyz(amc.root[f, 3:])}
        todo = list(range(len(asf.names)))
        while todo:
            for b in list(todo):
                pn = "root" if asf.parents[b] < 0 else asf.names[asf.parents[b]]
                if pn not in mat:
                    continue
                C = _rot_xyz(asf.axis[b])
                r = np.zeros(3)
                for d, v in zip(asf.dof[b], amc.bones[asf.names[b]][f]):
                    r["xyz".index(d[1])] = v
                n = asf.names[b]
                mat[n] = mat[pn] @ C @ _rot_xyz(r) @ C.T
                coord[n] = coord[pn] + asf.length[b] * mat[n] @ asf.direction[b]
                todo.remove(b)
        ref = np.array([coord[n] for n in names]) * 0.0254 / 0.45
        np.testing.assert_allclose(pos[f], ref, atol=1e-10)


def test_units_length_and_radians(tmp_path, asf, amc):
    """'length 0.9' halves every distance; 'angle rad' with radian values changes nothing."""
    _, _, ref = asf_amc_global(asf, amc)
    text = ASF_PATH.read_text()
    p = tmp_path / "half.asf"
    p.write_text(text.replace("length 0.45", "length 0.9"))
    _, _, half = asf_amc_global(read_asf(p), amc)
    np.testing.assert_allclose(half, ref / 2, atol=1e-12)

    def axis_to_rad(m):
        vals = [float(v) for v in m.group(1).split()]
        return "axis " + " ".join(repr(float(np.deg2rad(v))) for v in vals) + " " + m.group(2)

    rad = re.sub(r"axis ([-\d.e+ ]+?)\s+(XYZ)", axis_to_rad, text).replace("angle deg", "angle rad")
    p = tmp_path / "rad.asf"
    p.write_text(rad)
    asf_rad = read_asf(p)
    assert asf_rad.units["angle"] == "rad"
    def fmt(vals):
        return " ".join(repr(float(v)) for v in vals)

    lines = ["1", "root " + fmt([*amc.root[5, :3], *np.deg2rad(amc.root[5, 3:])])]
    for n in asf.names:
        if asf.dof[asf.index(n)]:
            lines.append(n + " " + fmt(np.deg2rad(amc.bones[n][5])))
    q = tmp_path / "rad.amc"
    q.write_text("\n".join(lines) + "\n")
    _, _, one = asf_amc_global(asf_rad, read_amc(q, asf_rad))
    np.testing.assert_allclose(one[0], ref[5], atol=1e-9)


def test_comments_headers_and_crlf(tmp_path, asf, amc):
    lines = AMC_PATH.read_bytes().decode("latin-1").splitlines()
    k = lines.index("3")
    lines[k:k] = ["# a comment between frames", "", "#another"]
    p = tmp_path / "commented.amc"
    p.write_bytes(("\r\n".join(lines) + "\r\n").encode("latin-1"))
    m = read_amc(p, asf)
    np.testing.assert_array_equal(m.root, amc.root)


# ---------------------------------------------------------------- bad input


def _amc_lines():
    return AMC_PATH.read_bytes().decode("latin-1").splitlines()


def _write(tmp_path, lines, name="broken.amc"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return p


def _err(fn, path, *fragments):
    with pytest.raises(InputError) as e:
        fn(path)
    msg = str(e.value)
    assert msg.startswith(str(path) + ": "), msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_amc_unknown_bone(tmp_path, asf):
    lines = _amc_lines()
    k = lines.index("lfemur -2.14097 -1.0907 -14.6522")
    lines[k] = "leftfemur -2.14097 -1.0907 -14.6522"
    _err(lambda p: read_amc(p, asf), _write(tmp_path, lines), f"line {k + 1}: unknown bone 'leftfemur'")


def test_amc_wrong_value_count(tmp_path, asf):
    lines = _amc_lines()
    k = lines.index("lfoot -18.1996 0.426583")
    lines[k] = "lfoot -18.1996"
    _err(lambda p: read_amc(p, asf), _write(tmp_path, lines),
         f"line {k + 1}: bone 'lfoot' expects 2 values (rx rz), found 1")


def test_amc_missing_frames(tmp_path, asf):
    lines = _amc_lines()
    a, b = lines.index("10"), lines.index("12")
    p = _write(tmp_path, lines[:a] + lines[b:])
    _err(lambda p: read_amc(p, asf), p, f"line {a + 1}: frame 12 follows frame 9", "missing frames")
    # a frame without one of the bones
    lines = _amc_lines()
    k = lines.index("20")
    del lines[k + 3]
    _err(lambda p: read_amc(p, asf), _write(tmp_path, lines, "gap.amc"), "frame 20 has no line for bone")


@pytest.mark.parametrize("bad,problem", [("nan", "not finite"), ("inf", "not finite"),
                                         ("1.2.3", "cannot parse number '1.2.3'")])
def test_amc_bad_numbers(tmp_path, asf, bad, problem):
    lines = _amc_lines()
    k = lines.index("rtibia 39.6435")
    lines[k] = f"rtibia {bad}"
    _err(lambda p: read_amc(p, asf), _write(tmp_path, lines), f"line {k + 1}: bone 'rtibia'", problem)


def test_amc_empty_and_missing(tmp_path, asf):
    _err(lambda p: read_amc(p, asf), _write(tmp_path, [""], "empty.amc"), "no frames")
    _err(lambda p: read_amc(p, asf), _write(tmp_path, [":FULLY-SPECIFIED", ":DEGREES"], "hdr.amc"), "no frames")
    _err(lambda p: read_amc(p, asf), tmp_path / "absent.amc", "file not found")


def test_asf_errors(tmp_path):
    _err(read_asf, tmp_path / "absent.asf", "file not found")
    p = tmp_path / "empty.asf"
    p.write_text("")
    _err(read_asf, p, "empty file")
    p = tmp_path / "clip.asf"
    p.write_text("HIERARCHY\nROOT Hips\n")
    _err(read_asf, p, "not an ASF file")
    text = ASF_PATH.read_text()
    p.write_text(text.replace("ltibia lfoot", "ltibia lfoott"))
    _err(read_asf, p, "unknown bone 'lfoott' in the hierarchy")
    p.write_text(text.replace("length 6.9833", "length nan"))
    _err(read_asf, p, "length", "NaN")
    p.write_text(text.replace("axis 0 0 20  XYZ", "axis 0 0 XYZ", 1))
    _err(read_asf, p, "axis needs 3 angles")
    cut = text[: text.index("name rfoot")]
    p.write_text(cut)
    _err(read_asf, p, "not an ASF file (no :hierarchy section)")
