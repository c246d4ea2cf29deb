"""Training: datasets, statistics, masks, noisy keys, overfitting a clip, resuming, and the CLI."""
import argparse
import json
import math

import numpy as np
import pytest
import torch
import trimesh

from scenemi.core import rotations as rot
from scenemi.core.baselines import interpolate
from scenemi.model.checkpoint import STD_FLOOR
from scenemi.model.cli_model import add_sample_parser, add_train_parser
from scenemi.errors import InputError
from scenemi.core.features import SL_JOINTS, heading_angle
from scenemi.core.motion import save_motion
from scenemi.model.sampler import inbetween
from scenemi.core.scene import Scene
from scenemi.data.synthetic import synthetic_motion
from scenemi.model.train import (TRAIN_PRESETS, MotionWindowDataset, WeightedStepBatchSampler, collate, compute_stats,
                           decode_batched, perturb_keys, sample_key_masks, source_weights, train)



@pytest.fixture(scope="module")
def clip():
    return synthetic_motion(121, seed=1)


def test_dataset_windows_and_canonical_frame():
    motions = [synthetic_motion(121, seed=0), synthetic_motion(200, seed=1, heading=1.0, start=(3, -2)),
               synthetic_motion(100, seed=2)]
    box = Scene.from_mesh(trimesh.creation.box(bounds=[[0.5, -0.5, 0.0], [1.5, 0.5, 1.0]]))
    ds = MotionWindowDataset(motions, scenes=[None, box, None], stride=30)
    # 121 -> 1 window, 200 -> starts 0, 30, 60, 79 (the tail), 100 -> too short
    assert len(ds) == 5 and ds.index == [(0, 0), (1, 0), (1, 30), (1, 60), (1, 79)]
    for i in range(len(ds)):
        it = ds[i]
        assert it["x"].shape == (121, 201) and it["x"].dtype == np.float32
        np.testing.assert_allclose(it["x"][0, :2], 0, atol=1e-6)          # first pelvis above the origin
        R, tr = decode_batched(torch.from_numpy(it["x"][:1]).double())
        assert abs(math.degrees(heading_angle(R[0, 0].numpy())) - 90) < 1e-3    # facing +y
        assert it["occupancy"].shape == (24, 48, 48) and it["bps"].shape == (121, 64, 3)
        assert bool(it["has_scene"]) == (ds.index[i][0] == 1)
        assert it["occupancy"].any() == it["bps"].any() == bool(it["has_scene"])
    b = collate([ds[0], ds[1]])
    assert b["x"].shape == (2, 121, 201) and b["has_scene"].tolist() == [False, True]
    with pytest.raises(InputError, match="no complete 121-frame windows"):
        MotionWindowDataset([synthetic_motion(50)])
    m = synthetic_motion(130)
    m.fps = 60.0
    with pytest.raises(InputError, match="60 fps"):
        MotionWindowDataset([m])


