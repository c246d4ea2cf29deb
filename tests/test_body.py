"""The shipped body surface (scenemi/assets/body_smpl22.npz) and its linear blend skinning."""
from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from scenemi.core import rotations as rot
from scenemi.core.body import DEFAULT_ASSET, BodyModel
from scenemi.errors import InputError
from scenemi.core.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, Skeleton, forward_kinematics

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "scenemi" / "assets"


@pytest.fixture(scope="module")
def body() -> BodyModel:
    return BodyModel.load()


def _identity(*batch) -> torch.Tensor:
    return torch.eye(3).expand(*batch, NUM_JOINTS, 3, 3).clone()


def test_asset_loads(body):
    assert Path(body.path) == DEFAULT_ASSET
    for name in ("vertices", "skin_weights", "rest_joints"):
        assert getattr(body, name).dtype == torch.float32
    assert body.rest_joints.shape == (NUM_JOINTS, 3)
    assert body.meta["units"] == "m"
    assert "y up" in body.meta["frame"]
    assert body.meta["joint_names"] == list(JOINT_NAMES)


def test_manifest_matches_asset():
    manifest = json.loads((ASSETS / "MANIFEST.json").read_text())
    entries = manifest["assets"]
    assert "body_smpl22.npz" in entries
    for name, entry in entries.items():
        data = (ASSETS / name).read_bytes()
        assert entry["size"] == len(data), name
        assert entry["sha256"] == hashlib.sha256(data).hexdigest(), name
        assert entry["licence"] and entry["source"]
        scripts = re.findall(r"scripts/(\w+\.py)", entry["rebuild"])       # rebuilt by a script here
        assert scripts and all((ROOT / "scripts" / s).is_file() for s in scripts), (name, entry["rebuild"])
    assert (ASSETS / "body_smpl22.npz").stat().st_size < 1_000_000
    assert (ASSETS / "body_smpl22.png").stat().st_size < 200_000


def test_mesh_is_valid(body):
    nv = body.num_vertices
    assert 3000 <= nv <= 5000
    f = body.faces
    assert f.shape[1] == 3 and int(f.min()) >= 0 and int(f.max()) < nv
    assert len(torch.unique(f)) == nv                       # no unused vertex
    # closed manifold: every edge shared by exactly two faces
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).sort(1).values
    _, counts = torch.unique(e, dim=0, return_counts=True)
    assert bool((counts == 2).all())
    assert body.skin_indices.shape == (nv, 4) == body.skin_weights.shape
    assert torch.allclose(body.skin_weights.sum(1), torch.ones(nv), atol=1e-5)
    assert bool((body.skin_weights >= 0).all())
    assert len(body.anchors) == 64 and len(torch.unique(body.anchors)) == 64
    assert torch.allclose(body.rest_joints[0], torch.zeros(3))


def test_identity_pose_reproduces_rest(body):
    transl = torch.tensor([[0.0, 0.0, 0.0], [1.0, -2.0, 0.5]])
    v = body.pose(_identity(2), transl)
    assert v.shape == (2, body.num_vertices, 3)
    assert torch.allclose(v, body.vertices + transl[:, None], atol=1e-5)
    a = body.anchor_points(_identity(2), transl)
    assert a.shape == (2, 64, 3)
    assert torch.allclose(a, v[:, body.anchors], atol=1e-6)


def test_l_elbow_moves_left_hand_only(body):
    R = _identity()
    R[JOINT_INDEX["l_elbow"]] = torch.from_numpy(rot.axis_angle_to_matrix(np.array([0.0, -np.pi / 2, 0.0]))).float()
    v = body.pose(R, torch.zeros(3))
    rest = body.vertices
    wrist_x = float(body.rest_joints[JOINT_INDEX["l_wrist"], 0])
    hand = rest[:, 0] > wrist_x + 0.03
    moved = (v - rest).norm(dim=-1)
    assert int(hand.sum()) > 20 and bool((moved[hand] > 0.1).all())
    assert float(moved[rest[:, 0] < 0].max()) < 1e-6            # the right side stays put
    # the forearm now points forward (+z)
    elbow = body.rest_joints[JOINT_INDEX["l_elbow"]]
    assert float((v[hand, 2] - elbow[2]).mean()) > 0.15


def test_body_proportions_and_frame(body):
    assert 1.6 <= body.height() <= 1.85
    rj = body.rest_joints
    for name, j in JOINT_INDEX.items():
        if name.startswith("l_"):
            assert float(rj[j, 0]) > 0.02, name
            assert float(rj[JOINT_INDEX["r_" + name[2:]], 0]) < -0.02, name
    # vertices driven mostly by left-side joints lie on the left (+x)
    left = torch.tensor([n.startswith("l_") for n in JOINT_NAMES])
    right = torch.tensor([n.startswith("r_") for n in JOINT_NAMES])
    main = body.skin_indices[:, 0]                  # strongest influence of each vertex
    x = body.vertices[:, 0]
    assert float(x[left[main]].min()) > 0.0 and float(x[right[main]].max()) < 0.0
    assert float(x[~left[main] & ~right[main]].abs().max()) < 0.25   # trunk and head near the midline
    # T-pose: arms along +-x at shoulder height; faces +z: toes ahead of the ankles
    for side in ("l", "r"):
        sh, wr = rj[JOINT_INDEX[f"{side}_shoulder"]], rj[JOINT_INDEX[f"{side}_wrist"]]
        assert abs(float(wr[1] - sh[1])) < 0.05 and abs(float(wr[0] - sh[0])) > 0.4
        assert float(rj[JOINT_INDEX[f"{side}_foot"], 2] - rj[JOINT_INDEX[f"{side}_ankle"], 2]) > 0.08
    assert float(rj[JOINT_INDEX["head"], 1]) > float(rj[JOINT_INDEX["neck"], 1]) > 0.3
    # every joint inside the body's bounding box
    lo, hi = body.vertices.min(0).values, body.vertices.max(0).values
    assert bool(((rj > lo) & (rj < hi)).all())
    # the mesh's own skeleton round-trips its rest joints
    assert np.allclose(body.skeleton().rest_joints(), rj.numpy(), atol=1e-6)


