"""scripts/ship_checkpoint.py: a run is shipped with its card and manifest entry; ``--weights best``
ships the weights its held-out score chose, not the final ones."""
import json
import shutil

import pytest
import torch

from helpers import load_script
from scenemi.data.synthetic import synthetic_motion
from scenemi.model.checkpoint import load_checkpoint, load_model
from scenemi.model.train import TRAIN_PRESETS, MotionWindowDataset, train


@pytest.fixture
def shipper(tmp_path, monkeypatch):
    """The script with its asset folder moved to tmp_path (the package's stays untouched)."""
    from scenemi.core.body import ASSET_DIR

    mod = load_script("scripts/ship_checkpoint.py")
    assets = tmp_path / "assets"
    assets.mkdir()
    shutil.copy(ASSET_DIR / "MANIFEST.json", assets / "MANIFEST.json")
    monkeypatch.setattr(mod, "ASSET_DIR", assets)
    monkeypatch.setattr(mod, "SHIPPED_CHECKPOINT", assets / "scenemi_cpu.safetensors")
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "corpus.json").write_text(json.dumps({"totals": {"splits": {"train": {"clips": 1, "frames": 170,
                                                                                    "windows": 3}}}}))
    return mod, assets, corpus


def test_ship_the_best_weights_of_a_selected_run(tmp_path, shipper):
    mod, assets, corpus = shipper
    ds = MotionWindowDataset([synthetic_motion(170, seed=4)], stride=20)
    scores = {2: 0.9, 4: 0.7, 6: 0.8}
    run = tmp_path / "run"
    train(ds, "tiny", TRAIN_PRESETS["tiny"].replace(steps=6, log_every=1), run, progress=False, device="cpu",
          select=lambda b: {"score": scores[b.step], "noisy_15": scores[b.step] + 0.1}, select_every=2)
    at4 = load_model(run / "best.safetensors")
    mod.main([str(run), "--corpus", str(corpus), "--weights", "best"])
    shipped = load_model(assets / "scenemi_cpu.safetensors")
    assert shipped.step == 4
    for k, v in shipped.net.state_dict().items():                 # float16 of step 4's EMA weights
        torch.testing.assert_close(v, at4.net.state_dict()[k].half().float(), rtol=0, atol=0)
    card = (assets / "scenemi_cpu.md").read_text()
    assert "trained for 4 steps" in card and "at step 4 of 6" in card and "0.700, noisy_15 0.800" in card
    entry = json.loads((assets / "MANIFEST.json").read_text())["assets"]["scenemi_cpu.safetensors"]
    assert entry["size"] == (assets / "scenemi_cpu.safetensors").stat().st_size
    mod.main([str(run), "--corpus", str(corpus)])                  # the final weights: step 6
    assert load_model(assets / "scenemi_cpu.safetensors").step == 6
    assert "trained for 6 steps" in (assets / "scenemi_cpu.md").read_text()
    plain = tmp_path / "plain"                                     # no selection: nothing to choose from
    train(ds, "tiny", TRAIN_PRESETS["tiny"].replace(steps=2), plain, progress=False, device="cpu")
    with pytest.raises(SystemExit, match="not trained with --select-on"):
        mod.main([str(plain), "--corpus", str(corpus), "--weights", "best"])
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 6    # the run itself is left as it was
