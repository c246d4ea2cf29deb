"""The SceneMI checkpoint shipped in the package: it loads, is the default model, and in-betweens
real mocap: 4 s of a Bandai walk from the corpus's test split (never trained on)."""
import json
from pathlib import Path

import numpy as np
import pytest

from scenemi.core import metrics as M
from scenemi.core.baselines import interpolate, noisy_keys
from scenemi.core.body import ASSET_DIR
from scenemi.model.checkpoint import SHIPPED_CHECKPOINT, default_checkpoint, load_checkpoint, load_model, training_history
from scenemi.core.retarget import import_motion
from scenemi.model.footlock import detect_plants, foot_lock_motion
from scenemi.model import sampler
from scenemi.model.sampler import inbetween
from scenemi.model.seams import smooth_seams_motion
from scenemi.core.skeleton import FOOT_JOINTS

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="module")
def shipped():
    return load_model(SHIPPED_CHECKPOINT)


@pytest.fixture(scope="module")
def walk():
    m = import_motion(FIXTURES / "mocap" / "bandai_walk_normal_125.bvh")
    return m.slice(0, 121)


def test_shipped_checkpoint_and_card(shipped, monkeypatch):
    assert SHIPPED_CHECKPOINT.stat().st_size < 50e6
    assert shipped.config.name == "cpu" and shipped.step >= 1000
    entry = json.loads((ASSET_DIR / "MANIFEST.json").read_text())["assets"][SHIPPED_CHECKPOINT.name]
    assert "CC BY-NC" in entry["licence"] and "train_corpus.py" in entry["rebuild"]
    card = (ASSET_DIR / "scenemi_cpu.md").read_text()
    stages = training_history(load_checkpoint(SHIPPED_CHECKPOINT))
    total = sum(h["steps"] for h in stages)
    assert "## Data" in card and "## Licence" in card and f"trained for {total:,} steps" in card
    assert card.count("### Stage") == len(stages)
    monkeypatch.delenv("SCENEMI_CHECKPOINT", raising=False)
    assert default_checkpoint() == SHIPPED_CHECKPOINT


def test_shipped_model_inbetweens_real_mocap(shipped, walk):
    keys = np.arange(0, 121, 15)                                   # 0, 15, ..., 120
    kin = noisy_keys(walk, keys, 1.0, seed=0)
    out = inbetween(kin, keys, model=shipped, steps=20, seed=0)
    assert len(out) == 121 and np.isfinite(out.joints).all()
    err = lambda m: float(np.linalg.norm(m.joints - walk.joints, axis=-1).mean())  # noqa: E731
    lerp = interpolate(kin, keys)
    # from noisy keys every 15 frames: nearer the truth than interpolation of the same keys
    # (2.7 vs 5.6 cm seen), keys within 3 cm (1.8 seen)
    assert err(out) < 0.8 * err(lerp), (err(out), err(lerp))
    assert M.mpje_key(out.joints, walk.joints, keys) < 0.03
    # and it steps like the real walk instead of gliding: feet planted (skating 0.05 vs 0.83 seen),
    # jerk within 25% of the truth's (93 vs 119 m/s^3 seen; 120 before the seam smoothing and the
    # foot-contact clean-up)
    fs_out, fs_lerp = M.foot_skating(out.joints, 30.0), M.foot_skating(lerp.joints, 30.0)
    assert fs_out < 0.25 * fs_lerp, (fs_out, fs_lerp)
    j_gt, j_out = M.jerk(walk.joints, 30.0), M.jerk(out.joints, 30.0)
    assert abs(j_out / j_gt - 1) < 0.25, (j_out, j_gt)
    # its own warning signal: the distance from the (noisy) keys it was given, at the key frames
    dep = float(np.linalg.norm(out.joints[keys] - kin.joints[keys], axis=-1).mean())
    assert out.meta["key_departure_m"] == pytest.approx(dep, abs=1e-6) and dep < sampler.KEY_DEPARTURE_WARN_M


def test_a_result_far_from_its_keys_is_reported(shipped, walk, monkeypatch, caplog):
    keys = np.arange(0, 121, 15)
    kin = noisy_keys(walk, keys, 1.0, seed=0)
    monkeypatch.setattr(sampler, "KEY_DEPARTURE_WARN_M", 0.001)
    with caplog.at_level("WARNING", logger="scenemi"):
        out = inbetween(kin, keys, model=shipped, steps=5, seed=0)
    assert out.meta["key_departure_m"] > 0.001
    assert "departs from its key poses by" in caplog.text and "interpolating the keys" in caplog.text