def test_short_clips_are_held_and_their_hold_is_not_a_target(tmp_path):
    from scenemi.core.features import SL_JOINTS
    from scenemi.model.train import _difference_loss, _frame_mean, foot_contact_loss

    motions = [synthetic_motion(121, seed=0), synthetic_motion(60, seed=2), synthetic_motion(20, seed=3)]
    assert len(MotionWindowDataset(motions)) == 1                   # skipped by default
    ds = MotionWindowDataset(motions, min_frames=30)
    assert ds.index == [(0, 0), (1, 0)] and [ds.n_valid(i) for i in range(2)] == [121, 60]   # 20 < 30
    it = ds[1]
    assert it["x"].shape == (121, 201) and int(it["n_valid"]) == 60 and int(it["n_ext"]) == 60
    J = it["x"][:, SL_JOINTS]
    np.testing.assert_allclose(J[60:], np.broadcast_to(J[59], J[60:].shape), atol=1e-6)   # held at its last pose
    # the same window's real frames as a full dataset would cut them
    full = MotionWindowDataset([synthetic_motion(60, seed=2)], window=60)[0]["x"]
    np.testing.assert_allclose(it["x"][:60, SL_JOINTS], full[:, SL_JOINTS], atol=1e-5)
    assert int(collate([ds[0], it])["n_valid"][0]) == 121
    # the losses see only the real frames: what the prediction does in the hold costs nothing
    g = torch.Generator().manual_seed(0)
    gt = torch.randn(2, 121, 22, 3, generator=g) * 0.1
    valid = torch.arange(121)[None] < torch.tensor([121, 60])[:, None]
    pred = gt + 0.01 * torch.randn(gt.shape, generator=g)
    wild = pred.clone()
    wild[1, 60:] += 5.0
    for f in (lambda a: _frame_mean(((a - gt) ** 2).sum(-1), valid), lambda a: _difference_loss(a, gt, 1, valid),
              lambda a: _difference_loss(a, gt, 2, valid), lambda a: foot_contact_loss(a, gt, 1 / 30, valid)):
        assert float(f(wild)) == pytest.approx(float(f(pred)), rel=1e-6)
    assert float(_frame_mean(((wild - gt) ** 2).sum(-1), None)) > 10 * float(_frame_mean(((pred - gt) ** 2).sum(-1), None))
    # and a run trains on them
    tc = TRAIN_PRESETS["tiny"].replace(steps=3, batch_size=2, aug_speed_min=0.8, aug_speed_max=1.25)
    out = train(ds, "tiny", tc, tmp_path, progress=False, device="cpu")
    assert np.isfinite([r["loss"] for r in out["records"]]).all()
    with pytest.raises(ValueError, match="min_frames"):
        MotionWindowDataset(motions, min_frames=500)


def test_stats_are_floored():
    ds = MotionWindowDataset([synthetic_motion(121, seed=0, amplitude=0.0)])
    st = compute_stats(ds)
    x = ds[0]["x"].astype(np.float64)
    np.testing.assert_allclose(st.mean, x.mean(0), atol=1e-5)
    assert st.std.min() == pytest.approx(STD_FLOOR)                      # still joints: floored
    np.testing.assert_allclose(st.std, np.maximum(x.std(0), STD_FLOOR), rtol=1e-4, atol=1e-6)


def test_key_masks():
    g = torch.Generator().manual_seed(0)
    tc = TRAIN_PRESETS["paper"]
    m = sample_key_masks(2000, 121, g, tc)
    n = m.sum(1)
    assert n.min() >= 2 and n.max() <= 121
    prefix = m[:, :60].all(1)
    ends = m[:, 0] & m[:, -1]
    assert ends[~prefix].all()                        # random and interval masks keep first and last
    assert 0.05 < prefix.float().mean() < 0.15        # p_prefix = 0.1
    k = n[~prefix].float()
    assert k.mean() > 40                              # k ~ U{2..N} (and some interval masks)
    one = sample_key_masks(1, 121, torch.Generator().manual_seed(1), tc.replace(p_interval=1.0, p_prefix=0.0, intervals=(15,)))
    assert torch.nonzero(one[0]).flatten().tolist() == list(range(0, 121, 15))


def test_noisy_keys(clip):
    x = torch.from_numpy(MotionWindowDataset([clip])[0]["x"]).double()[None]
    off = torch.from_numpy(clip.skeleton.offsets)[None]
    g = torch.Generator().manual_seed(0)
    torch.testing.assert_close(perturb_keys(x, off, torch.zeros(1), g), x, rtol=0, atol=1e-6)  # float32 features
    xn = perturb_keys(x, off, torch.ones(1), g)
    torch.testing.assert_close(xn[:, [0, -1]], x[:, [0, -1]], rtol=0, atol=0)  # first / last stay clean
    R, tr = decode_batched(x)
    Rn, trn = decode_batched(xn)
    ang = rot.matrix_to_axis_angle(R.transpose(-1, -2) @ Rn).norm(dim=-1)[:, 1:-1]
    # per-axis sigma 1 degree: the angle of the noise rotation has mean 2 sqrt(2/pi) deg (Maxwell)
    assert abs(math.degrees(float(ang.mean())) - 2 * math.sqrt(2 / math.pi)) < 0.1
    assert abs(float((trn - tr)[:, 1:-1].std()) - 0.01) < 0.002
    J = xn[..., SL_JOINTS].reshape(1, 121, 22, 3)
    from scenemi.core.skeleton import forward_kinematics

    torch.testing.assert_close(J, forward_kinematics(Rn, trn, off[:, None])[0])    # joints follow by FK


