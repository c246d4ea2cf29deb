"""The training corpus builder (scenemi.data.corpus) on the mocap fixtures laid out like the real root."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scenemi.data import corpus as C
from scenemi.errors import InputError
from scenemi.core.motion import load_motion
from scenemi.core.scene import Scene
from scenemi.core.skeleton import MIRROR
from scenemi.model.train import ITEM_KEYS, compute_stats

MOCAP = Path(__file__).parent / "fixtures" / "mocap"
W, S = 21, 10                                   # small windows: several out of the 1-s fixtures
IDS = {"bandai": "bandai-namco__dataset-1__x", "cmu": "cmu__x", "hdm": "hdm05__train__10__HDM_bd_squat1Reps_001_120"}
FRAMES = {IDS["bandai"]: 40, IDS["cmu"]: 30, IDS["hdm"]: 30}   # 40 @ 30 fps; 120 @ 120 fps -> 30


def make_root(root: Path) -> Path:
    (root / "bandai-namco" / "dataset-1").mkdir(parents=True)
    (root / "cmu").mkdir()
    (root / "hdm05" / "train" / "10").mkdir(parents=True)
    shutil.copy(MOCAP / "bandai_walk_excerpt.bvh", root / "bandai-namco" / "dataset-1" / "x.bvh")
    shutil.copy(MOCAP / "cmu_01_01_excerpt.bvh", root / "cmu" / "x.bvh")
    shutil.copy(MOCAP / "hdm05_bd.asf", root / "hdm05" / "train" / "10" / "HDM_bd.asf")
    shutil.copy(MOCAP / "hdm05_bd_squat1Reps_001_120_excerpt.amc",
                root / "hdm05" / "train" / "10" / "HDM_bd_squat1Reps_001_120.amc")
    (root / "hdm05" / "README.txt").write_text("not a motion\n")
    return root


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    base = tmp_path_factory.mktemp("corpus")
    root, out = make_root(base / "mocap"), base / "out"
    info = C.build_corpus(root, out, window=W, stride=S, mirror=True, progress=False)
    return root, out, info


def test_discovery(built):
    root, _, _ = built
    srcs = C.discover_mocap(root)
    assert [s.clip_id for s in srcs] == sorted(IDS.values())
    by = {s.clip_id: s for s in srcs}
    assert by[IDS["bandai"]].dataset == "bandai-namco" and "CC BY-NC 4.0" in by[IDS["bandai"]].licence
    assert by[IDS["cmu"]].dataset == "cmu" and "free for any use" in by[IDS["cmu"]].licence
    hdm = by[IDS["hdm"]]
    assert hdm.dataset == "hdm05" and "HDM05" in hdm.licence
    assert hdm.asf_rel == "hdm05/train/10/HDM_bd.asf" and hdm.asf.name == "HDM_bd.asf" and hdm.problem is None
    assert by[IDS["cmu"]].asf is None and by[IDS["cmu"]].rel == "cmu/x.bvh"
    assert C.licence_of("somewhere-else") == "see the dataset's licence"


def test_split_rules():
    ids = [f"bandai-namco__dataset-1__clip_{i:04d}" for i in range(2000)]
    splits = [C.split_of(c) for c in ids]
    assert splits == [C.split_of(c) for c in ids]                       # deterministic
    frac = {s: splits.count(s) / len(ids) for s in C.SPLITS}
    assert abs(frac["train"] - 0.8) < 0.04 and abs(frac["val"] - 0.1) < 0.03 and abs(frac["test"] - 0.1) < 0.03
    # HDM05 keeps its own split: test/ is test, train/ is train or val (never test)
    assert {C.split_of(f"hdm05__test__3__HDM_mm_x_{i}_120") for i in range(50)} == {"test"}
    tr = {C.split_of(f"hdm05__train__3__HDM_bd_x_{i}_120") for i in range(200)}
    assert tr == {"train", "val"}
    assert C.split_of("cmu__x", fractions=(0.0, 0.0, 1.0)) == "test"
    with pytest.raises(ValueError):
        C.split_of("cmu__x", fractions=(0.5, 0.1, 0.1))
    assert C.clip_id_of("hdm05/train/10/HDM_bd_a_001_120.amc") == "hdm05__train__10__HDM_bd_a_001_120"


def test_committed_split_matches_split_of():
    committed = json.loads(C.COMMITTED_SPLIT.read_text())
    assert set(committed) == set(C.SPLITS)
    n = 0
    for split, ids in committed.items():
        assert ids == sorted(ids) and len(set(ids)) == len(ids)
        for cid in ids:
            assert C.split_of(cid) == split, cid
            n += 1
    assert n > 500 and all(committed[s] for s in C.SPLITS)
    assert C.COMMITTED_SPLIT.stat().st_size < 250_000   # 3,364 clip ids


def test_corpus_files(built):
    root, out, info = built
    assert {c["id"]: c["frames"] for c in info["clips"]} == FRAMES
    assert json.loads((out / "corpus.json").read_text())["clips"] == info["clips"]
    split = json.loads((out / "split.json").read_text())
    assert sorted(sum(split.values(), [])) == sorted(IDS.values())
    for c in info["clips"]:
        assert c["split"] == C.split_of(c["id"]) and c["id"] in split[c["split"]]
        m = load_motion(out / "clips" / f"{c['id']}.npz")
        assert len(m) == FRAMES[c["id"]] and m.fps == 30.0
        assert m.meta["clip_id"] == c["id"] and m.meta["dataset"] == c["dataset"] and m.meta["split"] == c["split"]
        assert m.meta["licence"] == C.licence_of(c["dataset"])
        assert not os.path.isabs(m.meta["source_file"]) and (root / m.meta["source_file"]).is_file()
        assert c["seconds"] == pytest.approx(FRAMES[c["id"]] / 30.0, abs=1e-4) and not c["short"]
    tot = info["totals"]
    assert tot["all"]["clips"] == 3 and tot["all"]["frames"] == 100 and tot["failures"] == 0
    assert tot["datasets"]["hdm05"]["clips"] == 1 and "HDM05" in tot["datasets"]["hdm05"]["licence"]
    # starts 0, 10, 19 for 40 frames; 0, 9 for 30 frames; twice for the mirror images
    assert tot["all"]["windows"] == 2 * (3 + 2 + 2)
    assert sum(tot["splits"][s]["windows"] for s in C.SPLITS) == tot["all"]["windows"]
    assert info["params"] == {**info["params"], "window": W, "stride": S, "mirror": True, "fps": 30.0}
    text = (out / "corpus.json").read_text()
    assert str(root) not in text and str(out) not in text                   # no machine paths
    motions = C.load_corpus(out, C.SPLITS)
    assert sorted(m.meta["clip_id"] for m in motions) == sorted(IDS.values())


def test_windows_and_mirror(built):
    _, out, info = built
    plain = C.CorpusWindows(out, C.SPLITS, mirror=False)
    both = C.CorpusWindows(out, C.SPLITS, mirror=True)
    assert len(plain) == 7 and len(both) == 14 == info["totals"]["all"]["windows"]
    for split in C.SPLITS:                     # the counts written down are the dataset's
        n = info["totals"]["splits"][split]["windows"]
        if n:
            assert len(C.CorpusWindows(out, split)) == n
    item = both[0]
    assert set(ITEM_KEYS) <= set(item) and item["x"].shape == (W, 201) and item["x"].dtype == np.float32
    assert item["occupancy"].shape == (24, 48, 48) and not item["has_scene"]
    info_of = {(d["clip_id"], d["start"], d["mirrored"]): i for i in range(len(both)) for d in [both.window_info(i)]}
    pairs = [(i, info_of[(c, s, True)]) for (c, s, m), i in info_of.items() if not m]
    assert len(pairs) == 7
    flip = np.array([-1.0, 1.0, 1.0])
    for i, j in pairs:
        a, b = both[i]["x"], both[j]["x"]
        Ja, Jb = a[:, 135:].reshape(W, 22, 3), b[:, 135:].reshape(W, 22, 3)
        np.testing.assert_allclose(Jb[:, list(MIRROR)] * flip, Ja, atol=2e-4)      # sides swapped, x flipped
        np.testing.assert_allclose(b[:, :3] * flip, a[:, :3], atol=2e-4)
        assert np.abs(Ja[:, :, 0]).max() > 0.05                                       # not trivially symmetric
    # a larger stride through the dataset, not the build
    assert len(C.CorpusWindows(out, C.SPLITS, stride=100, mirror=False)) == 6        # start 0 + tail per clip


def test_corpus_stats(built):
    _, out, _ = built
    stats = C.corpus_stats(out)
    saved = json.loads((out / "stats.json").read_text())
    assert len(saved["mean"]) == len(saved["std"]) == 201 and saved["split"] == "train" and saved["mirror"]
    ref = compute_stats(C.CorpusWindows(out, "train"))
    np.testing.assert_allclose(stats.mean, ref.mean)
    np.testing.assert_allclose(saved["std"], ref.std, rtol=1e-6)
    assert saved["windows"] == len(C.CorpusWindows(out, "train"))


def test_rebuild_reuses_reports_failures_and_keeps_splits(built, tmp_path):
    root0, out0, info0 = built
    root, out = tmp_path / "mocap", tmp_path / "out"
    shutil.copytree(root0, root)               # copy2: sizes and mtimes kept
    shutil.copytree(out0, out)
    before = {p.name: p.stat().st_mtime_ns for p in (out / "clips").glob("*.npz")}
    # a second reading of the same files: everything reused, nothing rewritten
    info1 = C.build_corpus(root, out, window=W, stride=S, progress=False)
    assert info1["build"]["reused"] == 3 and info1["build"]["imported"] == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "clips").glob("*.npz")} == before
    assert info1["clips"] == info0["clips"]
    # add a clip, a broken BVH, an AMC whose actor has no ASF, and a second ASF beside the first
    shutil.copy(root / "cmu" / "x.bvh", root / "cmu" / "y.bvh")
    (root / "cmu" / "broken.bvh").write_text((MOCAP / "cmu_01_01_excerpt.bvh").read_text()[:3000])
    hd = root / "hdm05" / "train" / "10"
    shutil.copy(hd / "HDM_bd.asf", hd / "HDM_zz.asf")
    shutil.copy(hd / "HDM_bd_squat1Reps_001_120.amc", hd / "HDM_qq_squat1Reps_002_120.amc")
    info2 = C.build_corpus(root, out, window=35, stride=S, progress=False)
    assert info2["build"]["reused"] == 3 and info2["build"]["imported"] == 1
    assert {p.name: p.stat().st_mtime_ns for p in (out / "clips").glob("*.npz") if p.name in before} == before
    failed = {f["source"]: f["error"] for f in info2["failures"]}
    assert set(failed) == {"cmu/broken.bvh", "hdm05/train/10/HDM_qq_squat1Reps_002_120.amc"}
    assert failed["cmu/broken.bvh"].startswith("cmu/broken.bvh: ") and str(root) not in json.dumps(failed)
    assert "asf" in failed["hdm05/train/10/HDM_qq_squat1Reps_002_120.amc"].lower()
    assert info2["totals"]["failures"] == 2
    splits = {c["id"]: c["split"] for c in info2["clips"]}
    assert {k: splits[k] for k in IDS.values()} == {c["id"]: c["split"] for c in info0["clips"]}
    assert splits["cmu__y"] == C.split_of("cmu__y")
    # the window counts follow the new window (the clips did not change): 30-frame clips are short
    short = {c["id"] for c in info2["clips"] if c["short"]}
    assert short == {IDS["cmu"], IDS["hdm"], "cmu__y"}
    assert info2["totals"]["all"]["short_clips"] == 3
    assert info2["totals"]["all"]["windows"] == 2 * 2                                    # 40 frames: 0, 5
    assert len(C.CorpusWindows(out, C.SPLITS)) == 4
    # a changed source is imported again; a removed one leaves the corpus with its clip file
    (root / "cmu" / "y.bvh").unlink()
    os.utime(root / "cmu" / "x.bvh", ns=(1, 1))
    info3 = C.build_corpus(root, out, window=W, stride=S, progress=False)
    assert info3["build"]["imported"] == 1 and info3["build"]["reused"] == 2
    assert not (out / "clips" / "cmu__y.npz").exists()
    assert "cmu__y" not in json.loads((out / "split.json").read_text())[splits["cmu__y"]]


def _box_scene(calls):
    def scene_fn(w, seed):
        calls.append((w.meta["clip_id"], w.meta["window_start"], w.meta["mirrored"], len(w), seed))
        box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
        box.apply_translation(w.transl[0] * [1, 1, 0] + [0.8, 0.0, 0.2])      # on the floor beside the body
        return Scene.from_mesh(box)
    return scene_fn


def test_scene_fn_seeds_and_items(built):
    _, out, _ = built
    calls: list = []
    ds = C.CorpusWindows(out, C.SPLITS, scene_fn=_box_scene(calls), scene_cache=2)
    item = ds[3]
    assert item["has_scene"] and item["occupancy"].sum() > 0 and np.abs(item["bps"]).sum() > 0
    assert item["x"].shape == (W, 201) and not isinstance(ds.scenes, C._Constant)
    d = ds.window_info(3)
    seed = C.window_seed(d["clip_id"], d["start"], d["mirrored"])
    assert calls == [(d["clip_id"], d["start"], d["mirrored"], W, seed)]
    # deterministic seeds, lazily built, LRU of scene_cache windows
    calls.clear()
    for i in (0, 1, 2, 0, 2):
        ds.scene(i)
    assert [c[-1] for c in calls] == [ds.window_info(i)["seed"] for i in (0, 1, 2, 0)]
    calls2: list = []
    ds2 = C.CorpusWindows(out, C.SPLITS, scene_fn=_box_scene(calls2))
    for i in range(len(ds2)):
        ds2.scene(i)
    seeds = [c[-1] for c in calls2]
    assert len(set(seeds)) == len(ds2) == 14
    assert seeds == [C.window_seed(c[0], c[1], c[2]) for c in calls2]
    assert {c[2] for c in calls2} == {False, True}
    # None from scene_fn: no scene for that window
    ds3 = C.CorpusWindows(out, C.SPLITS, mirror=False, scene_fn=lambda w, seed: None)
    assert not ds3[0]["has_scene"]


def test_bad_input(tmp_path):
    with pytest.raises(InputError):
        C.discover_mocap(tmp_path / "missing")
    with pytest.raises(InputError):
        C.load_corpus(tmp_path, "train")
    (tmp_path / "m").mkdir()
    info = C.build_corpus(tmp_path / "m", tmp_path / "out", progress=False)
    assert info["totals"]["all"]["clips"] == 0 and info["failures"] == []
    with pytest.raises(InputError):
        C.CorpusWindows(tmp_path / "out", "train")
    with pytest.raises(InputError):
        C.load_corpus(tmp_path / "out", "training")


def test_script_no_mirror_and_split_asset(built, tmp_path, capsys):
    from helpers import load_script

    root, out0, _ = built
    out = tmp_path / "out"
    shutil.copytree(out0, out)
    script = load_script("scripts/build_corpus.py", "build_corpus_script")
    asset = tmp_path / "split.json"
    argv = [str(root), str(out), "--window", str(W), "--stride", str(S), "--no-mirror", "--split-asset", str(asset)]
    assert script.main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["totals"]["all"]["windows"] == 7 and report["build"]["reused"] == 3 and report["failures"] == []
    assert json.loads(asset.read_text()) == json.loads((out / "split.json").read_text())
    assert len(C.CorpusWindows(out, C.SPLITS)) == 7                     # the build's mirror=False
    assert not json.loads((out / "stats.json").read_text())["mirror"]
    assert script.main([str(tmp_path / "nowhere"), str(out)]) == 2


def test_held_out_sources_never_train():
    """CMU and the held-out Bandai style are never train or val; the evaluation sets hold no
    train or val clip of the committed split."""
    committed = json.loads(C.COMMITTED_SPLIT.read_text())
    assert C.bandai_style("bandai-namco__dataset-2__dataset-2_walk-turn-left_feminine_012") == "feminine"
    assert C.bandai_style("hdm05__test__1__HDM_mm_x_1_120") is None
    assert C.split_of("cmu__01_01") == "heldout"
    assert C.split_of("bandai-namco__dataset-1__dataset-1_bye_feminine_001") == "heldout"
    for split in ("train", "val"):
        for cid in committed[split]:
            assert not C.held_out_by(cid), cid
            assert not [n for n, rule in C.EVAL_SETS.items() if rule(cid)], cid
    held = committed["heldout"]
    assert "cmu__01_01" in held and all(C.held_out_by(c) for c in held)
    n_fem = sum(C.bandai_style(c) == C.HELD_OUT_STYLE for s in committed.values() for c in s)
    assert n_fem > 400 and all(C.split_of(c) in ("test", "heldout") for s in committed.values() for c in s
                               if C.bandai_style(c) == C.HELD_OUT_STYLE)


def test_eval_sets_of_a_built_corpus(built):
    _, out, info = built
    assert C.eval_set_ids(out, "cmu") == [IDS["cmu"]]
    assert C.eval_set_ids(out, "hdm05_test") == []            # the fixture's HDM05 clip is a train actor's
    assert [m.meta["clip_id"] for m in C.load_eval_set(out, "cmu")] == [IDS["cmu"]]
    train = {c["id"] for c in info["clips"] if c["split"] in ("train", "val")}
    for name in C.EVAL_SETS:
        assert not set(C.eval_set_ids(out, name)) & train
    with pytest.raises(InputError, match="unknown evaluation set 'cmu_all'"):
        C.eval_set_ids(out, "cmu_all")
    from scenemi.model.select import HeldOutScore     # checkpoint selection needs whole windows

    with pytest.raises(InputError, match="no window of at least 121 frames in 'cmu'"):
        HeldOutScore.from_corpus(out, "cmu")