def test_seam_smoothing_and_foot_lock_are_the_default_post_processes(shipped, walk):
    keys = np.arange(0, 121, 15)
    kin = noisy_keys(walk, keys, 1.0, seed=0)
    out = inbetween(kin, keys, model=shipped, steps=20, seed=0)
    raw = inbetween(kin, keys, model=shipped, steps=20, seed=0, seam_smoothing=False, foot_lock=False)
    assert "foot_lock" in out.meta and "seam_smoothing" in out.meta
    assert "foot_lock" not in raw.meta and "seam_smoothing" not in raw.meta
    assert np.allclose(foot_lock_motion(smooth_seams_motion(raw)).local_rotmats, out.local_rotmats, atol=1e-12)
    assert np.array_equal(smooth_seams_motion(raw).transl, out.transl)
    # the network's kinks at the keys: jerk over the 4-frame spans that hold a key, against the
    # truth's (raw 2.0x, smoothed 0.6x seen)
    inner = keys[1:-1]

    def jerk_at_keys(m):
        d = np.linalg.norm(np.diff(m.joints, 3, axis=0), axis=-1).mean(-1)
        return float(d[np.concatenate([inner - 2, inner - 1])].mean())
    assert jerk_at_keys(raw) > 1.5 * jerk_at_keys(walk) and jerk_at_keys(out) < 1.2 * jerk_at_keys(walk), (
        jerk_at_keys(raw), jerk_at_keys(out), jerk_at_keys(walk))
    # planted toes (the truth's plants) slide less after the clean-up (median 0.001 vs 0.17 m/s seen;
    # the truth's 0.03)
    toe = list(FOOT_JOINTS)
    planted = np.stack([detect_plants(walk.joints[:, f], 30.0) for f in toe], 1)
    speed = lambda m: float(np.median((np.linalg.norm(np.gradient(m.joints[:, toe, :2], axis=0), axis=-1) * 30.0)[planted]))  # noqa: E731
    assert speed(out) < 0.5 * speed(raw), (speed(out), speed(raw))


def test_cli_sample_uses_the_shipped_model(tmp_path, fixtures, monkeypatch):
    import argparse

    from scenemi.model.cli_model import add_sample_parser

    monkeypatch.delenv("SCENEMI_CHECKPOINT", raising=False)
    p = argparse.ArgumentParser(prog="scenemi")
    add_sample_parser(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(["sample", "--keyframes", str(fixtures / "mocap" / "bandai_walk_normal_125.bvh"), "--every", "15",
                      "--out", str(tmp_path / "walk.bvh"), "--steps", "10", "--t-star", "0", "--no-progress",
                      "--device", "cpu"])
    res = a.func(a)
    assert res["frames"] == 125 and res["keys"] == 10 and res["max_key_error_m"] < 1e-4   # T* = 0: keys met
    assert (tmp_path / "walk.bvh").read_text().startswith("HIERARCHY")
    assert res["foot_lock"]["speed"] == 1.5 and len(res["foot_lock"]["planted_fraction"]) == 2
    a = p.parse_args(["sample", "--keyframes", str(fixtures / "mocap" / "bandai_walk_normal_125.bvh"), "--every", "15",
                      "--out", str(tmp_path / "raw.npz"), "--steps", "10", "--no-foot-lock", "--no-progress",
                      "--device", "cpu"])
    res = a.func(a)
    assert res["foot_lock"] is False and res["seam_smoothing"]["half_width"] == 8
    a = p.parse_args(["sample", "--keyframes", str(fixtures / "mocap" / "bandai_walk_normal_125.bvh"), "--every", "15",
                      "--out", str(tmp_path / "raw.npz"), "--steps", "10", "--no-seam-smoothing", "--no-progress",
                      "--device", "cpu"])
    assert a.func(a)["seam_smoothing"] is False


def test_manifest_rebuild_matches_the_stages(shipped):
    """The manifest's entry is that of the shipped file (its sha256), and its rebuild command has
    one training command per stage the file carries, with that stage's steps and learning rate,
    each later stage starting from the one before (a stale manifest after a re-train fails here)."""
    from scenemi.core.io import sha256_file

    stages = training_history(load_checkpoint(SHIPPED_CHECKPOINT))
    entry = json.loads((ASSET_DIR / "MANIFEST.json").read_text())["assets"][SHIPPED_CHECKPOINT.name]
    assert entry["sha256"] == sha256_file(SHIPPED_CHECKPOINT)
    train = [c for c in entry["rebuild"].split(" && ") if "scripts/train_corpus.py" in c]
    assert len(train) == len(stages)
    for k, (cmd, st) in enumerate(zip(train, stages)):
        tc = st["train_config"]
        assert f"--steps {tc['steps']} " in cmd and f"--lr {tc['lr']} " in cmd, (k, cmd)
        assert ("--init" not in cmd) if k == 0 else (f"--init runs/stage{k}/model.safetensors" in cmd)
    assert entry["rebuild"].split(" && ")[-1].startswith("python scripts/ship_checkpoint.py")