def test_overfit_one_clip_and_reproduce_it(tmp_path, clip):
    """The tiny configuration (0.35 M parameters, noise-aware, T* = 20, residual over key
    interpolation) overfits one clip in 300 steps: the loss falls more than threefold, and
    sampling from keys every 15 frames (50 DDIM steps, w = 2.5) reproduces it (bound 0.05 m)."""
    ds = MotionWindowDataset([clip])
    res = train(ds, "tiny", TRAIN_PRESETS["tiny"], tmp_path / "run", progress=False, device="cpu")
    first, last = res["records"][0]["loss"], res["records"][-1]["loss"]
    assert first / last > 3, (first, last)
    log = [json.loads(l) for l in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 300 and set(log[0]) >= {"loss", "l_simple", "l_joints", "l_vel", "lr", "s_per_step"}
    keys = list(range(0, 121, 15))
    out = inbetween(clip, keys, model=res["bundle"], steps=50, seed=0)
    mpje = float(np.linalg.norm(out.joints - clip.joints, axis=-1).mean())
    assert mpje < 0.05, mpje
    # the exported weights give the same result
    out2 = inbetween(clip, keys, model=str(tmp_path / "run" / "model.safetensors"), steps=50, seed=0)
    np.testing.assert_allclose(out2.joints, out.joints, atol=1e-5)


def test_foot_contact_loss():
    from scenemi.core.skeleton import ANKLE_JOINTS, FOOT_JOINTS
    from scenemi.model.train import foot_contact_loss

    N = 10
    gt = torch.zeros(1, N, 22, 3)
    gt[..., 2] = 1.0                                              # everything high ...
    gt[:, :, FOOT_JOINTS[0], 2] = 0.02                            # ... but the left toe, planted
    pred = gt.clone()
    assert float(foot_contact_loss(pred, gt, 1 / 30)) == 0.0
    pred[:, :, ANKLE_JOINTS[0], 0] = torch.arange(N) * 0.01       # the left ankle slides 1 cm a frame
    # 9 steps x 4 joints, one sliding 1 cm each step
    assert abs(float(foot_contact_loss(pred, gt, 1 / 30)) - 1e-4 / 4) < 1e-9
    pred = gt.clone()
    pred[:, :, ANKLE_JOINTS[1], 0] = torch.arange(N) * 0.01       # the right foot is in the air: free
    assert float(foot_contact_loss(pred, gt, 1 / 30)) == 0.0
    gt[:, :, FOOT_JOINTS[0], 0] = torch.arange(N) * 0.05          # a truly sliding toe (1.5 m/s) is not planted
    pred = gt.clone()
    pred[:, :, ANKLE_JOINTS[0], 0] = torch.arange(N) * 0.01
    assert float(foot_contact_loss(pred, gt, 1 / 30)) == 0.0


def test_accel_loss():
    from scenemi.model.train import accel_loss

    N = 12
    t = torch.arange(N, dtype=torch.float32)
    gt = torch.zeros(2, N, 22, 3)
    gt[..., 0] = (0.5 * 0.01 * t ** 2)[None, :, None]            # uniformly accelerating: 1 cm / frame^2
    assert float(accel_loss(gt, gt)) == 0.0
    # a glide (the same path at constant speed) is penalised for the missing acceleration ...
    glide = gt.clone()
    glide[..., 0] = (t * 0.05)[None, :, None]
    assert abs(float(accel_loss(glide, gt)) - 1e-4) < 1e-9
    # ... and jitter of +-1 mm on one joint for its second differences of 4 mm
    jit = gt.clone()
    jit[0, :, 3, 2] += 0.001 * (-1.0) ** t
    assert abs(float(accel_loss(jit, gt)) - 0.004 ** 2 / (2 * 22)) < 1e-10


def test_keys_select_the_motion(tmp_path):
    """Trained on two different clips, the model must read its keys to know which one to
    in-between: memorising a clip (what the one-clip test allows) would not pass. From keys every
    30 frames of either clip it beats interpolation of the same keys on that clip, and its result
    lies much nearer that clip than the other."""
    a = synthetic_motion(121, seed=11, amplitude=0.6)
    b = synthetic_motion(121, seed=12, amplitude=0.6, heading=0.8)
    ds = MotionWindowDataset([a, b])
    tc = TRAIN_PRESETS["tiny"].replace(steps=400, p_interval=0.8)
    res = train(ds, "tiny", tc, tmp_path / "run", progress=False, device="cpu")
    keys = list(range(0, 121, 30))
    err = lambda m, ref: float(np.linalg.norm(m.joints - ref.joints, axis=-1).mean())  # noqa: E731
    for own, other in ((a, b), (b, a)):
        out = inbetween(own, keys, model=res["bundle"], steps=50, seed=0)
        lerp = interpolate(own, keys)
        assert err(out, own) < 0.8 * err(lerp, own), (err(out, own), err(lerp, own))
        assert err(out, own) < 0.2 * err(out, other)


class TwoSourceWindows(MotionWindowDataset):
    """Windows of two clips, the first clip's from source "big", the second's from "small"."""

    def window_sources(self):
        return ["big" if mi == 0 else "small" for mi, _ in self.index]


def test_source_balance_draws_sources_alike_and_by_step():
    sources = ["big"] * 90 + ["small"] * 10
    w, shares = source_weights(sources, 1.0)
    assert shares == pytest.approx({"big": 0.5, "small": 0.5})
    assert source_weights(sources, 0.0)[1] == pytest.approx({"big": 0.9, "small": 0.1})
    assert source_weights(sources, 0.5)[1]["small"] == pytest.approx(np.sqrt(10) / (np.sqrt(10) + np.sqrt(90)))
    s = WeightedStepBatchSampler(w, 32, seed=3, start_step=0, steps=400)
    drawn = np.concatenate(list(s))
    assert abs(np.mean(drawn >= 90) - 0.5) < 0.03          # the 10 "small" windows: half the draws
    late = WeightedStepBatchSampler(w, 32, seed=3, start_step=250, steps=400)
    assert list(late)[0] == s.batch(250)                    # a batch is a function of its step
    assert s.batch(1) != WeightedStepBatchSampler(w, 32, seed=4, start_step=0, steps=400).batch(1)
    with pytest.raises(ValueError, match="non-negative"):
        WeightedStepBatchSampler([0.0, 0.0], 4, 0, 0, 1)


def test_penetration_field_and_samples():
    from scenemi.model.scene_features import GRID_SHAPE, VOXEL, cell_centres, penetration_field, sample_field

    occ = np.zeros((1,) + GRID_SHAPE, np.uint8)
    occ[0, 0:8, 20:30, 20:30] = 1                                 # a 1 m box, 0.8 m high, x in [-0.4, 0.6]
    f = penetration_field(occ, margin_cells=1, depth_cells=5)
    C = torch.tensor(cell_centres(), dtype=torch.float32)
    row = f[0, 3, 25, 15:26]                                       # along x, through the box
    # 0 beyond one cell, one voxel per cell towards the box and into it, down to depth_cells = 5
    assert row.tolist() == pytest.approx([VOXEL * k for k in (0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 6)])
    # trilinear between centres (a gradient that points out of the box) and zero off the grid
    pts = torch.stack([C[3, 25, 19], 0.5 * (C[3, 25, 19] + C[3, 25, 20]), torch.tensor([9.0, 0.0, 0.3])])[None]
    assert sample_field(f, pts)[0].tolist() == pytest.approx([0.1, 0.15, 0.0], abs=1e-6)


def test_penetration_loss_counts_only_what_the_truth_does_not():
    from scenemi.model.scene_features import GRID_SHAPE
    from scenemi.model.train import penetration_loss

    occ = torch.zeros((2,) + GRID_SHAPE, dtype=torch.uint8)
    occ[:, 0:8, 20:30, 20:30] = 1                                 # the box of the test above
    gt = torch.zeros(2, 4, 22, 3)
    gt[..., 0], gt[..., 2] = -1.5, 0.3                            # every joint 1.5 m left of the box, 0.3 m up
    keep = torch.tensor([True, True])
    assert float(penetration_loss(gt, gt, occ, keep)) == 0.0
    pred = gt.clone()
    pred[0, 1, :, 0] = 0.1                                        # one frame of window 0 inside the box
    inside = float(penetration_loss(pred, gt, occ, keep))
    assert inside > 0
    assert float(penetration_loss(pred, gt, occ, torch.tensor([False, True]))) == 0.0   # scene not seen
    assert float(penetration_loss(pred, pred, occ, keep)) == 0.0  # the truth itself sits there: free
    pred.requires_grad_(True)
    penetration_loss(pred, gt, occ, keep).backward()
    assert pred.grad[0, 1, :, :2].abs().sum() > 0 and pred.grad[1].abs().sum() == 0


def test_shortcut_rooms_are_drawn_more_often():
    from scenemi.model.train import batch_sampler

    class Rooms:
        def __len__(self):
            return 100

        def window_room_kinds(self):
            return ["shortcut"] * 10 + ["around"] * 40 + [None] * 50

    tc = TRAIN_PRESETS["tiny"].replace(steps=400, batch_size=32, shortcut_boost=9.0)
    drawn = np.concatenate(list(batch_sampler(Rooms(), tc, 0)))
    assert abs(np.mean(drawn < 10) - 0.5) < 0.03                  # 10 windows x 9 against 90 x 1
    with pytest.raises(ValueError, match="window_room_kinds"):
        batch_sampler(MotionWindowDataset([synthetic_motion(121, seed=1)]), tc, 0)
    with pytest.raises(ValueError, match="shortcut_boost"):
        TRAIN_PRESETS["tiny"].replace(shortcut_boost=0.0)


def test_source_balance_needs_named_sources(tmp_path, clip):
    tc = TRAIN_PRESETS["tiny"].replace(steps=2, balance_sources=0.5)
    with pytest.raises(ValueError, match="window_sources"):
        train(MotionWindowDataset([clip]), "tiny", tc, tmp_path, progress=False, device="cpu")
    with pytest.raises(ValueError, match="balance_sources"):
        TRAIN_PRESETS["tiny"].replace(balance_sources=1.5)


@pytest.mark.parametrize("augmented", [False, True, "balanced"])
def test_resume_continues_exactly(tmp_path, clip, augmented):
    if augmented == "balanced":   # source-balanced draws, seeded by the step: resumable too
        ds = TwoSourceWindows([synthetic_motion(200, seed=5), clip], stride=20)
        assert ds.window_sources().count("small") == 1 and len(ds) > 3
    else:
        ds = MotionWindowDataset([clip] if not augmented else [synthetic_motion(170, seed=4)], stride=20)
    tc = TRAIN_PRESETS["tiny"].replace(steps=6, log_every=1)
    if augmented == "balanced":
        tc, augmented = tc.replace(balance_sources=1.0), False
    if augmented:   # bones and tempo drawn from the step's generator: a resumed run draws the same
        tc = tc.replace(aug_bone_global=0.1, aug_bone_part=0.05, aug_speed_min=0.8, aug_speed_max=1.25,
                        aug_p_time_warp=1.0)
    train(ds, "tiny", tc, tmp_path / "a", progress=False, device="cpu")
    if augmented:   # a chunk that stops on its time budget (after its first step), then resumes
        out = train(ds, "tiny", tc, tmp_path / "b", progress=False, device="cpu", max_seconds=0.0)
        assert out["steps"] == 1 and out["total_steps"] == 6
        assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["step"] == 1
    else:
        train(ds, "tiny", tc.replace(steps=4), tmp_path / "b", progress=False, device="cpu")
    train(ds, None, tc, tmp_path / "b", resume=tmp_path / "b" / "checkpoint.pt", progress=False, device="cpu")
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert a["step"] == b["step"] == 6
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
        torch.testing.assert_close(a["ema"][k], b["ema"][k], rtol=0, atol=0)
    with pytest.raises(InputError, match=r"checkpoint.pt: checkpoint configuration does not match the requested one: .*base_width"):
        train(ds, "cpu", tc.replace(steps=8), tmp_path / "b", resume=tmp_path / "b" / "checkpoint.pt", progress=False)
    other = MotionWindowDataset([clip, synthetic_motion(170, seed=9)], stride=20)    # not the run's windows
    with pytest.raises(InputError, match=rf"trained on {len(ds)} windows, this dataset has {len(other)}"):
        train(other, None, tc.replace(steps=8), tmp_path / "b", resume=tmp_path / "b" / "checkpoint.pt",
              progress=False, device="cpu")


def test_init_starts_from_weights(tmp_path, clip):
    ds = MotionWindowDataset([clip])
    tc = TRAIN_PRESETS["tiny"].replace(steps=5, log_every=1)
    train(ds, "tiny", tc, tmp_path / "a", progress=False, device="cpu")
    # lr 0: the new run keeps the initial weights exactly (its EMA too); a fresh net would not match
    res = train(ds, None, tc.replace(lr=0.0, warmup_steps=0), tmp_path / "b", init=tmp_path / "a" / "model.safetensors",
                progress=False, device="cpu")
    from scenemi.model.checkpoint import load_checkpoint

    a = load_checkpoint(tmp_path / "a" / "model.safetensors")["model"]
    b = load_checkpoint(tmp_path / "b" / "model.safetensors")["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    assert res["start_step"] == 0
    # the new run's files carry the first run as stage 1 of their history
    from scenemi.model.checkpoint import training_history

    for f in ("checkpoint.pt", "model.safetensors"):
        hist = training_history(load_checkpoint(tmp_path / "b" / f))
        assert [h["steps"] for h in hist] == [5, 5]
        assert [h["train_config"]["lr"] for h in hist] == [tc.lr, 0.0]
    with pytest.raises(InputError, match="does not match the requested one"):
        train(ds, "cpu", tc, tmp_path / "c", init=tmp_path / "a" / "model.safetensors", progress=False)
    with pytest.raises(ValueError, match="exclusive"):
        train(ds, None, tc, tmp_path / "c", init=tmp_path / "a" / "model.safetensors",
              resume=tmp_path / "a" / "checkpoint.pt", progress=False)


def test_cli_train_and_sample(tmp_path):
    m = synthetic_motion(150, seed=4)
    save_motion(tmp_path / "walk.npz", m)
    p = argparse.ArgumentParser(prog="scenemi")
    sub = p.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_sample_parser(sub)
    a = p.parse_args(["train", str(tmp_path), "--out", str(tmp_path / "run"), "--config", "tiny", "--steps", "3",
                      "--log-every", "1", "--no-progress", "--device", "cpu"])
    res = a.func(a)
    json.dumps(res)
    assert res["steps"] == 3 and res["windows"] == 2 and (tmp_path / "run" / "model.safetensors").is_file()
    a = p.parse_args(["train", str(tmp_path / "walk.npz"), "--out", str(tmp_path / "run"), "--steps", "4",
                      "--resume", str(tmp_path / "run" / "checkpoint.pt"), "--no-progress", "--device", "cpu"])
    res = a.func(a)
    assert res["start_step"] == 3 and res["steps"] == 4 and res["config"] == "tiny"
    a = p.parse_args(["train", str(tmp_path / "walk.npz"), "--out", str(tmp_path / "tuned"), "--steps", "2",
                      "--init", str(tmp_path / "run" / "model.safetensors"), "--no-progress", "--device", "cpu"])
    res = a.func(a)
    assert res["start_step"] == 0 and res["steps"] == 2 and res["config"] == "tiny"
    a = p.parse_args(["sample", "--keyframes", str(tmp_path / "walk.npz"), "--model", str(tmp_path / "run" / "model.safetensors"),
                      "--out", str(tmp_path / "out.npz"), "--every", "15", "--steps", "3", "--t-star", "0",
                      "--no-progress", "--device", "cpu"])
    res = a.func(a)
    json.dumps(res)
    assert res["frames"] == 150 and res["keys"] == 11 and res["windows"] == 2 and res["max_key_error_m"] < 1e-5
    assert (tmp_path / "out.npz").is_file()
    a = p.parse_args(["sample", "--keyframes", str(tmp_path / "walk.npz"), "--model", str(tmp_path / "run" / "model.safetensors"),
                      "--out", str(tmp_path / "bad.npz"), "--keys", "3"])
    with pytest.raises(InputError, match="walk.npz: holds 1 key pose.*at least two"):
        a.func(a)
    assert not (tmp_path / "bad.npz").exists()
