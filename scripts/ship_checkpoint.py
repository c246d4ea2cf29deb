"""Ship a trained run as the package's SceneMI checkpoint, with its manifest entry and data card.

    python scripts/ship_checkpoint.py RUN_DIR [RUN_DIR ...] --corpus CORPUS_DIR [--benchmark results.json]

A model trained in stages (a first run, then runs started from it with ``--init``) is given as
its runs in order. Stages whose runs are no longer at hand (a checkpoint fine-tuned from the
shipped one) are taken from the previous data card (``--previous-card``): their sections, data
line and commands are carried over, and the runs given are the later stages. Dataset options
that the checkpoint does not keep (``--short-clips``, ``--balance-sources``, the augmentations)
are spelled out with ``--stage-args``. Reads the last run's ``checkpoint.pt`` (written by ``scripts/train_corpus.py``;
the training stages it carries give every stage's settings) and every run's ``log.jsonl``, and
writes

* ``scenemi/assets/scenemi_cpu.safetensors``: the EMA weights stored as float16 (loaded back
  into float32 parameters) with the normalisation statistics and both configurations;
* ``scenemi/assets/scenemi_cpu.md``: the data card (data, licences, steps, losses, command);
* its entry in ``scenemi/assets/MANIFEST.json`` (size, sha256, source, licence, rebuild).

``--benchmark`` (the JSON of ``benchmarks/inbetween.py`` run on the shipped file) adds the test
split table and the targets' pass/fail to the card. ``--weights best`` ships the last run's
``best.safetensors`` (the EMA weights at the step its held-out score chose, ``--select-on``)
instead of its final ones; the card then gives that step, the score and the sets it was chosen on,
and its losses stop there.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from scenemi.core.body import ASSET_DIR
from scenemi.model.checkpoint import SHIPPED_CHECKPOINT, export_safetensors, load_checkpoint, training_history
from scenemi.core.io import sha256_file

LICENCE = ("CC BY-NC 4.0: trained on the Bandai-Namco Research Motiondataset (CC BY-NC 4.0), so the weights "
           "are shared under its terms (attribution, non-commercial); also CMU (free, credit mocap.cs.cmu.edu) "
           "and HDM05 (free, cite Mueller et al. 2007); rooms from BlendSwap CC0 furniture")


def stage_command(k: int, tcfg: dict, rf: float) -> str:
    """The train_corpus.py call of stage k (0-based): every setting that differs between stages is spelled out."""
    init = f" --init runs/stage{k}/model.safetensors" if k else ""
    return (f"python scripts/train_corpus.py CORPUS --out runs/stage{k + 1}{init} --steps {tcfg['steps']} "
            f"--lr {tcfg['lr']} --warmup-steps {tcfg['warmup_steps']} --lambda-foot {tcfg.get('lambda_foot', 0.0)} "
            f"--lambda-acc {tcfg.get('lambda_acc', 0.0)}"
            + (f" --furniture FURNITURE_DIR --room-fraction {rf}" if rf > 0 else ""))


def rebuild_command(tcfgs: list[dict], rf: float, previous: list[str] | None = None, stage_args: str = "",
                    corpus: str = "CORPUS", data: str = "") -> str:
    """The commands that rebuild the checkpoint: ``previous`` (the earlier stages' commands of the
    previous card, corpus build first) and then the stages of ``tcfgs`` not among them."""
    previous = previous or []
    first = sum(1 for c in previous if "train_corpus.py" in c)
    runs = " ".join(f"runs/stage{k + 1}" for k in range(first, len(tcfgs)))
    new = [stage_command(k, t, rf).replace(" CORPUS ", f" {corpus} ") + (f" {stage_args}" if stage_args else "")
           for k, t in enumerate(tcfgs) if k >= first]
    build = ["python scripts/mocap_root.py MOCAP_DIR DATASET2_FULL_DIR MOCAP4_DIR",
             f"python scripts/build_corpus.py MOCAP4_DIR {corpus}"] if previous else \
        ["python scripts/build_corpus.py MOCAP_DIR CORPUS"]
    card = f" --previous-card PREVIOUS_CARD.md --room-fraction {rf:g}" if previous else ""
    extra = (f' --stage-args "{stage_args}"' if stage_args else "") + (f' --data "{data}"' if data else "")
    return " && ".join([c for c in previous if not c.startswith("python scripts/ship_checkpoint.py")] + build + new
                       + [f"python scripts/ship_checkpoint.py {runs} --corpus {corpus}{card}{extra}"])


def _stages(a: int, b: int) -> str:
    return f"stage {a}" if a == b else f"stages {a}-{b}"


def previous_card(path: Path) -> dict:
    """The parts of a previous data card that later stages carry over: its stage sections, its
    motion data line and its reproduce commands."""
    lines = path.read_text().splitlines()
    stages, cur, data, scenes, commands, in_code = [], None, None, None, [], False
    for line in lines:
        if line.startswith("### Stage "):
            cur = [line]
            stages.append(cur)
            continue
        if line.startswith("## "):
            cur = None
        if cur is not None:
            cur.append(line)
        if line.startswith("- Motion") and data is None:
            data = line
        if line.startswith("- Scenes") and scenes is None:
            scenes = line
        if line.startswith("```"):
            in_code = not in_code
            continue
        if in_code and line.startswith("python "):
            commands.append(line)
    return {"stages": stages, "data": data, "scenes": scenes, "commands": commands}


def loss_table(recs: list[dict], every: int) -> list[str]:
    rows = ["| step | loss | L_simple | L_joints | L_vel | L_acc | L_foot | s/step |",
            "|---|---|---|---|---|---|---|---|"]
    for r in recs:
        if r["step"] % every == 0 or r is recs[-1] or r is recs[0]:
            acc = f"{r['l_acc']:.6f}" if "l_acc" in r else "-"
            rows.append(f"| {r['step']} | {r['loss']:.4f} | {r['l_simple']:.4f} | {r['l_joints']:.5f} | "
                        f"{r['l_vel']:.6f} | {acc} | {r.get('l_foot', 0.0):.6f} | {r['s_per_step']:.2f} |")
    return rows


def stage_text(k: int, tcfg: dict, cfg, recs: list[dict], planned: int | None = None,
               stage_args: str = "") -> list[str]:
    recs = [r for r in recs if "loss" in r]      # the held-out scores of a selected run are records too
    minutes = sum(r["s_per_step"] for r in recs) * tcfg["log_every"] / 60
    start = "from random weights" if k == 0 else f"from the EMA weights of stage {k}, with a fresh optimizer"
    planned = planned or tcfg["steps"]
    sched = f"linear decay to 0 at {planned:,}"
    if planned != tcfg["steps"]:
        sched += f", stopped at {tcfg['steps']:,}"
    extra = []
    if tcfg.get("lambda_pen"):
        extra.append(f"{tcfg['lambda_pen']} L_pen (scene penetration)")
    return [
        f"### Stage {k + 1}: {tcfg['steps']:,} steps, {start}",
        f"AdamW, lr {tcfg['lr']} (warm-up {tcfg['warmup_steps']}, {sched}), "
        f"weight decay {tcfg['weight_decay']}, clip {tcfg['grad_clip']}, EMA decay {tcfg['ema_decay']}; losses "
        f"L_simple + {tcfg['lambda_joints']} L_joints + {tcfg['lambda_vel']} L_vel + {tcfg.get('lambda_acc', 0.0)} "
        f"L_acc (joint acceleration) + {tcfg.get('lambda_foot', 0.0)} L_foot (MDM's foot contact)"
        f"{''.join(' + ' + e for e in extra)}; keys: regular "
        f"intervals with p = {tcfg['p_interval']}, the autoregressive prefix with p = {tcfg['p_prefix']}, random "
        f"otherwise; noise-aware keys l ~ U(0, {tcfg['noise_max']}), T* = {cfg.t_star}; scene dropped with "
        f"p = {tcfg['p_drop_scene']}.{' Data options: `' + stage_args + '`.' if stage_args else ''} "
        f"It took {minutes:.0f} min.",
        "",
        *loss_table(recs, max(500, tcfg["steps"] // 16)),
        "",
    ]


def best_weights(run: Path, ck: dict) -> tuple[dict, dict]:
    """``ck`` with the EMA weights and step of ``run/best.safetensors``, and the selection record
    (step, score, per-set scores) that chose them."""
    path = run / "best.safetensors"
    if not path.exists():
        raise SystemExit(f"{path}: no best weights (the run was not trained with --select-on)")
    best = load_checkpoint(path)
    chosen = best["extra"].get("select") or {}
    if "step" not in chosen or best["step"] != int(chosen["step"]):
        raise SystemExit(f"{path}: its metadata does not say which held-out score chose it")
    return {**ck, "ema": best["model"], "model": None, "step": best["step"], "step_end": int(ck["step"])}, chosen


def score_parts(chosen: dict) -> dict:
    """The per-set scores of a selection record (several sets), else its per-setting ratios."""
    sets = {k: v for k, v in chosen.items() if k.endswith("/score")}
    return sets or {k: v for k, v in chosen.items() if k not in ("step", "score") and isinstance(v, (int, float))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+", help="the training runs, first stage first")
    ap.add_argument("--corpus", type=Path, required=True)
    ap.add_argument("--benchmark", type=Path)
    ap.add_argument("--room-fraction", type=float, default=0.3)
    ap.add_argument("--machine", default="2-core x86_64 CPU, torch 2.13.0, 2 threads")
    ap.add_argument("--previous-card", type=Path, help="the data card of the checkpoint the first given run started "
                                                       "from: the earlier stages come from it")
    ap.add_argument("--stage-args", default="", help="train_corpus.py options of the given runs that the checkpoint "
                                                     "does not keep (e.g. '--short-clips 30 --balance-sources 0.7')")
    ap.add_argument("--data", default="", help="a line on the given runs' data (with --previous-card)")
    ap.add_argument("--weights", choices=("final", "best"), default="final",
                    help="the last run's final EMA weights, or its best.safetensors (chosen by --select-on)")
    args = ap.parse_args(argv)

    ck = load_checkpoint(args.runs[-1] / "checkpoint.pt")
    chosen = None
    if args.weights == "best":
        ck, chosen = best_weights(args.runs[-1], ck)
    cfg, tcfg = ck["model_config_obj"], ck["train_config"]
    history = training_history(ck)                                  # the stages the weights carry
    # a chunked run stops before its schedule's end: the steps it took, not those it planned
    history[-1] = {**history[-1], "steps": int(ck["step"])}
    tcfgs = [h["train_config"] for h in history]
    prev = previous_card(args.previous_card) if args.previous_card else \
        {"stages": [], "data": None, "scenes": None, "commands": []}
    n_prev = len(prev["stages"])
    if n_prev + len(args.runs) != len(tcfgs):
        raise SystemExit(f"{args.runs[-1]} was trained in {len(tcfgs)} stage(s); the previous card gives {n_prev}: "
                         f"give the other {len(tcfgs) - n_prev} run(s), first stage first")
    logs = [None] * n_prev + [[json.loads(line) for line in (r / "log.jsonl").read_text().splitlines() if line.strip()]
                              for r in args.runs]
    if chosen:                                                      # the losses up to the weights shipped
        logs[-1] = [r for r in logs[-1] if r.get("step", 0) <= chosen["step"]]
    step = sum(int(h["steps"]) for h in history)
    rebuild = rebuild_command(tcfgs, args.room_fraction, prev["commands"] if n_prev else None, args.stage_args,
                              corpus="CORPUS" if not n_prev else "CORPUS4", data=args.data)
    corpus = json.loads((args.corpus / "corpus.json").read_text())
    train_tot = corpus["totals"]["splits"]["train"]
    export_safetensors(SHIPPED_CHECKPOINT, ck, dtype=torch.float16,
                       extra_meta={"licence": LICENCE, "data": "scenemi corpus, train split"})

    card = [
        "# Data card: `scenemi_cpu.safetensors`",
        "",
        f"The `{cfg.name}` SceneMI network (`scenemi.model.nn.CONFIGS['{cfg.name}']`, key prior `{cfg.key_prior}`), "
        f"trained for {step:,} steps of batch {tcfg['batch_size']} in {len(tcfgs)} stage(s) on {args.machine}. EMA weights "
        f"(decay {tcfg['ema_decay']}), stored as float16, run in float32.",
        *([f"The weights are the last stage's at step {chosen['step']:,} of {int(ck['step_end']):,}, kept by its held-out "
           f"score (default output's MPJE-all over slerp interpolation's, `scenemi.model.select`): "
           f"{chosen['score']:.3f}"
           + "".join(f", {k} {v:.3f}" for k, v in score_parts(chosen).items()) + "."] if chosen else []),
        "",
        "## Data",
        *([f"- Motion: the train split of the corpus of `scripts/build_corpus.py` over Bandai-Namco dataset 1 and the "
           f"dataset-2 sample, CMU 01_01 and HDM05 (`scenemi/assets/corpus_split.json` fixes the split by clip): "
           f"{train_tot['clips']} clips, {train_tot['frames']:,} frames at 30 fps, {train_tot['windows']:,} windows of "
           f"121 frames with their mirror images."] if not n_prev else
          [prev["data"].replace("- Motion:", f"- Motion, {_stages(1, n_prev)}:"),
           f"- Motion, {_stages(n_prev + 1, len(tcfgs))}: the train split of the 4x corpus (`scripts/mocap_root.py`, "
           f"then `scripts/build_corpus.py`: {train_tot['clips']:,} "
           f"clips, {train_tot['frames']:,} frames at 30 fps, {train_tot['windows']:,} windows of 121 frames with "
           f"their mirror images){'; ' + args.data if args.data else ''}."]),
        (f"- Scenes: {args.room_fraction:.0%} of the windows (fixed by their seed) in a synthetic room of "
         "`scenemi.data.rooms` from the BlendSwap CC0 furniture of Sweet Home 3D; the others without scene."
         if not n_prev else
         prev["scenes"].replace("- Scenes:", f"- Scenes, {_stages(1, n_prev)}:") + "\n"
         f"- Scenes, {_stages(n_prev + 1, len(tcfgs))}: "
         + (f"{args.room_fraction:.0%} of the windows in a synthetic room." if args.room_fraction > 0
            else "no rooms (the scene branch keeps what the earlier stages learnt).")),
        "- No sitting, lying on furniture or object interaction is in the mocap: the scene branch has seen "
        "walking, running, gestures, squats and lying on the floor beside furniture only.",
        "",
        "## Licence",
        LICENCE + ".",
        "",
        "## Training",
        "",
        *[line for st in prev["stages"] for line in st],
        *[line for k, (t, r) in enumerate(zip(tcfgs, logs)) if k >= n_prev
          for line in stage_text(k, {**t, "steps": int(history[k]["steps"])}, cfg, r, planned=t["steps"],
                                 stage_args=args.stage_args)],
        "## Reproduce",
        "```",
        *rebuild.split(" && "),
        "```",
    ]
    if args.benchmark:
        b = json.loads(args.benchmark.read_text())
        card += ["", f"## Benchmark ({b['windows']} test windows, {b['steps']} respaced steps, {b['machine']})", ""]
        if any(m.endswith("_raw") for methods in b["summary"].values() for m in methods):
            card += ["SceneMI rows are what `scenemi.inbetween` returns (after the key-seam smoothing and the "
                     "foot-contact clean-up); `*_raw` rows are the same samples before both.", ""]
        card += ["| setting | method | foot skating | jerk | MPJE key | MPJE all | collision ratio |",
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
        sha, old = sha256_file(path), manifest["assets"].get(path.name, {})
        version = old.get("version", 0) + (old.get("sha256") != sha)        # a new file, a new version
        manifest["assets"][path.name] = {
            "description": desc, "size": path.stat().st_size, "sha256": sha, "source": source,
            "licence": LICENCE, "version": version,
            "rebuild": rebuild}
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"{SHIPPED_CHECKPOINT.name}: {SHIPPED_CHECKPOINT.stat().st_size / 1e6:.1f} MB, step {step}")


if __name__ == "__main__":
    main()
