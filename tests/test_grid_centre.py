"""The occupancy grid centred on the window's keys (``ModelConfig.grid_centre="keys"``): the grid
covers where the window goes, the network is told where the grid is, a fine-tune from a
"first" network starts as it was, and training and sampling put the grid at the same place."""
import numpy as np
import pytest
import torch
import trimesh

from scenemi.core.scene import Scene
from scenemi.data.synthetic import synthetic_motion
from scenemi.errors import InputError
from scenemi.model.checkpoint import load_checkpoint, upgrade_config
from scenemi.model.nn import SceneMIDenoiser, get_config
from scenemi.model.scene_features import (GRID_SHAPE, VOXEL, cell_centres, grid_centre_xy, occupancy_grid,
                                          penetration_field, sample_field)
from scenemi.model.train import TRAIN_PRESETS, MotionWindowDataset, train


def box_scene(centre, size=(0.6, 0.6, 0.8)):
    b = trimesh.creation.box(extents=size)
    b.apply_translation([centre[0], centre[1], size[2] / 2])
    return Scene.from_mesh(b)


def test_grid_centre_is_the_box_of_the_path_on_whole_cells():
    xy = np.array([[0.0, 0.0], [0.4, 3.0], [-0.2, 3.93]])
    np.testing.assert_allclose(grid_centre_xy(xy), [0.1, 2.0], atol=1e-6)   # box x [-0.2, 0.4], y [0, 3.93]
    c = grid_centre_xy(np.array([[0.03, 1.26, 0.9]]))                         # (K, 3) joints are fine too
    np.testing.assert_allclose(c / VOXEL, np.round(c / VOXEL), atol=1e-5)


def test_a_key_centred_grid_sees_the_object_the_first_pelvis_grid_misses():
    R, t = np.eye(3), np.zeros(3)
    scene = box_scene((0.0, 3.5))                         # 3.5 m ahead: beyond the paper's +-2.4 m
    assert occupancy_grid(scene, R, t).sum() == 0
    occ = occupancy_grid(scene, R, t, centre_xy=(0.0, 2.0))
    assert occ.sum() > 0
    C = cell_centres((0.0, 2.0))[occ.astype(bool)]
    assert abs(C[:, 1].mean() - 3.5) < 0.05 and abs(C[:, 0].mean()) < 0.05     # the cells are where the box is
    # the penetration loss's field, sampled with the same centre, is inside the box there
    f = penetration_field(occ[None])
    inside = torch.tensor([[[0.0, 3.5, 0.4], [0.0, 1.0, 0.4]]])
    v = sample_field(f, inside, torch.tensor([[0.0, 2.0]]))[0]
    assert float(v[0]) > 0.3 and float(v[1]) == 0.0
    assert float(sample_field(f, inside)[0, 0]) == 0.0    # at the origin's place the grid is elsewhere


def test_network_needs_and_uses_the_grid_centre():
    cfg = get_config("tiny").replace(grid_centre="keys")
    torch.manual_seed(0)
    net = SceneMIDenoiser(cfg)
    occ = torch.zeros((2,) + GRID_SHAPE)
    with pytest.raises(ValueError, match="grid_centre"):
        net.encode_scene(occ)
    c = torch.tensor([[0.0, 0.0], [0.0, 2.0]])
    e = net.encode_scene(occ, c)
    torch.testing.assert_close(e[0], e[1])                # zero init: starts blind to the offset ...
    torch.nn.init.normal_(net.grid_pos.weight)
    e = net.encode_scene(occ, c)
    assert not torch.allclose(e[0], e[1])                 # ... and can learn it
    with pytest.raises(ValueError, match="grid_centre must be one of"):
        get_config("tiny").replace(grid_centre="middle")


def test_upgrade_allows_only_the_grid_centre():
    first = get_config("tiny")
    cfg, new = upgrade_config("ck", first, first.replace(grid_centre="keys"))
    assert cfg.grid_centre == "keys" and new == ("grid_pos.",)
    assert upgrade_config("ck", first, first) == (first, ())
    with pytest.raises(InputError, match="base_width"):
        upgrade_config("ck", first, first.replace(grid_centre="keys", base_width=32))
    # checkpoints written before the key existed meant the paper's grid
    from scenemi.model.checkpoint import _check_config

    old = first.to_dict()
    del old["grid_centre"]
    assert _check_config("ck", old).grid_centre == "first"


