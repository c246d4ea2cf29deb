"""Checkpoint selection on a held-out source: the score, and the run keeping its best weights."""
import json

import numpy as np
import pytest
import torch

from scenemi.data.synthetic import synthetic_motion
from scenemi.errors import InputError
from scenemi.model.checkpoint import load_checkpoint, load_model
from scenemi.model.select import HeldOutScore, cut_windows, key_frames
from scenemi.model.train import TRAIN_PRESETS, MotionWindowDataset, train


def test_windows_and_keys():
    assert key_frames(60).tolist() == [0, 60, 120] and key_frames(50).tolist() == [0, 50, 100, 120]
    clips = [synthetic_motion(250, seed=0), synthetic_motion(130, seed=1), synthetic_motion(100, seed=2)]
    for i, c in enumerate(clips):
        c.meta["clip_id"] = f"c{i}"
    wins = cut_windows(clips, 10)
    assert [n for n, _ in wins] == ["c0@0", "c0@121", "c1@0"] and all(len(w) == 121 for _, w in wins)
    assert [n for n, _ in cut_windows(clips, 2)] == ["c0@0", "c1@0"]       # spread, the ends kept
    with pytest.raises(InputError, match="no window of at least 121 frames in 'short'"):
        HeldOutScore([], name="short")


def test_score_is_deterministic_and_relative_to_interpolation(tmp_path):
    wins = [synthetic_motion(121, seed=s) for s in (3, 4)]
    sc = HeldOutScore(wins, steps=3)
    # the denominators: interpolation of the same keys, clean keys every 60 far worse than noisy every 15
    interp = {name: e for name, _, _, e in sc._cases}
    assert set(interp) == {"noisy_15", "clean_60"} and 0 < interp["noisy_15"] < interp["clean_60"]
    out = train(MotionWindowDataset(wins), "tiny", TRAIN_PRESETS["tiny"].replace(steps=2), tmp_path,
                progress=False, device="cpu")
    a, b = sc(out["bundle"]), sc(out["bundle"])
    assert a == b and set(a) == {"noisy_15", "clean_60", "score"}
    assert a["score"] == pytest.approx((a["noisy_15"] + a["clean_60"]) / 2)
    assert a["noisy_15"] > 1.0      # two steps of training: far from beating interpolation of noisy keys


def test_run_keeps_its_best_weights_and_a_resumed_run_compares_against_them(tmp_path):
    ds = MotionWindowDataset([synthetic_motion(170, seed=4)], stride=20)
    tc = TRAIN_PRESETS["tiny"].replace(steps=6, log_every=1)
    scores = {2: 0.9, 4: 0.7, 6: 0.8}   # a scripted score: the selection logic alone

    def select(bundle):
        return {"score": scores[bundle.step]}

    full = train(ds, "tiny", tc, tmp_path / "a", progress=False, device="cpu", select=select, select_every=2)
    assert full["best"] == {"step": 4, "score": 0.7}
    # a chunk of 4 steps, then resumed: the best survives in checkpoint.pt and step 6 does not beat it
    train(ds, "tiny", tc.replace(steps=4), tmp_path / "b", progress=False, device="cpu", select=select,
          select_every=2)
    at4 = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert at4["extra"]["best"] == {"step": 4, "score": 0.7}
    resumed = train(ds, None, tc, tmp_path / "b", resume=tmp_path / "b" / "checkpoint.pt", progress=False,
                    device="cpu", select=select, select_every=2)
    assert resumed["best"] == {"step": 4, "score": 0.7}
    assert load_checkpoint(tmp_path / "b" / "checkpoint.pt")["extra"]["best"]["step"] == 4
    for run in ("a", "b"):
        recs = [json.loads(l) for l in open(tmp_path / run / "log.jsonl")]
        sel = [(r["step"], r["select"]["score"], r["best"]) for r in recs if "select" in r]
        assert sel == [(2, 0.9, True), (4, 0.7, True), (6, 0.8, False)]
        best = load_model(tmp_path / run / "best.safetensors")
        assert best.step == 4
        assert load_checkpoint(tmp_path / run / "best.safetensors")["extra"]["select"] == {"step": 4, "score": 0.7}
        for k, v in best.net.state_dict().items():       # the EMA weights of step 4, not of the end
            torch.testing.assert_close(v, at4["ema"][k], rtol=0, atol=0)
    # scoring does not disturb training: both runs end on the same weights, and equal a run without it
    plain = train(ds, "tiny", tc, tmp_path / "c", progress=False, device="cpu")
    a, b = load_checkpoint(tmp_path / "a" / "checkpoint.pt"), load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    c = load_checkpoint(tmp_path / "c" / "checkpoint.pt")
    assert plain["best"] == {} and not (tmp_path / "c" / "best.safetensors").exists()
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
        torch.testing.assert_close(a["model"][k], c["model"][k], rtol=0, atol=0)
    assert not np.allclose(a["ema"][k].numpy(), at4["ema"][k].numpy())   # steps 5-6 did move the weights


def test_several_sets_weigh_alike(tmp_path):
    from scenemi.model.select import CombinedScore

    small = HeldOutScore([synthetic_motion(121, seed=3)], steps=2, name="small")
    big = HeldOutScore([synthetic_motion(121, seed=s) for s in (4, 5, 6)], steps=2, name="big")
    out = train(MotionWindowDataset([synthetic_motion(121, seed=3)]), "tiny", TRAIN_PRESETS["tiny"].replace(steps=2),
                tmp_path, progress=False, device="cpu")
    both = CombinedScore([small, big])(out["bundle"])
    assert both["small/score"] == small(out["bundle"])["score"] and both["big/score"] == big(out["bundle"])["score"]
    assert both["score"] == pytest.approx((both["small/score"] + both["big/score"]) / 2)
    assert set(both) == {"score", *(f"{n}/{k}" for n in ("small", "big") for k in ("noisy_15", "clean_60", "score"))}
    with pytest.raises(InputError, match="no evaluation set named"):
        CombinedScore.from_corpus(tmp_path, " , ")
