"""Leave-keys-out validation (scenemi.model.keyval): which keys are held out, the fitted blend
weight, the blend itself, and the sampler falling back to interpolation when its network is wrong
between keys while keeping a network that is right."""
import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from scenemi.core.baselines import interpolate, noisy_keys
from scenemi.core.motion import Motion
from scenemi.core.retarget import import_motion
from scenemi.core.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from scenemi.model import keyval as KV
from scenemi.model.checkpoint import SHIPPED_CHECKPOINT, load_model
from scenemi.model.sampler import inbetween

FIXTURES = Path(__file__).parent / "fixtures"
KEYS = np.arange(0, 121, 15)


def test_thin_keys_holds_every_other_key_out_and_skips_long_gaps():
    kept, held = KV.thin_keys(KEYS)
    assert kept.tolist() == [0, 30, 60, 90, 120] and held.tolist() == [15, 45, 75, 105]
    kept, held = KV.thin_keys([0, 15, 30, 45])                       # the last key is always kept
    assert kept.tolist() == [0, 30, 45] and held.tolist() == [15]
    assert KV.thin_keys([0, 60, 120])[1].size == 0                  # a 120-frame gap says little about 60
    assert KV.thin_keys([0, 60, 120], max_gap=120)[1].tolist() == [60]
    assert KV.thin_keys([0, 120])[1].size == 0
    kept, held = KV.thin_keys([0, 15, 30, 200, 215, 230])           # only the held key inside a short gap
    assert held.tolist() == [15]


def test_blend_weight_is_the_least_squares_fit_and_local_in_time():
    rng = np.random.default_rng(0)
    T = 121
    ji, jn = rng.normal(size=(T, 22, 3)), rng.normal(size=(T, 22, 3))
    held = np.array([15, 45, 75, 105])
    a, info = KV.blend_weight(ji, jn, ji[held] + 0.3 * (jn[held] - ji[held]), held, T)
    np.testing.assert_allclose(a, 0.3, atol=1e-9)
    assert info["error_network_m"] > info["error_interpolation_m"] > 0 and info["held_keys"] == held.tolist()
    assert (KV.blend_weight(ji, jn, jn[held], held, T)[0] == 1).all()      # the network meets them: kept
    assert (KV.blend_weight(ji, jn, ji[held] - (jn[held] - ji[held]), held, T)[0] == 0).all()   # clipped at 0
    # the network right early on and wrong late: the weight follows, with sigma frames of reach
    held = np.array([15, 45, 315, 345])
    T = 361
    ji, jn = rng.normal(size=(T, 22, 3)), rng.normal(size=(T, 22, 3))
    jk = np.concatenate([jn[held[:2]], ji[held[2:]]])
    a, _ = KV.blend_weight(ji, jn, jk, held, T, sigma=30.0)
    assert a[:60].min() > 0.99 and a[300:].max() < 0.01 and 0.3 < a[180] < 0.7


def test_blend_goes_along_the_geodesic_and_keeps_the_networks_meta():
    T = 5
    sk = import_motion(FIXTURES / "mocap" / "bandai_walk_normal_125.bvh").skeleton
    Li = np.tile(np.eye(3), (T, 22, 1, 1))
    aa = np.zeros((T, 22, 3))
    aa[:, 3, 2] = 0.8                                                 # spine1 turned 0.8 rad about z
    Ln = axis_angle_to_matrix(aa)
    ip = Motion(Li, np.zeros((T, 3)), sk, 30.0)
    net = Motion(Ln, np.tile([1.0, 0.0, 0.0], (T, 1)), sk, 30.0, None, {"producer": "net"})
    a = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    out = KV.blend(ip, net, a)
    np.testing.assert_allclose(matrix_to_axis_angle(out.local_rotmats)[:, 3, 2], 0.8 * a, atol=1e-9)
    np.testing.assert_allclose(out.transl[:, 0], a)
    np.testing.assert_allclose(out.local_rotmats[-1], Ln[-1], atol=1e-12)
    assert out.meta["producer"] == "net"


