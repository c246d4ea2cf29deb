"""In-betweening benchmark: ground truth, slerp interpolation of the keys, SceneMI without scene
features, SceneMI full; clean and noisy keys at several intervals; the paper's metrics.

    python benchmarks/inbetween.py --corpus CORPUS_DIR [--model CKPT] [--furniture FURNITURE_DIR]
        [--split test | --set NAME] [--windows 24] [--steps 100] [--full-steps-windows 4] [--full-eta 1]
        [--t-star T] [--label NAME] [--out results.json]
    python benchmarks/inbetween.py --compare A.json B.json ...

Windows of 121 frames are cut from the split's clips (non-overlapping, at most ``--windows``,
spread over the clips), or with ``--set`` from an evaluation set of ``scenemi.data.corpus.EVAL_SETS``,
none of which shares a clip with training: ``in_distribution`` (the test split of the training
sources: same studio, actors and styles), ``hdm05_test`` (HDM05's own test actors), ``cmu`` (no
CMU clip trains) and ``bandai_feminine`` (a Bandai style no clip of which trains). With ``--furniture`` each window gets a held-out synthetic room (seeds
disjoint from training's) and the collision metrics, counted against the furniture and walls
(the model sees the whole room, floor included); ``--room-kind shortcut`` gives each window a
room with an object across the straight in-between of its keys 60 frames apart instead (windows
without such a place are left out), where scene features can matter. Settings (paper Table 3 and ours):

    clean_60   clean keys every 60 frames        clean_15   clean keys every 15 frames
    noisy_3    noisy keys (l = 1) every 3 frames  noisy_15   noisy keys (l = 1) every 15 frames

SceneMI rows are what ``scenemi.model.sampler.inbetween`` returns by default, i.e. after the key-seam
smoothing (:mod:`scenemi.model.seams`) and the foot-contact clean-up (:mod:`scenemi.model.footlock`); the
``*_raw`` rows are the same samples before both (they are post-processes, so both rows come from
one sampling run). The checks use the default rows.
MPJE is against the clean ground truth. ``--full-steps-windows`` windows are also sampled with
the full 1000-step sampler, to compare it with the respaced one. Prints a Markdown table and
writes the numbers to ``--out`` (JSON), with the pass/fail of each target of the benchmark's
issue (``checks``). Windows are sampled in one batch per setting and method.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from scenemi.core import metrics as M
from scenemi.core.baselines import interpolate, noisy_keys
from scenemi.core.body import BodyModel
from scenemi.model.sampler import default_t_star, post_process
from scenemi.model.select import WINDOW, cut_windows, key_frames
from scenemi.core.motion import Motion

SETTINGS = {  # name: (key interval, noise level)
    "clean_60": (60, 0.0),
    "clean_15": (15, 0.0),
    "noisy_3": (3, 1.0),
    "noisy_15": (15, 1.0),
}
HELD_OUT_SEED = 10_000_019  # rooms for evaluation: seeds training never draws
KEYS_REPORTED = ("foot_skating", "accel", "jerk", "mpje_key", "mpje_all", "collision_frame_ratio", "penetration_max")


def evaluate(motion: Motion, gt: Motion, keys: np.ndarray, body: BodyModel, scene) -> dict:
    verts = None
    if scene is not None:
        verts = np.asarray(body.pose(motion.local_rotmats, motion.transl, motion.skeleton))
    return M.compute_metrics(motion.joints, motion.fps, reference=gt.joints, key_frames=keys,
                             vertices=verts, scene=scene)


def plot_example(path: Path, title: str, gt: Motion, runs: dict[str, Motion], keys: np.ndarray) -> None:
    """One window, three panels: the left toe's height and its horizontal speed over time (the
    foot-skating metric's thresholds dashed, key frames dotted) and side views of the bodies
    every 20 frames, ground truth in grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenemi.core.skeleton import FOOT_JOINTS, PARENTS

    colors = {"ground_truth": "0.45", "interpolation": "tab:orange", "scenemi_no_scene": "tab:blue",
              "scenemi_no_scene_raw": "tab:purple",
              "scenemi": "tab:green"}
    fps = gt.fps
    toe = FOOT_JOINTS[0]
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.2), gridspec_kw={"width_ratios": [1, 1, 1.6]})
    t = np.arange(len(gt))
    for name, m in {"ground_truth": gt, **runs}.items():
        j = m.joints
        ax[0].plot(t, j[:, toe, 2], color=colors.get(name), label=name, lw=1.4)
        speed = np.linalg.norm(np.diff(j[:, toe, :2], axis=0), axis=-1) * fps
        ax[1].plot(t[1:], speed, color=colors.get(name), lw=1.2)
    ax[0].axhline(M.FOOT_HEIGHT_THRESH, ls="--", color="k", lw=0.8)
    ax[1].axhline(M.FOOT_SPEED_THRESH, ls="--", color="k", lw=0.8)
    for a in ax[:2]:
        for k in keys:
            a.axvline(k, ls=":", color="0.7", lw=0.7)
        a.set_xlabel("frame (30 fps)")
    ax[0].set_ylabel("left toe height (m)")
    ax[1].set_ylabel("left toe horizontal speed (m/s)")
    ax[1].set_ylim(0, 4)
    ax[0].legend(fontsize=8)
    # side view: along the window's main direction of travel
    p = gt.joints[:, 0, :2]
    d = p[-1] - p[0]
    d = d / (np.linalg.norm(d) + 1e-9) if np.linalg.norm(d) > 0.2 else np.array([1.0, 0.0])
    for name, m in {"ground_truth": gt, **{k: v for k, v in runs.items() if k in ("scenemi_no_scene", "scenemi")}}.items():
        for f in range(0, len(m), 20):
            j = m.joints[f]
            u = (j[:, :2] - p[0]) @ d
            for c, par in enumerate(PARENTS):
                if par >= 0:
                    ax[2].plot([u[c], u[par]], [j[c, 2], j[par, 2]], color=colors.get(name), lw=1.6 if name != "ground_truth" else 3,
                               alpha=0.9 if name != "ground_truth" else 0.5, solid_capstyle="round")
    ax[2].axhline(0, color="k", lw=0.8)
    ax[2].set_aspect("equal")
    ax[2].set_xlabel("along the path (m)")
    ax[2].set_ylabel("height (m)")
    ax[2].set_title("every 20 frames; ground truth thick grey", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def run_scenemi(bundle, kins: list[Motion], keys: np.ndarray, scenes, steps: int, body, seeds=None,
                eta=None, t_star=None, collision_guidance: float = 0.0, key_validation: bool = True) -> list[Motion]:
    """Raw SceneMI samples (no foot lock) of every window, batched (window i seeded with seeds[i],
    default i: the same result as one by one)."""
    from scenemi.model.sampler import inbetween_many, prepare_keys

    seeds = range(len(kins)) if seeds is None else seeds
    seqs = [prepare_keys(k, keys, scene=s, fps=k.fps, seed=int(i)) for i, k, s in zip(seeds, kins, scenes)]
    return inbetween_many(seqs, bundle, steps=steps, body=body, seam_smoothing=False, foot_lock=False, eta=eta,
                          t_star=t_star, collision_guidance=collision_guidance, key_validation=key_validation)


def post_processed(motions):
    """What ``inbetween`` returns by default: the raw samples after its post-processes."""
    if isinstance(motions, dict):
        return {i: post_process(m) for i, m in motions.items()}
    return [post_process(m) for m in motions]


def jerk_by_key_distance(motions: list[Motion], keys: np.ndarray) -> dict[str, float]:
    """Mean jerk (m/s^3) of the 4-frame spans t..t+3, by the distance of the span's centre
    t + 1.5 to the nearest key: where the network's frames meet a key shows up at 0.5."""
    js = [M.jerk_per_span(m.joints, m.fps) for m in motions]
    n = min(len(j) for j in js)
    dist = np.abs(np.arange(n)[:, None] + 1.5 - np.asarray(keys)[None]).min(1)
    mean = np.mean([j[:n] for j in js], 0)
    return {f"{d:g}": round(float(mean[dist == d].mean()), 1) for d in np.unique(dist)}


def loses(metric: str, resp: float, full: float, truth: float | None) -> bool:
    """Whether the respaced sampler is more than 10% worse than the full one on ``metric``:
    higher is worse for the error metrics; for accel and jerk, which real motion has too, further
    from the truth's value (on the same windows) by more than 10% of it."""
    if metric in ("accel", "jerk"):
        return truth is not None and abs(resp - truth) - abs(full - truth) > 0.10 * abs(truth)
    return resp - full > 0.10 * max(abs(full), 1e-9) and resp - full > 1e-4


def plot_jerk_by_key_distance(path: Path, table: dict[str, dict[str, dict[str, float]]]) -> None:
    """One panel per setting: mean jerk against the distance to the nearest key, for the truth,
    the raw sample and the post-processed result (:func:`jerk_by_key_distance`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"ground_truth": "0.45", "scenemi_no_scene_raw": "tab:purple", "scenemi_no_scene": "tab:blue"}
    fig, axes = plt.subplots(1, len(table), figsize=(4.2 * len(table), 3.4), squeeze=False)
    for ax, (setting, by) in zip(axes[0], table.items()):
        for method, d in by.items():
            ax.plot([float(k) for k in d], list(d.values()), "o-", ms=3, color=colors.get(method), label=method)
        ax.set_title(setting, fontsize=10)
        ax.set_xlabel("frames from the nearest key")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("jerk of the 4-frame span (m/s³)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def checks(summary: dict, steps: int) -> list[dict]:
    """The targets of the benchmark's issue, each with the numbers it compares."""
    out = []

    def add(what, ok, detail):
        out.append({"check": what, "pass": bool(ok), "detail": detail})

    def get(setting, method, key):
        return summary.get(setting, {}).get(method, {}).get(key)

    for setting, tol_jerk in (("noisy_15", 0.20), ("clean_60", 0.25)):
        if setting not in summary or "scenemi_no_scene" not in summary[setting]:
            continue
        g = lambda m, k: get(setting, m, k)  # noqa: E731
        sm, gt, li = "scenemi_no_scene", "ground_truth", "interpolation"
        add(f"{setting}: MPJE-all below interpolation's", g(sm, "mpje_all") < g(li, "mpje_all"),
            f"{g(sm, 'mpje_all'):.4f} vs {g(li, 'mpje_all'):.4f} m")
        if setting.startswith("noisy"):
            add(f"{setting}: MPJE key below the noisy keys' own", g(sm, "mpje_key") < g(li, "mpje_key"),
                f"{g(sm, 'mpje_key'):.4f} vs {g(li, 'mpje_key'):.4f} m")
        else:
            add(f"{setting}: MPJE key below 2 cm", g(sm, "mpje_key") < 0.02, f"{g(sm, 'mpje_key'):.4f} m")
        add(f"{setting}: foot skating within 0.03 of the ground truth's",
            abs(g(sm, "foot_skating") - g(gt, "foot_skating")) <= 0.03,
            f"{g(sm, 'foot_skating'):.3f} vs {g(gt, 'foot_skating'):.3f}")
        add(f"{setting}: jerk within {tol_jerk:.0%} of the ground truth's",
            abs(g(sm, "jerk") / g(gt, "jerk") - 1) <= tol_jerk, f"{g(sm, 'jerk'):.3f} vs {g(gt, 'jerk'):.3f} m/s^3")
    if "noisy_3" in summary and "scenemi_no_scene" in summary["noisy_3"]:
        v = get("noisy_3", "scenemi_no_scene", "mpje_all")
        add("noisy_3: MPJE-all below 2 cm", v < 0.02, f"{v:.4f} m")
    for setting, s in summary.items():
        if "scenemi" in s and "collision_frame_ratio" in s["scenemi"]:
            a, b = s["scenemi"]["collision_frame_ratio"], s["scenemi_no_scene"]["collision_frame_ratio"]
            add(f"{setting}: collision frame ratio lower with scene features", a < b, f"{a:.4f} vs {b:.4f}")
        full, resp = s.get("scenemi_1000_steps"), s.get(f"scenemi_{steps}_steps_same_windows")
        gt = s.get("ground_truth_same_windows", {})
        if full and resp:
            lost = [k for k in KEYS_REPORTED if k in full and loses(k, resp[k], full[k], gt.get(k))]
            add(f"{setting}: {steps} respaced steps lose no metric by more than 10% to 1000 steps", not lost,
                "none lost" if not lost else "lost: " + ", ".join(f"{k} {resp[k]:.4g} vs {full[k]:.4g}" for k in lost))
    return out


def held_out_checks(summary: dict) -> list[dict]:
    """The targets on a source-held-out set (default output, ``scenemi_no_scene``)."""
    out = []
    get = lambda st, m, k: summary.get(st, {}).get(m, {}).get(k)  # noqa: E731
    sm, li, gt = "scenemi_no_scene", "interpolation", "ground_truth"
    if get("noisy_15", sm, "mpje_all") is not None:
        a, b = get("noisy_15", sm, "mpje_all"), get("noisy_15", li, "mpje_all")
        out.append({"check": "noisy_15: MPJE-all below interpolation's", "pass": a < b, "detail": f"{a:.4f} vs {b:.4f} m"})
        a, b = get("noisy_15", sm, "jerk"), get("noisy_15", gt, "jerk")
        out.append({"check": "noisy_15: jerk within 25% of the truth's", "pass": abs(a / b - 1) <= 0.25,
                    "detail": f"{a:.1f} vs {b:.1f} m/s^3"})
        a, b = get("noisy_15", sm, "foot_skating"), get("noisy_15", gt, "foot_skating")
        out.append({"check": "noisy_15: foot skating within 0.03 of the truth's", "pass": abs(a - b) <= 0.03,
                    "detail": f"{a:.3f} vs {b:.3f}"})
    if get("clean_60", sm, "mpje_all") is not None:
        a, b = get("clean_60", sm, "mpje_all"), get("clean_60", li, "mpje_all")
        out.append({"check": "clean_60: MPJE-all below interpolation's", "pass": a < b, "detail": f"{a:.4f} vs {b:.4f} m"})
        a = get("clean_60", sm, "mpje_key")
        out.append({"check": "clean_60: MPJE key below 2 cm", "pass": a < 0.02, "detail": f"{a:.4f} m"})
    if get("noisy_3", sm, "mpje_all") is not None:
        a, b = get("noisy_3", sm, "mpje_all"), get("noisy_3", li, "mpje_key")
        out.append({"check": "noisy_3: MPJE-all below the noisy keys' own error", "pass": a < b,
                    "detail": f"{a:.4f} vs {b:.4f} m"})
    for c in out:
        c["pass"] = bool(c["pass"])
    return out


def compare(files: list[Path]) -> str:
    """One Markdown table of several --out JSON files (model x set): per setting, interpolation's
    and SceneMI's MPJE-all (default and raw), SceneMI's MPJE key, jerk and foot skating with the
    truth's, and how many held-out targets pass."""
    lines = ["| model | set | windows | setting | MPJE-all interp. | MPJE-all SceneMI | raw | MPJE key SceneMI (noise's own) "
             "| jerk SceneMI (truth) | foot skating SceneMI (truth) |", "|---|---|---|---|---|---|---|---|---|---|"]
    runs = [json.loads(Path(f).read_text()) for f in files]
    for r in runs:
        label = r.get("label") or Path(r["model"]).stem
        for st, by in r["summary"].items():
            g = lambda m, k: by.get(m, {}).get(k, float("nan"))  # noqa: E731
            lines.append(f"| {label} | {r.get('set') or r['split']} | {r['windows']} | {st} | {g('interpolation', 'mpje_all'):.4f} | "
                         f"{g('scenemi_no_scene', 'mpje_all'):.4f} | {g('scenemi_no_scene_raw', 'mpje_all'):.4f} | "
                         f"{g('scenemi_no_scene', 'mpje_key'):.4f} ({g('interpolation', 'mpje_key'):.4f}) | "
                         f"{g('scenemi_no_scene', 'jerk'):.0f} ({g('ground_truth', 'jerk'):.0f}) | "
                         f"{g('scenemi_no_scene', 'foot_skating'):.3f} ({g('ground_truth', 'foot_skating'):.3f}) |")
    lines.append("")
    for r in runs:
        hc = r.get("held_out_checks") or []
        label = r.get("label") or Path(r["model"]).stem
        lines.append(f"- {label}, {r.get('set') or r['split']}: {sum(c['pass'] for c in hc)} of {len(hc)} held-out targets: "
                     + "; ".join(f"{'pass' if c['pass'] else 'FAIL'} {c['check']} ({c['detail']})" for c in hc))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", type=Path, help="the corpus folder (scripts/build_corpus.py); required unless --compare")
    ap.add_argument("--model", help="a checkpoint (default: the one shipped in the package)")
    ap.add_argument("--furniture", type=Path, help="a furniture catalogue folder or its cache (.npz)")
    ap.add_argument("--room-kind", choices=("around", "shortcut"), default="around",
                    help="with --furniture: rooms around the path, or shortcut rooms (an object across the "
                         "straight in-between of keys 60 apart; windows without one are left out)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--set", dest="eval_set", help="an evaluation set (scenemi.data.corpus.EVAL_SETS) instead of --split")
    ap.add_argument("--windows", type=int, default=24)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--full-steps-windows", type=int, default=4, help="windows (spread over the list) also "
                                                                        "sampled with all 1000 steps")
    ap.add_argument("--full-eta", type=float, default=1.0, help="eta of the 1000-step sampler (1: the paper's "
                                                                     "ancestral DDPM; 0: deterministic DDIM)")
    ap.add_argument("--t-star", type=int, help="T*: keys imputed while t >= T* (default: the model's)")
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--collision-guidance", type=float, default=0.0, metavar="ETA",
                    help="with --furniture: also SceneMI with collision guidance of this step (the sampler's step "
                         "2b), as the row scenemi_collision_guidance")
    ap.add_argument("--no-key-validation", action="store_true", help="the network's output as sampled: no blend "
                    "towards interpolation where held-out keys say it is closer (scenemi.model.keyval)")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--figures", type=Path, help="write one PNG per setting (the first window) into this folder")
    ap.add_argument("--figure-window", type=int, default=0, help="which window the figures show")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--label", help="the model's name in --compare tables (default: the checkpoint's file name)")
    ap.add_argument("--compare", nargs="+", type=Path, metavar="JSON", help="print the rows of these --out files together")
    args = ap.parse_args()
    if args.compare:
        print(compare(args.compare))
        return
    if args.corpus is None:
        ap.error("--corpus is required (unless --compare)")
    if args.threads:
        torch.set_num_threads(args.threads)

    from scenemi.model.checkpoint import checkpoint_or_default, load_model
    from scenemi.data.corpus import load_corpus, load_eval_set

    torch.manual_seed(0)
    model = checkpoint_or_default(args.model)
    bundle = load_model(model)
    body = BodyModel.load()
    clips = load_eval_set(args.corpus, args.eval_set) if args.eval_set else load_corpus(args.corpus, args.split)
    windows = cut_windows(clips, args.windows)
    rooms, coverage = None, None
    if args.furniture:
        from scenemi.data.rooms import FurnitureLibrary, synthesize_room

        lib = FurnitureLibrary.open(args.furniture)
        if args.room_kind == "shortcut":
            # only the windows whose key interpolation (keys every 60) leaves the truth get one
            from scenemi.data.rooms import NoShortcut

            kept, specs = [], []
            for i, (name, w) in enumerate(windows):
                try:
                    specs.append(synthesize_room(w, lib, HELD_OUT_SEED + i, body=body, kind="shortcut"))
                    kept.append((name, w))
                except NoShortcut:
                    pass
            print(f"shortcut rooms: {len(kept)} of {len(windows)} windows", flush=True)
            windows = kept
            coverage = shortcut_grid_coverage(specs, [w for _, w in windows], lib, body)
            print("shortcut object inside the network's grid (keys every 60): "
                  + ", ".join(f"{k} {v:.2f}" for k, v in coverage.items()), flush=True)
            if not windows:
                raise SystemExit("inbetween.py: no window of the set has a shortcut (straight or still motion)")
        else:
            specs = [synthesize_room(w, lib, HELD_OUT_SEED + i, body=body) for i, (_, w) in enumerate(windows)]
        rooms = [sp.scene(lib) for sp in specs]
        # collisions are counted against furniture and walls: real mocap soles sit a few mm under
        # z = 0, so the floor would flag most stance frames of the ground truth itself
        furniture = [sp.scene(lib, floor=False) for sp in specs]

    kv = not args.no_key_validation   # the sampler's validation on held-out keys (scenemi.model.keyval)
    results: dict[str, dict[str, list[dict]]] = {}
    timings: dict[str, float] = {}
    jerk_near_keys: dict[str, dict[str, dict[str, float]]] = {}
    t_all = time.perf_counter()
    gts = [w for _, w in windows]
    nfull = min(args.full_steps_windows, len(windows))
    full_idx = np.unique(np.linspace(0, len(windows) - 1, nfull).round().astype(int)) if nfull else []
    for name in args.settings.split(","):
        interval, level = SETTINGS[name]
        keys = key_frames(interval)
        kins = [noisy_keys(gt, keys, level, seed=i) if level > 0 else gt for i, gt in enumerate(gts)]
        runs = {"ground_truth": gts, "interpolation": [interpolate(k, keys) for k in kins]}
        t0 = time.perf_counter()
        raw = run_scenemi(bundle, kins, keys, [None] * len(gts), args.steps, body, t_star=args.t_star,
                          key_validation=kv)
        timings[f"{name}/no_scene"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        runs["scenemi_no_scene"] = post_processed(raw)
        timings[f"{name}/post_process"] = time.perf_counter() - t0
        runs["scenemi_no_scene_raw"] = raw
        if rooms:
            t0 = time.perf_counter()
            raw = run_scenemi(bundle, kins, keys, rooms, args.steps, body, t_star=args.t_star,
                          key_validation=kv)
            timings[f"{name}/scene"] = time.perf_counter() - t0
            runs["scenemi"], runs["scenemi_raw"] = post_processed(raw), raw
            if args.collision_guidance > 0:
                t0 = time.perf_counter()
                raw = run_scenemi(bundle, kins, keys, rooms, args.steps, body, t_star=args.t_star,
                                  collision_guidance=args.collision_guidance, key_validation=kv)
                timings[f"{name}/scene_collision_guidance"] = time.perf_counter() - t0
                runs["scenemi_collision_guidance"] = post_processed(raw)
        if nfull:
            main_run = "scenemi" if rooms else "scenemi_no_scene"
            t0 = time.perf_counter()
            full = run_scenemi(bundle, [kins[i] for i in full_idx], keys,
                               [rooms[i] if rooms else None for i in full_idx], bundle.config.diffusion_steps, body,
                               seeds=full_idx, eta=args.full_eta, t_star=args.t_star,
                               key_validation=kv)
            timings[f"{name}/1000_steps"] = time.perf_counter() - t0
            runs["scenemi_1000_steps"] = post_processed(dict(zip(full_idx.tolist(), full)))
            runs[f"scenemi_{args.steps}_steps_same_windows"] = {i: runs[main_run][i] for i in full_idx.tolist()}
            runs["ground_truth_same_windows"] = {i: gts[i] for i in full_idx.tolist()}
        if args.figures:
            args.figures.mkdir(parents=True, exist_ok=True)
            i = min(args.figure_window, len(gts) - 1)
            plot_example(args.figures / f"inbetween_{name}.png",
                         f"{name}: keys every {interval} frames, noise l = {level:g}; test window {windows[i][0]}",
                         gts[i], {k: v[i] for k, v in runs.items() if k in ("interpolation", "scenemi_no_scene_raw", "scenemi_no_scene", "scenemi")},
                         keys)
            if rooms:
                from scenemi.data.rooms import render_room

                for method in [m for m in ("scenemi", "scenemi_no_scene", "scenemi_collision_guidance") if m in runs]:
                    render_room(specs[i], lib, runs[method][i], args.figures / f"room_{name}_{method}.png", body,
                                title=f"{method}, {name}, held-out room, test window {windows[i][0]}")
        res = results.setdefault(name, {})
        for method, motions in runs.items():
            for i, mo in (motions.items() if isinstance(motions, dict) else enumerate(motions)):
                scene = furniture[i] if rooms else None
                row = {"window": windows[i][0], **evaluate(mo, gts[i], keys, body, scene)}
                if "key_departure_m" in mo.meta:   # the sampler's own warning signal (no truth needed)
                    row["key_departure_m"] = mo.meta["key_departure_m"]
                if "weight_mean" in mo.meta.get("key_validation", {}):   # how far it trusted the network
                    row["key_validation_weight"] = mo.meta["key_validation"]["weight_mean"]
                res.setdefault(method, []).append(row)
        jerk_near_keys[name] = {m: jerk_by_key_distance(runs[m], keys)
                                for m in ("ground_truth", "scenemi_no_scene_raw", "scenemi_no_scene")}
        print(f"{name}: {len(gts)} windows, {time.perf_counter() - t_all:.0f} s so far", flush=True)

    if args.figures:
        plot_jerk_by_key_distance(args.figures / "jerk_by_key_distance.png", jerk_near_keys)
    summary = {name: {method: M.aggregate([{k: v for k, v in r.items() if k != "window"} for r in rows])
                      for method, rows in res.items()} for name, res in results.items()}
    verdicts = checks(summary, args.steps)
    verdicts_held_out = held_out_checks(summary)
    report = {"machine": f"{platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}",
              "model": str(args.model or "shipped: " + Path(model).name), "split": args.split, "set": args.eval_set, "windows": len(windows),
              "steps": args.steps, "full_eta": args.full_eta,
              "t_star": default_t_star(bundle.config) if args.t_star is None else args.t_star,
              "key_validation": kv,
              "rooms": bool(rooms) and args.room_kind, "shortcut_grid_coverage": coverage, "constants": M.CONSTANTS,
              "seconds": round(time.perf_counter() - t_all, 1), "timings_s": {k: round(v, 1) for k, v in timings.items()},
              "label": args.label, "summary": summary, "checks": verdicts, "held_out_checks": verdicts_held_out, "jerk_by_key_distance": jerk_near_keys,
              "per_window": results}
    if args.out:
        args.out.write_text(json.dumps(report, indent=1))
    source = f"set '{args.eval_set}'" if args.eval_set else f"split '{args.split}'"
    print(f"\n{len(windows)} windows of {WINDOW} frames, {source}, {args.steps} respaced steps\n")
    print("| setting | method | " + " | ".join(KEYS_REPORTED) + " |")
    print("|---|---|" + "---|" * len(KEYS_REPORTED))
    for name, s in summary.items():
        for method, vals in s.items():
            cells = [f"{vals[k]:.4g}" if k in vals else "" for k in KEYS_REPORTED]
            print(f"| {name} | {method} | " + " | ".join(cells) + " |")
    print()
    for c in verdicts:
        print(f"- [{'x' if c['pass'] else ' '}] {c['check']}: {c['detail']}")
    print("\nheld-out targets (default output):")
    for c in verdicts_held_out:
        print(f"- [{'x' if c['pass'] else ' '}] {c['check']}: {c['detail']}")


def shortcut_grid_coverage(specs, gts, lib, body) -> dict[str, float]:
    """Mean fraction of each shortcut object's vertices inside the network's occupancy grid, for
    the paper's grid (on the first pelvis) and one centred on the keys (every 60 frames and the
    last, as the shortcut rooms are built): what the scene branch can see of what it must avoid."""
    from scenemi.core.features import canonical_transform
    from scenemi.model.scene_features import GRID_HALF_EXTENT, GRID_HEIGHT, grid_centre_xy

    out = {"first": [], "keys": []}
    for sp, gt in zip(specs, gts):
        R, t = canonical_transform(gt.local_rotmats, gt.transl, frame=0)
        pelvis = gt.joints[key_frames(60, len(gt)), 0] @ R.T + t
        parts = sp.parts(lib, floor=False, walls=False)
        shortcut = [v for (name, kind, v, f), o in zip(parts, sp.objects) if o.get("role") == "shortcut"]
        if not shortcut:
            continue
        v = np.concatenate(shortcut) @ R.T + t
        for name, c in (("first", np.zeros(2)), ("keys", grid_centre_xy(pelvis))):
            inside = ((np.abs(v[:, :2] - c) <= GRID_HALF_EXTENT).all(1) & (v[:, 2] >= 0) & (v[:, 2] <= GRID_HEIGHT))
            out[name].append(float(inside.mean()))
    return {k: float(np.mean(v)) if v else float("nan") for k, v in out.items()}


if __name__ == "__main__":
    main()