def test_scaled_skeleton_moves_vertices_with_joints(body):
    skel = Skeleton.from_rest_joints(body.rest_joints.double().numpy() * 1.1)
    v = body.pose(_identity(), torch.zeros(3), skeleton=skel)
    new_joints = torch.from_numpy(skel.rest_joints()).float()
    for name in ("l_wrist", "r_ankle", "head"):
        j = JOINT_INDEX[name]
        rigid = (body.skin_indices[:, 0] == j) & (body.skin_weights[:, 1:] == 0).all(1)
        assert int(rigid.sum()) > 10, name
        shift = new_joints[j] - body.rest_joints[j]
        assert torch.allclose(v[rigid] - body.vertices[rigid], shift.expand(int(rigid.sum()), 3), atol=1e-5), name
    # the posed surface still wraps the subject's joints: taller by ~10 %
    assert 1.07 < float(v[:, 1].max() - v[:, 1].min()) / body.height() < 1.12
    # the skeleton may also be given as (22, 3) offsets
    v2 = body.pose(_identity(), torch.zeros(3), skeleton=torch.from_numpy(skel.offsets))
    assert torch.allclose(v, v2, atol=1e-6)


def test_chunked_equals_unchunked_and_matches_fk(body):
    g = torch.Generator().manual_seed(0)
    R = rot.axis_angle_to_matrix(0.4 * torch.randn(3, 7, NUM_JOINTS, 3, generator=g))
    t = torch.randn(3, 7, 3, generator=g)
    full = body.pose(R, t, chunk=10_000)
    assert full.shape == (3, 7, body.num_vertices, 3)
    assert torch.allclose(body.pose(R, t, chunk=4), full, atol=1e-5)
    assert torch.allclose(body.anchor_points(R, t, chunk=3), full[..., body.anchors, :], atol=1e-5)
    # vertices bound rigidly to a joint move exactly with that joint's frame
    offsets = torch.from_numpy(body.skeleton().offsets).float()
    joints, glob = forward_kinematics(R, t, offsets)
    j = JOINT_INDEX["head"]
    rigid = (body.skin_indices[:, 0] == j) & (body.skin_weights[:, 1:] == 0).all(1)
    expect = joints[..., j, None, :] + torch.einsum(
        "...ij,vj->...vi", glob[..., j, :, :], body.vertices[rigid] - body.rest_joints[j])
    assert torch.allclose(full[..., rigid, :], expect, atol=1e-5)


def test_numpy_in_numpy_out_and_gradients(body):
    v = body.to("cpu").pose(np.eye(3)[None].repeat(NUM_JOINTS, 0), np.zeros(3))
    assert isinstance(v, np.ndarray) and v.shape == (body.num_vertices, 3) and v.dtype == np.float64
    aa = torch.zeros(NUM_JOINTS, 3, requires_grad=True)
    t = torch.zeros(3, requires_grad=True)
    body.anchor_points(rot.axis_angle_to_matrix(aa + 0.1), t).sum().backward()
    body.pose(rot.axis_angle_to_matrix(aa + 0.1), t).square().sum().backward()
    assert torch.isfinite(aa.grad).all() and float(aa.grad.abs().sum()) > 0 and float(t.grad.abs().sum()) > 0


def test_missing_or_corrupt_asset_is_an_input_error(tmp_path, body):
    missing = tmp_path / "nope.npz"
    with pytest.raises(InputError, match="nope.npz"):
        BodyModel.load(missing)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(InputError, match="garbage.npz"):
        BodyModel.load(garbage)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(DEFAULT_ASSET.read_bytes()[:5000])
    with pytest.raises(InputError, match="truncated.npz"):
        BodyModel.load(truncated)
    good = {k: v for k, v in np.load(DEFAULT_ASSET).items()}
    partial = tmp_path / "partial.npz"
    np.savez(partial, **{k: v for k, v in good.items() if k != "skin_weights"})
    with pytest.raises(InputError, match="partial.npz.*skin_weights"):
        BodyModel.load(partial)
    bad_faces = tmp_path / "bad_faces.npz"
    np.savez(bad_faces, **{**good, "faces": good["faces"] + body.num_vertices})
    with pytest.raises(InputError, match="bad_faces.npz.*face"):
        BodyModel.load(bad_faces)
    bad_weights = tmp_path / "bad_weights.npz"
    np.savez(bad_weights, **{**good, "skin_weights": good["skin_weights"] * 2})
    with pytest.raises(InputError, match="bad_weights.npz.*skin_weights"):
        BodyModel.load(bad_weights)
