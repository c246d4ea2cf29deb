"""Ship a trained run as the package's SceneMI checkpoint, with its manifest entry and data card.

    python scripts/ship_checkpoint.py RUN_DIR --corpus CORPUS_DIR [--benchmark results.json]

Reads ``RUN_DIR/checkpoint.pt`` (written by ``scripts/train_corpus.py``), and writes

* ``scenemi/assets/scenemi_cpu.safetensors``: the EMA weights stored as float16 (loaded back
  into float32 parameters) with the normalisation statistics and both configurations;
* ``scenemi/assets/scenemi_cpu.md``: the data card (data, licences, steps, losses, command);
* its entry in ``scenemi/assets/MANIFEST.json`` (size, sha256, source, licence, rebuild).

``--benchmark`` (the JSON of ``benchmarks/inbetween.py`` run on the shipped file) adds the test
split table and the targets' pass/fail to the card.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from scenemi.body import ASSET_DIR
from scenemi.checkpoint import SHIPPED_CHECKPOINT, export_safetensors, load_checkpoint
from scenemi.io import sha256_file

LICENCE = ("CC BY-NC 4.0: trained on the Bandai-Namco Research Motiondataset (CC BY-NC 4.0), so the weights "
           "are shared under its terms (attribution, non-commercial); also CMU (free, credit mocap.cs.cmu.edu) "
           "and HDM05 (free, cite Mueller et al. 2007); rooms from BlendSwap CC0 furniture")
REBUILD = ("python scripts/build_corpus.py MOCAP_DIR CORPUS && python scripts/train_corpus.py CORPUS "
           "--out runs/cpu --steps {steps} --lr {lr} --furniture FURNITURE_DIR --room-fraction {rf} && "
           "python scripts/ship_checkpoint.py runs/cpu --corpus CORPUS")


def loss_table(recs: list[dict], every: int) -> list[str]:
    rows = ["| step | loss | L_simple | L_joints | L_vel | L_foot | s/step |", "|---|---|---|---|---|---|---|"]
    for r in recs:
        if r["step"] % every == 0 or r is recs[-1] or r is recs[0]:
            rows.append(f"| {r['step']} | {r['loss']:.4f} | {r['l_simple']:.4f} | {r['l_joints']:.5f} | "
                        f"{r['l_vel']:.6f} | {r.get('l_foot', 0.0):.6f} | {r['s_per_step']:.2f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--corpus", type=Path, required=True)
    ap.add_argument("--benchmark", type=Path)
    ap.add_argument("--room-fraction", type=float, default=0.3)
    ap.add_argument("--machine", default="2-core x86_64 CPU, torch 2.13.0, 2 threads")
    args = ap.parse_args()

    ck = load_checkpoint(args.run / "checkpoint.pt")
    cfg, tcfg, step = ck["model_config_obj"], ck["train_config"], int(ck["step"])
    recs = [json.loads(line) for line in (args.run / "log.jsonl").read_text().splitlines() if line.strip()]
    corpus = json.loads((args.corpus / "corpus.json").read_text())
    train_tot = corpus["totals"]["splits"]["train"]
    export_safetensors(SHIPPED_CHECKPOINT, ck, dtype=torch.float16,
                       extra_meta={"licence": LICENCE, "data": "scenemi corpus, train split"})

    card = [
        "# Data card: `scenemi_cpu.safetensors`",
        "",
        f"The `{cfg.name}` SceneMI network (`scenemi.nn.CONFIGS['{cfg.name}']`, key prior `{cfg.key_prior}`), "
        f"trained for {step:,} steps of batch {tcfg['batch_size']} on {args.machine}. EMA weights "
        f"(decay {tcfg['ema_decay']}), stored as float16, run in float32.",
        "",
        "## Data",
        f"- Motion: the train split of the corpus of `scripts/build_corpus.py` over Bandai-Namco dataset 1 and the "
        f"dataset-2 sample, CMU 01_01 and HDM05 (`scenemi/assets/corpus_split.json` fixes the split by clip): "
        f"{train_tot['clips']} clips, {train_tot['frames']:,} frames at 30 fps, {train_tot['windows']:,} windows of "
        f"121 frames with their mirror images.",
        f"- Scenes: {args.room_fraction:.0%} of the windows (fixed by their seed) in a synthetic room of "
        "`scenemi.rooms` from the BlendSwap CC0 furniture of Sweet Home 3D; the others without scene.",
        "- No sitting, lying on furniture or object interaction is in the mocap: the scene branch has seen "
        "walking, running, gestures, squats and lying on the floor beside furniture only.",
        "",
        "## Licence",
        LICENCE + ".",
        "",
        "## Training",
        f"AdamW, lr {tcfg['lr']} (warm-up {tcfg['warmup_steps']}, linear decay to 0 at {tcfg['steps']:,}), "
        f"weight decay {tcfg['weight_decay']}, clip {tcfg['grad_clip']}; losses L_simple + {tcfg['lambda_joints']} "
        f"L_joints + {tcfg['lambda_vel']} L_vel + {tcfg.get('lambda_foot', 0.0)} L_foot (MDM's foot contact); keys: regular intervals with p = {tcfg['p_interval']}, the "
        f"autoregressive prefix with p = {tcfg['p_prefix']}, random otherwise; noise-aware keys l ~ U(0, "
        f"{tcfg['noise_max']}), T* = {cfg.t_star}; scene dropped with p = {tcfg['p_drop_scene']}. "
        f"{step:,} steps took {sum(r['s_per_step'] for r in recs) * tcfg['log_every'] / 60:.0f} min.",
        "",
        *loss_table(recs, max(500, tcfg["steps"] // 16)),
        "",
        "## Reproduce",
        "```",
        REBUILD.format(steps=tcfg["steps"], lr=tcfg["lr"], rf=args.room_fraction),
        "```",
    ]
    if args.benchmark:
        b = json.loads(args.benchmark.read_text())
        card += ["", f"## Benchmark ({b['windows']} test windows, {b['steps']} respaced steps, {b['machine']})", "",
                 "| setting | method | foot skating | jerk | MPJE key | MPJE all | collision ratio |",
                 "|---|---|---|---|---|---|---|"]
        for setting, methods in b["summary"].items():
            for method, v in methods.items():
                card.append(f"| {setting} | {method} | {v['foot_skating']:.3f} | {v['jerk']:.3f} | "
                            f"{v.get('mpje_key', float('nan')):.4f} | {v.get('mpje_all', float('nan')):.4f} | "
                            f"{v.get('collision_frame_ratio', float('nan')):.3f} |")
        card += [""] + [f"- [{'x' if c['pass'] else ' '}] {c['check']}: {c['detail']}" for c in b["checks"]]
    card_path = ASSET_DIR / "scenemi_cpu.md"
    card_path.write_text("\n".join(card) + "\n")

    manifest_path = ASSET_DIR / "MANIFEST.json"
    manifest = json.loads(manifest_path.read_text())
    source = (f"trained here: scripts/train_corpus.py, {step} steps, config {cfg.name}; data card scenemi_cpu.md")
    for path, desc in ((SHIPPED_CHECKPOINT, "SceneMI cpu-configuration weights (EMA, float16) with stats and configs"),
                       (card_path, "data card of scenemi_cpu.safetensors")):
        manifest["assets"][path.name] = {
            "description": desc, "size": path.stat().st_size, "sha256": sha256_file(path), "source": source,
            "licence": LICENCE, "version": 1,
            "rebuild": REBUILD.format(steps=tcfg["steps"], lr=tcfg["lr"], rf=args.room_fraction)}
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"{SHIPPED_CHECKPOINT.name}: {SHIPPED_CHECKPOINT.stat().st_size / 1e6:.1f} MB, step {step}")


if __name__ == "__main__":
    main()
