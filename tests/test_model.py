"""The SceneMI network, guidance, imputation, autoregressive windows, bad input and checkpoints."""
import logging

import numpy as np
import pytest
import torch
import trimesh

import scenemi
from scenemi.model.checkpoint import (FORMAT, ModelBundle, Stats, compare_configs, export_safetensors, load_model,
                                save_checkpoint)
from scenemi.errors import InputError
from scenemi.core.motion import Motion
from scenemi.model.nn import CONFIGS, ModelConfig, SceneMIDenoiser, key_interpolation, parameter_counts
from scenemi.model.sampler import WindowBatch, guided_x0, inbetween, plan_windows, sample_windows
from scenemi.core.scene import Scene
from scenemi.model.scene_features import NO_SCENE_MESSAGE
from scenemi.data.synthetic import synthetic_motion

TINY = CONFIGS["tiny"]



def randomised(cfg=TINY, seed=0) -> ModelBundle:
    """An untrained bundle whose zero-initialised layers are given small random weights, so the
    conditioning paths matter (a freshly initialised SceneMI net outputs exactly zero)."""
    torch.manual_seed(seed)
    net = SceneMIDenoiser(cfg).eval()
    with torch.no_grad():
        for p in net.parameters():
            if not p.any():
                p.normal_(0, 0.05)
    return ModelBundle(net, cfg, Stats.identity())


@pytest.fixture(scope="module")
def bundle():
    return randomised()


@pytest.fixture(scope="module")
def clip():
    return synthetic_motion(121, seed=7)


def copy_motion(m):
    return Motion(m.local_rotmats.copy(), m.transl.copy(), m.skeleton, m.fps)


def window_batch(B=3, N=121, seed=0, has_scene=(True, False, True)):
    g = torch.Generator().manual_seed(seed)
    mask = torch.zeros(B, N, dtype=torch.bool)
    mask[:, ::30] = True
    mask[:, -1] = True
    keys = torch.randn(B, N, 201, generator=g) * mask[..., None]
    bps = torch.randn(B, N, 64, 3, generator=g) * mask[..., None, None]
    occ = (torch.rand(B, 24, 48, 48, generator=g) < 0.05).to(torch.uint8)
    return WindowBatch(keys, mask, bps, torch.rand(B, 7, generator=g), occ, torch.tensor(has_scene[:B]))


def test_key_interpolation():
    x = torch.zeros(2, 7, 2)
    mask = torch.zeros(2, 7, dtype=torch.bool)
    mask[0, [1, 5]] = True
    x[0, 1], x[0, 5] = torch.tensor([1.0, -2.0]), torch.tensor([5.0, 2.0])
    x[0, 3] = 100.0                                          # not a key: ignored
    out = key_interpolation(x, mask)
    expect = torch.tensor([[1, -2], [1, -2], [2, -1], [3, 0], [4, 1], [5, 2], [5, 2]], dtype=torch.float32)
    torch.testing.assert_close(out[0], expect)               # held before the first / after the last key
    assert not out[1].any()                                  # no keys at all: zeros
    one = torch.zeros(1, 7, dtype=torch.bool)
    one[0, 4] = True
    torch.testing.assert_close(key_interpolation(x[:1] + 3.0, one), torch.full((1, 7, 2), 3.0))
    with pytest.raises(ValueError, match="key_prior"):
        ModelConfig(key_prior="cubic")


def test_parameter_counts():
    counts = {k: parameter_counts(k) for k in CONFIGS}
    for c in counts.values():
        assert c["total"] == c["unet"] + c["scene_vit"] + c["bps_mlp"] + c["embeddings"]
    assert 250e6 < counts["paper"]["unet"] < 300e6 and 50e6 < counts["paper"]["scene_vit"] < 60e6
    assert 5e6 < counts["cpu"]["unet"] < 8e6 and counts["cpu"]["total"] < 9e6
    assert counts["tiny"]["total"] < 1e6
    assert counts["cpu"]["total"] == sum(p.numel() for p in SceneMIDenoiser(CONFIGS["cpu"]).parameters())


def test_forward_shapes_zero_init_and_padding():
    net = SceneMIDenoiser(TINY).eval()
    wb = window_batch()
    with torch.no_grad():
        emb = net.encode_scene(wb.occupancy)
        assert emb.shape == (3, TINY.vit_out)
        out = net(wb.keys, torch.tensor([0, 500, 999]), wb.mask, wb.bps, wb.shape, emb, wb.has_scene.float())
    assert out.shape == (3, 121, 201)
    # zero-initialised output conv: a fresh net is exactly the interpolation of its keys ...
    torch.testing.assert_close(out, key_interpolation(wb.keys, wb.mask), rtol=0, atol=0)
    # ... and, without the key prior (the paper's parametrisation), exactly zero
    plain = SceneMIDenoiser(TINY.replace(key_prior="none")).eval()
    with torch.no_grad():
        out = plain(wb.keys, torch.tensor([0, 500, 999]), wb.mask, wb.bps, wb.shape, emb, wb.has_scene.float())
    assert not out.any()
    with pytest.raises(ValueError, match="longer"):
        net(torch.zeros(1, 129, 201), torch.zeros(1, dtype=torch.long), torch.zeros(1, 129), torch.zeros(1, 129, 64, 3),
            torch.zeros(1, 7), None, torch.zeros(1))


