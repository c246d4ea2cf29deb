"""``scenemi train`` and ``scenemi sample``: the command-line side of the SceneMI model.

    scenemi train MOTION_OR_DIR ... --out DIR [--config cpu|paper|tiny] [--scene SCENE]
                  [--manifest PAIRS.json] [--steps N] [--batch-size B] [--lr LR] [--resume CKPT | --init WEIGHTS]
                  [--device auto|cpu|cuda] [--stride 30] [--seed 0] [--workers 0] [--no-progress]
    scenemi sample --keyframes K [--model CKPT] --out OUT [--scene SCENE] [--keys 0,15,30 | --every 15]
                   [--length L] [--steps 100] [--guidance 2.5] [--t-star 20] [--eta E] [--seed 0]
                   [--device auto|cpu|cuda]

Wire them into the main parser with :func:`add_train_parser` / :func:`add_sample_parser`; each
handler returns a JSON-able dict and raises :class:`~scenemi.errors.InputError` on bad input.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from scenemi.errors import InputError

MOTION_EXTENSIONS = (".npz", ".bvh")


def _motion_files(items) -> list[Path]:
    files: list[Path] = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.suffix.lower() in MOTION_EXTENSIONS)
            if not found:
                raise InputError(p, f"folder holds no motion files ({', '.join(MOTION_EXTENSIONS)})")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(p, "no such file or folder")
    return files


def _load_pairs(args):
    """(motions, scenes) from positional motions (+ --scene) and/or a manifest."""
    from scenemi.core.retarget import import_motion
    from scenemi.core.scene import load_scene

    motions, scenes = [], []
    shared = load_scene(args.scene) if args.scene else None
    for f in _motion_files(args.motions):
        motions.append(import_motion(f))
        scenes.append(shared)
    if args.manifest:
        mp = Path(args.manifest)
        try:
            pairs = json.loads(mp.read_text())
        except FileNotFoundError:
            raise InputError(mp, "manifest not found") from None
        except ValueError as e:
            raise InputError(mp, f"not JSON ({e})") from None
        if not isinstance(pairs, list) or not all(isinstance(p, dict) and "motion" in p for p in pairs):
            raise InputError(mp, 'manifest must be a list of {"motion": path, "scene": path or null}')
        cache: dict[str, object] = {}
        for p in pairs:
            motions.append(import_motion(mp.parent / p["motion"]))
            s = p.get("scene")
            if s and s not in cache:
                cache[s] = load_scene(mp.parent / s)
            scenes.append(cache[s] if s else None)
    if args.synthetic:
        from scenemi.data.synthetic import synthetic_motion

        for i in range(args.synthetic):
            motions.append(synthetic_motion(300, seed=(args.seed or 0) + i))
            scenes.append(shared)
    if not motions:
        raise InputError(None, "no training motions: give motion files/folders, --manifest or --synthetic N")
    return motions, scenes


def _train(args) -> dict:
    from scenemi.model.checkpoint import load_checkpoint
    from scenemi.model.nn import CONFIGS
    from scenemi.model.train import TRAIN_PRESETS, MotionWindowDataset, TrainConfig, train

    motions, scenes = _load_pairs(args)
    source = args.init or args.resume
    if source and not args.config:               # the checkpoint's own model configuration
        ck = load_checkpoint(source)
        model_cfg, window, preset = None, ck["model_config_obj"].window, ck["model_config_obj"].name
        base = TRAIN_PRESETS.get(preset, TRAIN_PRESETS["cpu"])
        if args.resume and not args.init:        # a resumed run keeps its training configuration too
            base = TrainConfig.of_checkpoint(ck, args.resume) or TRAIN_PRESETS["cpu"]
    else:
        preset = args.config or "cpu"
        if preset not in CONFIGS:
            raise InputError(None, f"unknown --config {preset!r}; known: {sorted(CONFIGS)}")
        model_cfg, window = CONFIGS[preset], CONFIGS[preset].window
        base = TRAIN_PRESETS.get(preset, TRAIN_PRESETS["cpu"])
    tcfg = base.replace(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                        log_every=args.log_every, save_every=args.save_every, num_workers=args.workers)
    ds = MotionWindowDataset(motions, scenes, window=window, stride=args.stride)
    t0 = time.perf_counter()
    res = train(ds, model_cfg, tcfg, args.out, resume=args.resume, init=args.init, device=args.device,
                progress=not args.no_progress)
    res.pop("bundle", None)
    recs = res.pop("records")
    res.update({"windows": len(ds), "motions": len(motions), "config": preset, "seconds": round(time.perf_counter() - t0, 2),
                "first_loss": recs[0]["loss"] if recs else None, "final_loss": recs[-1]["loss"] if recs else None})
    return res


def _parse_keys(args, motion) -> list[int] | None:
    n = len(motion)
    if args.keys and args.every:
        raise InputError(None, "give either --keys or --every, not both")
    if args.keys:
        try:
            return [int(k) for k in args.keys.split(",") if k.strip()]
        except ValueError:
            raise InputError(None, f"--keys must be comma-separated integers, got {args.keys!r}") from None
    if args.every:
        if args.every < 1:
            raise InputError(None, f"--every must be >= 1, got {args.every}")
        last = (args.length or n) - 1
        ks = list(range(0, min(n, last + 1), args.every))
        if ks[-1] != min(n - 1, last):
            ks.append(min(n - 1, last))
        return ks
    return None


def _default_out(path, suffix: str) -> str:
    """``clip.bvh`` -> ``clip_<suffix>.npz`` beside it."""
    p = Path(path)
    return str(p.with_name(f"{p.stem}_{suffix}.npz"))


def _spaced(motion, spacing: int):
    """A file that holds only the key poses: key i goes to frame i * spacing."""
    import numpy as np

    from scenemi.core.motion import Motion

    if spacing < 1:
        raise InputError(None, f"--spacing must be >= 1, got {spacing}")
    n = len(motion)
    L = np.tile(np.eye(3), ((n - 1) * spacing + 1, 22, 1, 1))
    tr = np.zeros((len(L), 3))
    at = np.arange(n) * spacing
    L[at], tr[at] = motion.local_rotmats, motion.transl
    valid = np.zeros(len(L), bool)
    valid[at] = True
    return Motion(L, tr, motion.skeleton, motion.fps, valid, dict(motion.meta)), at.tolist()


def _refine(args) -> dict:
    """``scenemi refine``: clean up a captured motion in a known scene (keys every --every frames,
    pre-filtered, re-generated by SceneMI)."""
    from scenemi.core.retarget import export_motion, import_motion
    from scenemi.core.scene import load_scene
    from scenemi.model.checkpoint import checkpoint_or_default, load_model
    from scenemi.model.refine import refine
    from scenemi.model.train import pick_device

    motion = import_motion(args.motion, mapping=args.joint_map)
    if len(motion) < 2:
        raise InputError(args.motion, f"has {len(motion)} frame(s); refining needs at least two")
    scene = load_scene(args.scene) if args.scene else None
    bundle = load_model(checkpoint_or_default(args.model), device=pick_device(args.device))
    out_path = args.out or _default_out(args.motion, "refined")
    t0 = time.perf_counter()
    try:
        out = refine(motion, scene, every=args.every, median=args.median, sigma=args.sigma, model=bundle,
                     steps=args.steps, guidance=args.guidance, t_star=args.t_star, seed=args.seed,
                     progress=not args.no_progress, collision_guidance=args.collision_guidance,
                     floor_contact=not args.no_floor_contact, key_validation=args.key_validation,
                     follow_sigma=args.follow_sigma)
    except InputError as e:
        raise InputError(e.path or args.motion, e.problem) from None
    secs = time.perf_counter() - t0
    export_motion(out_path, out)
    keys = out.meta["keys"]
    return {"output": out_path, "frames": len(out), "keys": len(keys["key_frames"]), "every": args.every,
            "windows": out.meta["windows"], "scene": out.meta["scene"], "steps": args.steps,
            "seconds": round(secs, 2), "device": str(bundle.device),
            "input_jitter_m": round(keys["noise"]["jitter_rms_m"], 4),
            "key_departure_m": round(out.meta["key_departure_m"], 4),
            "floor_contact": out.meta.get("floor_contact", False), "ground": out.meta.get("ground", False),
            "key_validation": out.meta.get("key_validation", False), "follow": out.meta.get("follow")}


def _sample(args) -> dict:
    import numpy as np

    from scenemi.model.checkpoint import checkpoint_or_default, load_model
    from scenemi.core.retarget import export_motion, import_motion
    from scenemi.model.sampler import inbetween
    from scenemi.core.scene import load_scene
    from scenemi.model.train import pick_device

    motion = import_motion(args.keyframes, mapping=args.joint_map)
    if args.spacing:
        if args.keys or args.every:
            raise InputError(None, "--spacing places every pose of the file as a key: give no --keys or --every")
        motion, keys = _spaced(motion, args.spacing)
    else:
        keys = _parse_keys(args, motion)
    n_keys = len(keys) if keys is not None else int(motion.valid.sum())
    if n_keys < 2:
        raise InputError(args.keyframes, f"holds {n_keys} key pose(s); in-betweening needs at least two")
    scene = load_scene(args.scene) if args.scene else None
    args.out = args.out or _default_out(args.keyframes, "inbetween")
    bundle = load_model(checkpoint_or_default(args.model), device=pick_device(args.device))
    t0 = time.perf_counter()
    try:
        out = inbetween(motion, keys, scene=scene, model=bundle, length=args.length, steps=args.steps,
                        guidance=args.guidance, t_star=args.t_star, eta=args.eta, seed=args.seed,
                        progress=not args.no_progress, collision_guidance=args.collision_guidance,
                        seam_smoothing=not args.no_seam_smoothing, foot_lock=not args.no_foot_lock,
                        floor_contact=not args.no_floor_contact, key_validation=not args.no_key_validation)
    except InputError as e:
        raise InputError(e.path or args.keyframes, e.problem) from None
    secs = time.perf_counter() - t0
    export_motion(args.out, out)
    return {"output": args.out, "frames": len(out), "keys": len(out.meta["key_frames"]),
            "windows": out.meta["windows"], "scene": out.meta["scene"], "steps": args.steps,
            "guidance": args.guidance, "t_star": out.meta["t_star"], "seconds": round(secs, 2),
            "device": str(bundle.device), "max_key_error_m": _key_error(out, motion, np),
            "seam_smoothing": out.meta.get("seam_smoothing", False), "foot_lock": out.meta.get("foot_lock", False),
            "floor_contact": out.meta.get("floor_contact", False), "ground": out.meta.get("ground", False),
            "key_validation": out.meta.get("key_validation", False)}


def _key_error(out, motion, np) -> float | None:
    """Largest joint distance between the result and the input at the key frames (metres)."""
    k = out.meta["key_frames"]
    if len(motion) != len(out) or not k:
        return None
    return round(float(np.linalg.norm(out.joints[k] - motion.joints[k], axis=-1).max()), 5)


def add_train_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("train", help="train a SceneMI model on motion files (and scenes)")
    p.add_argument("motions", nargs="*", help="motion files (.npz, .bvh) or folders of them")
    p.add_argument("--out", required=True, help="output folder: checkpoint.pt, model.safetensors, log.jsonl")
    p.add_argument("--config", choices=None, help="model configuration: paper, cpu (default) or tiny")
    p.add_argument("--scene", help="one scene (mesh or SDF) shared by all the positional motions")
    p.add_argument("--manifest", help='JSON list of {"motion": path, "scene": path or null}, paths relative to it')
    p.add_argument("--synthetic", type=int, default=0, help="add N synthetic motions (a smoke run)")
    p.add_argument("--steps", type=int, help="training steps (default from the configuration)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--stride", type=int, default=30, help="frames between window starts (default 30)")
    p.add_argument("--seed", type=int, help="training seed (default 0, or the checkpoint's)")
    p.add_argument("--log-every", type=int)
    p.add_argument("--save-every", type=int)
    p.add_argument("--workers", type=int, help="data-loader worker processes (default 0)")
    p.add_argument("--resume", help="resume from this checkpoint.pt (its configuration unless --config)")
    p.add_argument("--init", help="start a new run from these weights (.pt or .safetensors, e.g. the shipped "
                                  "scenemi/assets/scenemi_cpu.safetensors) with a fresh optimizer: fine-tuning")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda[:N]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)
    return p


def _common_model_args(p) -> None:
    p.add_argument("--model", help="checkpoint (.pt or .safetensors); default $SCENEMI_CHECKPOINT, else the "
                                    "checkpoint shipped in the package")
    p.add_argument("--scene", help="scene mesh (.ply/.obj/.glb) or SDF (.npz, PROX .json)")
    p.add_argument("--joint-map", help="JSON mapping of the BVH's joint names to SMPL-22 names, for skeletons the "
                                       "name heuristics do not recognise (docs/motion-import.md)")
    p.add_argument("--steps", type=int, default=100, help="sampling steps (1000 = full; default 100)")
    p.add_argument("--guidance", type=float, default=2.5, help="classifier-free guidance scale on the scene")
    p.add_argument("--collision-guidance", type=float, default=3.0, metavar="ETA",
                   help="push the generated frames out of the scene's furniture with this step (default 3, "
                        "measured in docs/evaluation.md; 0: off, the paper's sampler; no effect without --scene)")
    p.add_argument("--no-floor-contact", action="store_true",
                   help="leave the body where the model puts it, under the floor z = 0 too (default: lifted out "
                        "of it, docs/model.md)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda[:N]")
    p.add_argument("--no-progress", action="store_true")


def add_refine_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("refine", help="clean up a captured motion (any length) in a known scene")
    p.add_argument("--motion", required=True, help="motion file (.npz, .bvh, .amc is not supported here)")
    p.add_argument("--out", help="output motion (.npz or .bvh; default <motion>_refined.npz beside the input)")
    p.add_argument("--every", type=int, default=15, help="a key pose every N frames (default 15, the paper's)")
    p.add_argument("--median", type=int, default=5, help="robust pre-filter of the keys: running median frames")
    p.add_argument("--sigma", type=float, default=2.0, help="... then a Gaussian of this many frames (0: off)")
    p.add_argument("--t-star", type=int, default=20, help="T*: keys imputed while t > T* (default 20)")
    p.add_argument("--key-validation", action="store_true",
                   help="blend towards the keys' interpolation where held-out keys say it is closer (off here: "
                        "it brings back the captured keys' gliding feet; scenemi.model.keyval)")
    p.add_argument("--follow-sigma", type=float, default=3.0, metavar="FRAMES",
                   help="then follow the input between the keys: its course below a Gaussian of this many frames "
                        "replaces the in-between's (default 3, about 1.5 Hz at 30 fps; 0: keys only, the paper's)")
    _common_model_args(p)
    p.set_defaults(func=_refine)
    return p


def add_sample_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("inbetween", aliases=["sample"],
                              help="in-between key poses (an animator's, say) with SceneMI, in a scene")
    p.add_argument("--keyframes", required=True, help="motion file (.npz, .bvh) holding the key poses: on its "
                                                      "timeline (its valid frames, or --keys/--every), or only the "
                                                      "poses with --spacing")
    p.add_argument("--spacing", type=int, help="the file holds only key poses: put them N frames apart")
    p.add_argument("--out", help="output motion (.npz or .bvh; default <keyframes>_inbetween.npz beside it)")
    p.add_argument("--keys", help="comma-separated key frame indices (default: the file's valid frames)")
    p.add_argument("--every", type=int, help="a key every N frames (and the last frame)")
    p.add_argument("--length", type=int, help="frames of the result (default: the input's)")
    p.add_argument("--t-star", type=int, help="T*: keys imputed while t >= T* (default: the model's)")
    p.add_argument("--eta", type=float, help="DDIM eta (default 0; 1 with --steps 1000 = ancestral DDPM)")
    p.add_argument("--no-seam-smoothing", action="store_true",
                   help="no key-seam smoothing (the poses around each key as the network made them)")
    p.add_argument("--no-key-validation", action="store_true",
                   help="keep the network's output where held-out keys say interpolating them is closer "
                        "(scenemi.model.keyval; sampling then takes 0.6-0.75x the time)")
    p.add_argument("--no-foot-lock", action="store_true", help="keep the raw samples: no foot-contact clean-up")
    _common_model_args(p)
    p.set_defaults(func=_sample)
    return p
