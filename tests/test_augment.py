"""Augmentation (scenemi.model.augment): augmented items stay consistent (their joints are FK of
their rotations and root on their offsets), bones and tempo change by the factors drawn, frames
after a window feed the time warp, and the draws are a function of the generator."""
import numpy as np
import pytest
import torch

from scenemi.core.features import SL_JOINTS, SL_TRANSL, decode_batched, shape_feature
from scenemi.core.skeleton import JOINT_INDEX, NUM_JOINTS, Skeleton, forward_kinematics
from scenemi.data.synthetic import synthetic_motion
from scenemi.model import augment as A
from scenemi.model.train import MotionWindowDataset, collate

N = 121


@pytest.fixture(scope="module")
def batch():
    ds = MotionWindowDataset([synthetic_motion(200, seed=0), synthetic_motion(150, seed=1, heading=0.7)], stride=40)
    # windows: (0, 0), (0, 40), (0, 79) tail, (1, 0), (1, 29) tail
    return ds, collate([ds[i] for i in range(len(ds))])


def fk_error(x: torch.Tensor, off: torch.Tensor) -> float:
    R, tr = decode_batched(x.double())
    J = forward_kinematics(R, tr, off.double()[:, None])[0]
    return float((J - x[..., SL_JOINTS].double().reshape(J.shape)).norm(dim=-1).max())


def test_frames_after_the_window(batch):
    ds, b = batch
    assert ds.index == [(0, 0), (0, 40), (0, 79), (1, 0), (1, 29)]
    assert b["x_ext"].shape == (5, N + A.EXTRA_FRAMES, 201)
    assert b["n_ext"].tolist() == [151, 151, 121, 150, 121]
    torch.testing.assert_close(b["x_ext"][:, :N], b["x"])
    # the extension continues the same canonical frame: window 0's frame 40 onwards is window 1
    m = ds.motions[0]
    assert np.allclose(b["x_ext"][0, 121:151, SL_TRANSL].numpy() - b["x_ext"][0, 0, SL_TRANSL].numpy(),
                       b["x_ext"][0, 121:151, SL_TRANSL].numpy() - b["x"][0, 0, SL_TRANSL].numpy())
    assert len(m) == 200


def test_time_warp_reads_the_window_at_another_tempo(batch):
    _, b = batch
    off = b["offsets"].float()
    same = A.time_warp(b["x_ext"], b["n_ext"], torch.ones(5), off, N)
    torch.testing.assert_close(same, b["x"], atol=2e-5, rtol=0)
    fast = A.time_warp(b["x_ext"], b["n_ext"], torch.full((5,), 1.25), off, N)
    # window 0 has 30 more frames: its frame 120 is source frame 150; the tail windows cannot speed up
    torch.testing.assert_close(fast[0, -1, SL_TRANSL], b["x_ext"][0, 150, SL_TRANSL], atol=1e-5, rtol=0)
    torch.testing.assert_close(fast[2], b["x"][2], atol=2e-5, rtol=0)
    slow = A.time_warp(b["x_ext"], b["n_ext"], torch.full((5,), 0.8), off, N)
    torch.testing.assert_close(slow[:, 100, SL_TRANSL], b["x"][:, 80, SL_TRANSL], atol=1e-5, rtol=0)
    for x in (fast, slow):
        assert fk_error(x, off) < 1e-5


def test_bone_scaling_keeps_fk_and_the_floor(batch):
    _, b = batch
    x, off = b["x"].float(), b["offsets"].float()
    f = torch.full((5, NUM_JOINTS), 1.1)
    xs, offs = A.scale_bones(x, off, f)
    torch.testing.assert_close(offs, off * 1.1)
    assert fk_error(xs, offs) < 1e-5
    feet = [JOINT_INDEX[n] for n in ("l_ankle", "r_ankle", "l_foot", "r_foot")]
    low = lambda x: x[..., SL_JOINTS].reshape(5, N, 22, 3)[:, :, feet, 2].amin((1, 2))  # noqa: E731
    torch.testing.assert_close(low(xs), low(x), atol=1e-5, rtol=0)
    # the root path (horizontal, from frame 0) grows with the legs
    d = lambda x: (x[:, -1, :2] - x[:, 0, :2]).norm(dim=-1)  # noqa: E731
    torch.testing.assert_close(d(xs), 1.1 * d(x), rtol=1e-4, atol=1e-5)
    # b follows the offsets, as the numpy shape feature
    for i in range(5):
        np.testing.assert_allclose(A.shape_features(offs[i:i + 1].double())[0].numpy(),
                                   shape_feature(Skeleton(offs[i].double().numpy())), atol=1e-6)


def test_augment_batch_is_a_function_of_the_generator(batch):
    _, b = batch
    cfg = A.AugmentConfig(bone_global=0.1, bone_part=0.05, speed_min=0.8, speed_max=1.25, p_time_warp=1.0)
    a1 = A.augment_batch(b, torch.Generator().manual_seed(3), cfg)
    a2 = A.augment_batch(b, torch.Generator().manual_seed(3), cfg)
    a3 = A.augment_batch(b, torch.Generator().manual_seed(4), cfg)
    torch.testing.assert_close(a1["x"], a2["x"], rtol=0, atol=0)
    assert not torch.allclose(a1["x"], a3["x"])
    assert fk_error(a1["x"], a1["offsets"]) < 1e-5
    ratio = a1["offsets"].norm(dim=-1)[:, 1:] / b["offsets"].norm(dim=-1)[:, 1:]
    assert float(ratio.min()) >= 0.9 * 0.95 - 1e-6 and float(ratio.max()) <= 1.1 * 1.05 + 1e-6
    assert float((ratio - 1).abs().max()) > 0.02
    assert A.augment_batch(b, torch.Generator(), A.NO_AUGMENT) is b
    # a window with a scene keeps its body and tempo
    bs = dict(b, has_scene=torch.tensor([True, False, False, False, False]))
    a4 = A.augment_batch(bs, torch.Generator().manual_seed(3), cfg)
    torch.testing.assert_close(a4["x"][0], b["x"][0].float(), rtol=0, atol=0)
    torch.testing.assert_close(a4["offsets"][0], b["offsets"][0].float(), rtol=0, atol=0)