def test_conditioning_paths(bundle):
    net, wb = bundle.net, window_batch(B=1, has_scene=(True,))
    t = torch.tensor([400])
    with torch.no_grad():
        emb = net.encode_scene(wb.occupancy)
        f = lambda **kw: net(kw.get("x", wb.keys), t, wb.mask, kw.get("bps", wb.bps), kw.get("shape", wb.shape),  # noqa: E731
                             emb, kw.get("keep", torch.ones(1)))
        base = f()
        assert not torch.allclose(base, f(keep=torch.zeros(1)))            # the global scene matters
        assert not torch.allclose(base, f(shape=wb.shape + 0.1))           # the body shape matters
        assert not torch.allclose(base, f(bps=wb.bps * 0.5))               # the local scene matters
        junk = wb.bps + torch.randn_like(wb.bps) * (~wb.mask)[..., None, None]
        torch.testing.assert_close(base, f(bps=junk))                      # ... at key frames only


def test_guidance_batches_the_two_passes(bundle):
    net, wb = bundle.net, window_batch()
    x = torch.randn(3, 121, 201, generator=torch.Generator().manual_seed(3))
    t = torch.tensor([999, 10, 500])
    with torch.no_grad():
        emb = net.encode_scene(wb.occupancy)
        cond = net(x, t, wb.mask, wb.bps, wb.shape, emb, wb.has_scene.float())
        unc = net(x, t, wb.mask, wb.bps, wb.shape, emb, torch.zeros(3))
        torch.testing.assert_close(guided_x0(net, x, t, wb, emb, 1.0), cond)            # w = 1: conditional
        torch.testing.assert_close(guided_x0(net, x, t, wb, emb, 0.0)[[0, 2]], unc[[0, 2]], rtol=1e-5, atol=1e-5)
        g = guided_x0(net, x, t, wb, emb, 2.5)
    exp = 2.5 * cond - 1.5 * unc
    torch.testing.assert_close(g[[0, 2]], exp[[0, 2]], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(g[1], unc[1])                  # no scene: conditional == unconditional


def test_sampling_is_deterministic_and_batch_independent(bundle):
    wb = window_batch()
    a = sample_windows(bundle, wb, steps=4, seed=5)
    b = sample_windows(bundle, wb, steps=4, seed=5)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    one = WindowBatch(*(getattr(wb, k)[1:2] for k in ("keys", "mask", "bps", "shape", "occupancy", "has_scene")))
    c = sample_windows(bundle, one, steps=4, seed=6)          # window 1 has seed 5 + 1 in the batch
    torch.testing.assert_close(c[0], a[1], rtol=1e-4, atol=1e-4)
    assert not torch.allclose(sample_windows(bundle, wb, steps=4, seed=9), a)


def test_full_ancestral_sampler_runs_every_step():
    cfg = TINY.replace(noise_aware=False)
    stub = ModelBundle(KeyInterpolator(cfg), cfg, Stats.identity())
    wb = window_batch(B=1, has_scene=(False,))
    out = sample_windows(stub, wb, steps=1000, seed=0)             # eta defaults to 1: DDPM ancestral
    with torch.no_grad():
        exp = stub.net(wb.keys, None, wb.mask, None, None, None, None)
    torch.testing.assert_close(out, exp)


def test_t_star_zero_meets_clean_keys_exactly(bundle, clip):
    keys = [0, 17, 40, 41, 90, 120]
    out = inbetween(clip, keys, model=bundle, steps=5, t_star=0, seed=1)
    assert len(out) == 121 and out.meta["t_star"] == 0
    np.testing.assert_array_equal(out.local_rotmats[keys], clip.local_rotmats[keys])
    np.testing.assert_array_equal(out.transl[keys], clip.transl[keys])
    np.testing.assert_allclose(out.joints[keys], clip.joints[keys], atol=1e-12)
    # rotations and positions agree: joints are FK of the result's rotations on the subject skeleton
    from scenemi.core.skeleton import fk_numpy

    np.testing.assert_allclose(out.joints, fk_numpy(out.local_rotmats, out.transl, clip.skeleton), atol=1e-12)
    # with T* = 20 the interior keys are denoised freely at the end; the pinned ends stay exact
    out20 = inbetween(clip, keys, model=bundle, steps=5, t_star=20, seed=1)
    np.testing.assert_array_equal(out20.transl[[0, 120]], clip.transl[[0, 120]])
    assert not np.allclose(out20.transl[[17, 40, 90]], clip.transl[[17, 40, 90]])
    # the same keys given as the key poses only, in the order of key_indices
    poses = {"local_rotmats": clip.local_rotmats[keys], "transl": clip.transl[keys]}
    out_b = inbetween(poses, keys, model=bundle, steps=5, t_star=0, seed=1, skeleton=clip.skeleton)
    np.testing.assert_allclose(out_b.joints, out.joints, atol=1e-9)


def test_scene_or_not(bundle, clip, caplog):
    keys = [0, 60, 120]
    none = inbetween(clip, keys, model=bundle, steps=3, seed=2)
    assert none.meta["scene"] == "none" and NO_SCENE_MESSAGE == none.meta["scene_note"]
    with caplog.at_level(logging.WARNING, logger="scenemi"):
        empty = inbetween(clip, keys, scene=Scene.empty(), model=bundle, steps=3, seed=2)
    assert NO_SCENE_MESSAGE in caplog.text
    np.testing.assert_allclose(empty.joints, none.joints, atol=1e-9)
    box = trimesh.creation.box(bounds=[[0.5, -0.5, 0.0], [1.5, 0.5, 1.0]])
    with_box = inbetween(clip, keys, scene=Scene.from_mesh(box), model=bundle, steps=3, seed=2)
    assert with_box.meta["scene"] == "given"
    assert not np.allclose(with_box.joints, none.joints)


def test_bad_input(bundle, clip, monkeypatch):
    with pytest.raises(InputError, match="at least two key frames"):
        inbetween(clip, [5], model=bundle)
    with pytest.raises(InputError, match="outside the sequence"):
        inbetween(clip, [0, 130], model=bundle, length=121)
    with pytest.raises(InputError, match="outside the sequence"):
        inbetween(clip, [-1, 10], model=bundle)
    with pytest.raises(InputError, match="duplicate"):
        inbetween(clip, [0, 10, 10], model=bundle)
    bad = copy_motion(clip)
    bad.transl[30] = np.nan
    with pytest.raises(InputError, match=r"key frames \[30\] contain NaN"):
        inbetween(bad, [0, 30, 60], model=bundle)
    bad.transl[30] = 0.0
    bad.local_rotmats[60, 4] *= 2.0
    with pytest.raises(InputError, match="not rotations"):
        inbetween(bad, [0, 30, 60], model=bundle)
    slow = copy_motion(clip)
    slow.fps = 10.0
    with pytest.raises(InputError, match="fps"):
        inbetween(slow, [0, 60], model=bundle)
    with pytest.raises(InputError, match="steps"):
        inbetween(clip, [0, 60], model=bundle, steps=0)
    with pytest.raises(InputError, match="t_star"):
        inbetween(clip, [0, 60], model=bundle, t_star=1000)
    monkeypatch.delenv("SCENEMI_CHECKPOINT", raising=False)
    monkeypatch.setattr("scenemi.model.checkpoint.SHIPPED_CHECKPOINT", scenemi.core.body.ASSET_DIR / "absent.safetensors")
    with pytest.raises(InputError, match="no SceneMI model"):
        inbetween(clip, [0, 60])
    with pytest.raises(InputError, match="checkpoint not found"):
        inbetween(clip, [0, 60], model="does/not/exist.pt")


class KeyInterpolator(torch.nn.Module):
    """A stand-in denoiser that predicts the piecewise-linear interpolation of the imputed keys
    (held before the first and after the last): it isolates the window plumbing from learning."""

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def encode_scene(self, occ, grid_centre=None):
        return torch.zeros(occ.shape[0], self.cfg.vit_out)

    def forward(self, x, t, mask, bps, shape, scene_emb, keep):
        return key_interpolation(x, mask)                 # tested on its own in test_key_interpolation


def frame_steps(j):
    return np.linalg.norm(np.diff(j, axis=0), axis=-1).max(-1)        # (T-1,) largest joint move per frame


def test_autoregressive_400_frames_meets_keys_without_seams():
    cfg = TINY.replace(noise_aware=False)
    stub = ModelBundle(KeyInterpolator(cfg), cfg, Stats.identity())
    gt = synthetic_motion(400, seed=11)
    keys = sorted(set(range(0, 400, 15)) | {399})
    out = inbetween(gt, keys, model=stub, steps=4, seed=0)
    assert len(out) == 400 and out.meta["windows"] == 6
    assert out.meta["window_starts"] == plan_windows(400, 121) == [0, 61, 122, 183, 244, 279]
    # the last frame each window inherited: the previous window's last key (the frames after it are made anew)
    assert out.meta["window_seams"] == [120, 180, 240, 300, 360]
    np.testing.assert_allclose(out.joints[keys], gt.joints[keys], atol=1e-9)
    steps = frame_steps(out.joints)
    seams = set()
    for s in out.meta["window_starts"][1:]:
        seams |= {s - 1, s, s + 59, s + 60}
    seams = sorted(f for f in seams if 0 <= f < len(steps))
    other = np.delete(steps, seams)
    assert steps[seams].max() <= frame_steps(gt.joints).max()
    assert steps[seams].max() <= other.max()
    # a real (random-weight) network over the same timeline: the length and the exact keys at T* = 0
    out = inbetween(gt, keys, model=randomised(), steps=2, t_star=0, seed=0)
    assert len(out) == 400
    np.testing.assert_allclose(out.joints[keys], gt.joints[keys], atol=1e-9)
    # shorter than a window: one window, the frames past the end dropped
    short = inbetween(gt.slice(0, 50), [0, 20, 49], model=stub, steps=2)
    assert len(short) == 50 and short.meta["windows"] == 1


def test_a_window_does_not_pass_on_the_frames_after_its_last_key():
    # keys 0 and 105 in the first window (0-120); the next key, 125, is 1 m further on. The stub
    # holds the pose after a window's last key, so frames 106-120 of window 0 stand still: were
    # they inherited, window 1 would have to cover the metre in the 5 frames 120-125.
    cfg = TINY.replace(noise_aware=False)
    stub = ModelBundle(KeyInterpolator(cfg), cfg, Stats.identity())
    gt = synthetic_motion(200, seed=3)
    tr = gt.transl.copy()
    tr[125:] += [1.0, 0.0, 0.0]
    gt = Motion(gt.local_rotmats, tr, gt.skeleton, gt.fps)
    keys = [0, 105, 125, 199]
    out = inbetween(gt, keys, model=stub, steps=4, seed=0, seam_smoothing=False, foot_lock=False)
    assert out.meta["window_seams"][0] == 105                     # window 1 inherited up to key 105 only
    root = out.joints[105:126, 0, 0]
    assert np.diff(root).max() < 1.5 * (root[-1] - root[0]) / 20   # the metre spread over 20 frames


class Evil:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_checkpoints(tmp_path, bundle, clip):
    keys = [0, 60, 120]
    ref = inbetween(clip, keys, model=bundle, steps=3, seed=4)
    pt = tmp_path / "ck.pt"
    save_checkpoint(pt, model_config=bundle.config, stats=bundle.stats, model_state=bundle.net.state_dict(),
                    ema_state=bundle.net.state_dict(), optimizer_state={"state": {}, "param_groups": []}, step=7)
    b2 = load_model(pt)                                           # torch.load(weights_only=True)
    assert b2.step == 7 and b2.config == bundle.config
    np.testing.assert_allclose(inbetween(clip, keys, model=b2, steps=3, seed=4).joints, ref.joints, atol=1e-6)
    st = tmp_path / "w.safetensors"
    export_safetensors(st, b2)
    b3 = scenemi.load_model(st)
    np.testing.assert_allclose(inbetween(clip, keys, model=str(st), steps=3, seed=4).joints, ref.joints, atol=1e-6)
    assert b3.config == bundle.config
    # a file that would run code when unpickled is refused
    evil = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "format_version": 1, "x": Evil()}, evil)
    with pytest.raises(InputError, match="evil.pt: not a loadable SceneMI checkpoint"):
        load_model(evil)
    # a configuration that does not match the code: the file and the keys are named
    obj = torch.load(pt, weights_only=True)
    obj["model_config"]["attention_heads"] = 4
    del obj["model_config"]["kernel_size"]
    torch.save(obj, tmp_path / "old.pt")
    with pytest.raises(InputError, match=r"old.pt: .*unknown keys \['attention_heads'\], missing keys \['kernel_size'\]"):
        load_model(tmp_path / "old.pt")
    # weights of another size under the same keys
    obj = torch.load(pt, weights_only=True)
    obj["model_config"]["base_width"] = 24
    torch.save(obj, tmp_path / "wide.pt")
    with pytest.raises(InputError, match="wide.pt: weights do not match the configuration: .*shape mismatch"):
        load_model(tmp_path / "wide.pt")
    with pytest.raises(InputError, match=r"base_width: checkpoint 16 vs requested 64"):
        compare_configs(pt, bundle.config, CONFIGS["cpu"])
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.pt"):
        load_model(tmp_path / "junk.pt")