def walk(n=121, speed=1.2, seed=3):
    m = synthetic_motion(n, seed=seed)
    m.transl[:, 1] += speed * np.arange(n) / 30.0         # 4 s at 1.2 m/s: 4.8 m, out of +-2.4 m
    m._joints = None
    return m


def test_dataset_centres_its_grids_on_the_path_and_train_checks_the_network(tmp_path):
    m = walk()
    scene = box_scene((0.0, 3.6))
    ds = MotionWindowDataset([m], scenes=[scene], grid_centre="keys")
    it = ds[0]
    from scenemi.core.features import canonicalize

    (_, _, Jc), _ = canonicalize(m.local_rotmats[:121], m.transl[:121], m.joints[:121], frame=0)
    np.testing.assert_allclose(it["grid_centre"], grid_centre_xy(Jc[:, 0]))
    assert it["grid_centre"][1] > 1.5 and it["occupancy"].sum() > 0
    assert MotionWindowDataset([m], scenes=[scene])[0]["occupancy"].sum() == 0   # the paper's grid misses it
    tc = TRAIN_PRESETS["tiny"].replace(steps=4, log_every=1, p_drop_scene=0.0, lambda_pen=10.0)
    with pytest.raises(InputError, match="grid_centre='keys'"):
        train(MotionWindowDataset([m], scenes=[scene]), get_config("tiny").replace(grid_centre="keys"), tc,
              tmp_path / "x", progress=False, device="cpu")
    # a "first" run, then a fine-tune that moves the grid: it starts from the same weights and
    # its new layer learns (the scene is seen at every step)
    train(MotionWindowDataset([m], scenes=[scene]), "tiny", tc, tmp_path / "a", progress=False, device="cpu")
    train(ds, get_config("tiny").replace(grid_centre="keys"), tc, tmp_path / "b", progress=False, device="cpu",
          init=tmp_path / "a" / "model.safetensors")
    a = load_checkpoint(tmp_path / "a" / "model.safetensors")
    b = load_checkpoint(tmp_path / "b" / "model.safetensors")
    assert b["model_config_obj"].grid_centre == "keys" and a["model_config_obj"].grid_centre == "first"
    assert float(b["model"]["grid_pos.weight"].abs().sum()) > 0
    assert set(b["model"]) - set(a["model"]) == {"grid_pos.weight", "grid_pos.bias"}


def test_sampling_puts_the_grid_on_the_keys():
    from scenemi.core.features import apply_transform
    from scenemi.core.skeleton import fk_numpy
    from scenemi.model.checkpoint import ModelBundle
    from scenemi.model.sampler import KeySequence, _State
    from scenemi.model.train import compute_stats

    m = walk()
    cfg = get_config("tiny").replace(grid_centre="keys")
    ds = MotionWindowDataset([m], grid_centre="keys")
    bundle = ModelBundle(SceneMIDenoiser(cfg), cfg, compute_stats(ds))
    mask = np.zeros(len(m), bool)
    mask[[0, 60, 120]] = True
    seq = KeySequence(m.local_rotmats, m.transl, mask, m.skeleton, 30.0, box_scene((0.0, 3.6)))
    w = _State(seq, bundle, 60, None).window(0, bundle.stats)
    Lc, trc = apply_transform(w["R"], w["t"], m.local_rotmats[mask], m.transl[mask])
    np.testing.assert_allclose(w["grid_centre"].numpy(), grid_centre_xy(fk_numpy(Lc, trc, m.skeleton)[:, 0]))
    assert w["occ"].sum() > 0


def test_sparse_keys_in_rooms():
    from scenemi.model.train import sparse_scene_masks

    cfg = TRAIN_PRESETS["tiny"].replace(p_sparse_scene=1.0)
    mask = torch.ones(3, 121, dtype=torch.bool)
    out = sparse_scene_masks(mask, torch.tensor([True, False, True]), torch.Generator().manual_seed(0), cfg)
    assert torch.nonzero(out[0]).flatten().tolist() == [0, 60, 120] and out[1].all()
    assert torch.equal(out[0], out[2]) and mask.all()                      # the input is left alone
    half = sparse_scene_masks(torch.ones(400, 121, dtype=torch.bool), torch.ones(400, dtype=torch.bool),
                              torch.Generator().manual_seed(0), cfg.replace(p_sparse_scene=0.5))
    assert 150 < int((half.sum(1) == 3).sum()) < 250