@pytest.fixture(scope="module")
def shipped():
    return load_model(SHIPPED_CHECKPOINT)


@pytest.fixture(scope="module")
def walk():
    return import_motion(FIXTURES / "mocap" / "bandai_walk_normal_125.bvh").slice(0, 121)


def mpje(a, b):
    return float(np.linalg.norm(a.joints - b.joints, axis=-1).mean())


def test_a_network_wrong_between_keys_falls_back_to_interpolation(shipped, walk):
    torch.set_num_threads(1)
    broken = copy.deepcopy(shipped)
    with torch.no_grad():                                            # a residual far off between keys
        last = broken.net.unet.final[-1]
        last.weight.add_(0.05 * torch.randn(last.weight.shape, generator=torch.Generator().manual_seed(0)))
    kw = dict(model=broken, steps=10, seed=0, seam_smoothing=False, foot_lock=False)
    plain = inbetween(walk, KEYS, key_validation=False, **kw)
    checked = inbetween(walk, KEYS, **kw)
    ip = interpolate(walk, KEYS)
    info = checked.meta["key_validation"]
    assert info["error_network_m"] > 2 * info["error_interpolation_m"] and info["weight_mean"] < 0.3
    assert mpje(checked, walk) < 0.5 * mpje(plain, walk)
    assert mpje(checked, ip) < 0.3 * mpje(plain, ip)
    assert "key_validation" not in plain.meta
    ex = checked.meta["exact_frames"]
    assert ex == plain.meta["exact_frames"] and len(ex) >= 2                 # the pinned ends stay exact
    np.testing.assert_array_equal(checked.local_rotmats[ex], walk.local_rotmats[ex])
    np.testing.assert_array_equal(checked.transl[ex], walk.transl[ex])


def test_a_network_right_between_keys_is_kept(shipped, walk):
    """The shipped model on a walk of its own studio (test split): closer to the truth than
    interpolation at the held-out keys, so the weight stays high and the result barely moves."""
    torch.set_num_threads(1)
    kin = noisy_keys(walk, KEYS, 1.0, seed=0)
    kw = dict(model=shipped, steps=10, seed=0)
    plain = inbetween(kin, KEYS, key_validation=False, **kw)
    checked = inbetween(kin, KEYS, **kw)
    info = checked.meta["key_validation"]
    assert info["error_network_m"] < info["error_interpolation_m"] and info["weight_mean"] > 0.6
    assert info["kept_keys"] == [0, 30, 60, 90, 120]
    assert mpje(checked, walk) < mpje(interpolate(kin, KEYS), walk)
    assert mpje(checked, plain) < 0.01
    few = inbetween(kin, [0, 60, 120], **kw)                           # nothing to hold out: unchanged
    assert few.meta["key_validation"]["held_keys"] == []
    np.testing.assert_allclose(few.joints, inbetween(kin, [0, 60, 120], key_validation=False, **kw).joints)


def test_a_long_sequence_is_validated_window_by_window(shipped):
    """Several windows: the thinned run goes through the same windows, the weight varies along the
    sequence, and the keys met exactly (the pinned ends) stay so."""
    from scenemi.data.synthetic import synthetic_motion

    torch.set_num_threads(1)
    m = synthetic_motion(300, seed=2)
    keys = np.r_[np.arange(0, 300, 15), 299]
    out = inbetween(m, keys, model=shipped, steps=5, seed=0)
    info = out.meta["key_validation"]
    assert out.meta["windows"] >= 4 and len(out) == 300 and np.isfinite(out.joints).all()
    assert len(info["held_keys"]) == len(keys) // 2 and info["weight_min"] < info["weight_max"]
    ex = out.meta["exact_frames"]
    np.testing.assert_array_equal(out.transl[ex], m.transl[ex])
