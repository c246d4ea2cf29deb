"""The training corpus: public mocap -> SMPL-22 clips, a fixed split, windows for SceneMI.

**Layout.** ``build_corpus(root, out_dir)`` finds every BVH and every AMC (with the ASF beside it)
under ``root`` (:func:`discover_mocap`), imports each with :func:`scenemi.core.retarget.import_motion`
(SMPL-22, 30 fps, metres, z up, grounded) and writes::

    out_dir/clips/<clip_id>.npz   one motion file per clip (scenemi.core.motion format); its meta adds
                                  clip_id, dataset, licence, split, source_file (relative to root)
    out_dir/corpus.json           clips (id, dataset, split, frames, seconds, ...), totals per split
                                  and per dataset, windows per split, failures, build parameters
    out_dir/split.json            {"train": [clip ids], "val": [...], "test": [...]}
    out_dir/stats.json            (corpus_stats) mean / std of the 201-D features, train split

**Clip ids** are the path relative to ``root`` without its extension, ``/`` -> ``__``:
``hdm05/train/10/HDM_bd_squat1Reps_001_120.amc`` -> ``hdm05__train__10__HDM_bd_squat1Reps_001_120``.
The dataset is the first path component, its licence note comes from :data:`LICENCES`.

**Split** (:func:`split_of`): a function of the clip id alone (sha1), so adding or removing clips
never moves another clip; a dataset's own split is kept (a clip under a ``test/`` folder is test,
under ``train/`` it is train or val by the hash: HDM05's actor split). Every window of a clip is in
the clip's split. The split of the reference corpus is written down in ``assets/corpus_split.json``.

**Short clips** (fewer frames than a window) stay in the corpus, flagged ``"short": true``; the
window datasets skip them unless asked (``min_frames``): then a clip of at least that many frames
gives one window held at its last pose, with its last real frame and the hold given as keys and
the losses counting only its real frames (a frozen tail is never a target).
``corpus.json`` counts them per split.

**Windows** (:class:`CorpusWindows`): a :class:`scenemi.model.train.MotionWindowDataset` over the clips
of a split, plus their left/right mirror images (the whole clip mirrored with
:func:`scenemi.core.features.mirror`, then cut), and optionally a synthetic scene per window from
``scene_fn(window_motion, seed)``.

**Re-running** reuses a clip file when its source (and ASF) size and mtime, the frame rate, the
split and the scenemi version recorded in ``corpus.json`` are unchanged; failed files are retried.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from scenemi import __version__
from scenemi.core.body import ASSET_DIR
from scenemi.errors import InputError
from scenemi.core.features import mirror as mirror_motion
from scenemi.core.io.atomic import write_json
from scenemi.core.motion import Motion, load_motion, save_motion
from scenemi.core.scene import Scene
from scenemi.model.train import MotionWindowDataset, compute_stats

_log = logging.getLogger("scenemi")

SPLITS = ("train", "val", "test", "heldout")
#: The Bandai Namco style that never trains (in both datasets), for a style-held-out evaluation.
HELD_OUT_STYLE = "feminine"
DEFAULT_FRACTIONS = (0.8, 0.1, 0.1)
#: the split of the reference corpus (Bandai Namco dataset-1 + dataset-2 sample, CMU 01_01, HDM05)
COMMITTED_SPLIT = ASSET_DIR / "corpus_split.json"
#: licence notes, keyed by the dataset folder (the first path component under the mocap root)
LICENCES = {
    "bandai-namco": "CC BY-NC 4.0 (Bandai Namco Research Motion Dataset; non-commercial use only)",
    "cmu": "free for any use (CMU Graphics Lab Motion Capture Database, mocap.cs.cmu.edu)",
    "hdm05": "HDM05 terms of use (cite Mueller et al., Documentation Mocap Database HDM05, CG-2007-2)",
}
UNKNOWN_LICENCE = "see the dataset's licence"
SHORT_POLICY = ("skipped by default: clips shorter than a window give no window, unless the window dataset's "
                "min_frames holds them at their last pose (losses on their real frames only)")
#: folder names that carry a dataset's own split
_OWN_SPLIT = {"train": "train", "training": "train", "val": "val", "validation": "val", "test": "test"}
_MOTION_EXT = {".bvh", ".amc"}
_CORPUS_FORMAT = 1


# ----------------------------------------------------------------------------------- discovery
@dataclass(frozen=True)
class ClipSource:
    """One mocap file found under the root.

    ``path``/``asf`` are real paths (for reading); ``rel``/``asf_rel`` are relative to the root,
    with ``/`` separators (what the corpus records). ``problem`` is set when the file cannot be
    imported as found (an AMC without its ASF, a clip id that two files share).
    """

    clip_id: str
    path: Path
    rel: str
    dataset: str
    licence: str
    asf: Path | None = None
    asf_rel: str | None = None
    problem: str | None = None


def clip_id_of(rel: str) -> str:
    """``a/b/c.bvh`` -> ``a__b__c``."""
    p = rel.replace(os.sep, "/")
    stem = p.rsplit(".", 1)[0] if "." in p.rsplit("/", 1)[-1] else p
    return stem.replace("/", "__")


def licence_of(dataset: str) -> str:
    return LICENCES.get(dataset, UNKNOWN_LICENCE)


def _find_asf(amc: Path, asfs: list[Path]) -> tuple[Path | None, str | None]:
    """The ASF of an AMC: the only .asf in its folder, else the one whose name is the AMC's prefix
    (HDM05 ``HDM_bd.asf`` for ``HDM_bd_*.amc``; CMU ``01.asf`` for ``01_02.amc``)."""
    if len(asfs) == 1:
        return asfs[0], None
    stem = amc.stem.lower()
    matches = [a for a in asfs if stem.startswith(a.stem.lower() + "_") or stem == a.stem.lower()]
    if matches:
        return max(matches, key=lambda a: len(a.stem)), None
    if not asfs:
        return None, "no .asf skeleton in its folder"
    return None, f"{len(asfs)} .asf files in its folder and none is named as its prefix " \
                 f"({', '.join(sorted(a.name for a in asfs))})"


def discover_mocap(root) -> list[ClipSource]:
    """Every ``.bvh`` and ``.amc`` under ``root`` (recursively, hidden entries skipped, symlinks
    followed once), sorted by clip id; each AMC with its ASF (see :func:`_find_asf`)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "not a folder")
    found: list[ClipSource] = []
    seen_dirs: set[str] = set()
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        real = os.path.realpath(dirpath)
        if real in seen_dirs:           # a symlink loop
            dirnames[:] = []
            continue
        seen_dirs.add(real)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        files = sorted(f for f in filenames if not f.startswith("."))
        d = Path(dirpath)
        asfs = [d / f for f in files if f.lower().endswith(".asf")]
        for f in files:
            ext = os.path.splitext(f)[1].lower()
            if ext not in _MOTION_EXT:
                continue
            path = d / f
            rel = path.relative_to(root).as_posix()
            dataset = rel.split("/", 1)[0] if "/" in rel else ""
            asf = asf_rel = problem = None
            if ext == ".amc":
                asf, problem = _find_asf(path, asfs)
                asf_rel = None if asf is None else asf.relative_to(root).as_posix()
            found.append(ClipSource(clip_id_of(rel), path, rel, dataset, licence_of(dataset), asf, asf_rel, problem))
    found.sort(key=lambda s: (s.clip_id, s.rel))
    out: list[ClipSource] = []
    for s in found:                     # x.bvh and x.amc in one folder would share an id
        if out and out[-1].clip_id == s.clip_id:
            s = ClipSource(s.clip_id, s.path, s.rel, s.dataset, s.licence, s.asf, s.asf_rel,
                           f"clip id {s.clip_id!r} is already taken by {out[-1].rel}")
        out.append(s)
    return out


# ----------------------------------------------------------------------------------- split
def _unit_hash(text: str) -> float:
    """A number in [0, 1) from the sha1 of ``text`` (stable across runs, machines, Python versions)."""
    return int(hashlib.sha1(text.encode("utf-8")).hexdigest()[:16], 16) / float(1 << 64)


def _check_fractions(fractions) -> tuple[float, float, float]:
    f = tuple(float(x) for x in fractions)
    if len(f) != 3 or min(f) < 0 or abs(sum(f) - 1.0) > 1e-6:
        raise ValueError(f"fractions must be three non-negative numbers (train, val, test) summing to 1, "
                         f"got {fractions}")
    return f


def source_of(clip_id: str) -> str:
    """The dataset (studio) a clip comes from: ``bandai-namco``, ``hdm05``, ``cmu``..."""
    return clip_id.split("__", 1)[0]


def bandai_style(clip_id: str) -> str | None:
    """The style of a Bandai Namco clip (``dataset-2_walk_feminine_001`` -> ``feminine``), else None."""
    if not clip_id.startswith("bandai-namco__"):
        return None
    parts = clip_id.rsplit("__", 1)[-1].split("_")
    return parts[-2] if len(parts) >= 4 and parts[0].startswith("dataset-") else None


#: Source-held-out rules: a clip that matches one never trains (nor validates). The whole CMU
#: dataset (another lab, actor, skeleton), and one whole Bandai style. The Bandai data names no
#: actor, so an actor who also performed other styles may still be in training.
HOLDOUT_RULES: dict[str, Callable[[str], bool]] = {
    "cmu": lambda cid: source_of(cid) == "cmu",
    f"bandai_{HELD_OUT_STYLE}": lambda cid: bandai_style(cid) == HELD_OUT_STYLE,
}


def held_out_by(clip_id: str) -> list[str]:
    """The names of the held-out rules a clip matches."""
    return [name for name, rule in HOLDOUT_RULES.items() if rule(clip_id)]


def _is_hdm05_test(cid: str) -> bool:
    return source_of(cid) == "hdm05" and split_of(cid) == "test"


#: The evaluation sets (clip id -> member), none of which shares a clip with training:
#: ``in_distribution`` is the test split's clips of the training sources (same studio, actors and
#: styles as training); ``hdm05_test`` HDM05's own test actors (the dataset splits by actor);
#: then one set per held-out rule.
EVAL_SETS: dict[str, Callable[[str], bool]] = {
    "in_distribution": lambda cid: split_of(cid) == "test" and not held_out_by(cid)
    and source_of(cid) != "hdm05",
    "hdm05_test": _is_hdm05_test,
    **HOLDOUT_RULES,
}


def split_of(clip_id: str, fractions: Sequence[float] = DEFAULT_FRACTIONS) -> str:
    """``"train"``, ``"val"``, ``"test"`` or ``"heldout"`` for a clip, from its id alone.

    A folder named ``test`` (``val``) in the id puts the clip in test (val); one named ``train``
    leaves it to train or val, in the ratio of their fractions. Otherwise the sha1 of the id falls
    into ``fractions`` = (train, val, test). A clip of a held-out source (:data:`HOLDOUT_RULES`)
    that would be train or val is ``heldout``; test stays test.
    """
    split = _split_by_hash(clip_id, fractions)
    return "heldout" if split != "test" and held_out_by(clip_id) else split


def _split_by_hash(clip_id: str, fractions: Sequence[float]) -> str:
    f_train, f_val, _ = _check_fractions(fractions)
    u = _unit_hash(clip_id)
    folders = [_OWN_SPLIT.get(p.lower()) for p in clip_id.split("__")[:-1]]
    own = [s for s in folders if s]
    if own:
        if own[-1] != "train":
            return own[-1]
        tv = f_train + f_val
        return "train" if tv == 0 or u < f_train / tv else "val"
    if u < f_train:
        return "train"
    return "val" if u < f_train + f_val else "test"


def window_seed(clip_id: str, start: int, mirrored: bool) -> int:
    """The seed of a window's synthetic scene: a stable 32-bit hash of (clip id, start, mirrored)."""
    return int(hashlib.sha1(f"{clip_id}|{int(start)}|{int(bool(mirrored))}".encode()).hexdigest()[:8], 16)


def window_starts(valid: np.ndarray, window: int, stride: int) -> list[int]:
    """The windows :class:`MotionWindowDataset` cuts: every ``stride`` frames plus the tail, those
    with an invalid frame left out (kept equal to its rule; a test compares the counts)."""
    n = len(valid)
    if n < window:
        return []
    starts = list(range(0, n - window + 1, stride))
    if starts[-1] != n - window:
        starts.append(n - window)
    valid = np.asarray(valid, bool)
    return [s for s in starts if valid[s:s + window].all()]


# ----------------------------------------------------------------------------------- build
def _stat(path: Path | None) -> tuple[int | None, int | None]:
    if path is None:
        return None, None
    st = os.stat(path)
    return int(st.st_size), int(st.st_mtime_ns)


def _relative_message(e: Exception, root: Path, src: ClipSource) -> str:
    """The error without this machine's paths: the file relative to the root."""
    if isinstance(e, InputError):
        where = src.rel
        if e.path is not None:
            try:
                where = Path(e.path).resolve().relative_to(root.resolve()).as_posix()
            except ValueError:
                where = Path(e.path).name
        return f"{where}: {e.problem}"
    return f"{src.rel}: {type(e).__name__}: {e}"


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _totals(entries: Iterable[dict], mirror: bool) -> dict:
    entries = list(entries)
    frames = sum(e["frames"] for e in entries)
    seconds = sum(e["seconds"] for e in entries)
    return {"clips": len(entries), "short_clips": sum(bool(e["short"]) for e in entries), "frames": frames,
            "seconds": round(seconds, 3), "hours": round(seconds / 3600.0, 4),
            "windows": sum(e["windows"] for e in entries) * (2 if mirror else 1)}


def _emit(log, msg: str, level: int = logging.INFO) -> None:
    if log is None:
        _log.log(level, msg)
    elif isinstance(log, logging.Logger):
        log.log(level, msg)
    else:
        log(msg)


def build_corpus(root, out_dir, fps: float = 30, window: int = 121, stride: int = 30, mirror: bool = True,
                 log: logging.Logger | Callable[[str], None] | None = None,
                 fractions: Sequence[float] = DEFAULT_FRACTIONS, progress: bool = True) -> dict:
    """Import every clip under ``root`` into ``out_dir`` (see the module doc); returns corpus.json.

    Files that fail to import are reported in ``failures`` (relative path and message) and
    skipped; the build never stops for one. ``window``/``stride``/``mirror`` only set the window
    counts written down (the clip files do not depend on them). ``log``: a logger or a callable
    taking one line (default: the ``scenemi`` logger); ``progress``: a tqdm bar on stderr.
    """
    from tqdm.auto import tqdm

    t0 = time.time()
    root, out = Path(root), Path(out_dir)
    window, stride, fps = int(window), int(stride), float(fps)
    if window < 2 or stride < 1:
        raise ValueError(f"window must be >= 2 and stride >= 1, got {window}, {stride}")
    fractions = _check_fractions(fractions)
    sources = discover_mocap(root)
    clips_dir = out / "clips"
    clips_dir.mkdir(parents=True, exist_ok=True)
    old = _read_json(out / "corpus.json") or {}
    old_clips = {e["id"]: e for e in old.get("clips", []) if isinstance(e, dict) and "id" in e}

    entries: list[dict] = []
    failures: list[dict] = []
    n_reused = n_imported = 0
    bar = tqdm(sources, desc="corpus", unit="clip", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    for src in bar:
        if src.problem:
            failures.append({"source": src.rel, "error": f"{src.rel}: {src.problem}"})
            _emit(log, f"corpus: skipped {src.rel}: {src.problem}", logging.WARNING)
            continue
        split = split_of(src.clip_id, fractions)
        size, mtime = _stat(src.path)
        asf_size, asf_mtime = _stat(src.asf)
        clip_file = clips_dir / f"{src.clip_id}.npz"
        prev = old_clips.get(src.clip_id)
        key = {"source": src.rel, "asf": src.asf_rel, "dataset": src.dataset, "licence": src.licence,
               "source_size": size, "source_mtime_ns": mtime,
               "asf_size": asf_size, "asf_mtime_ns": asf_mtime, "fps": fps, "split": split,
               "scenemi_version": __version__}
        if prev is not None and all(prev.get(k) == v for k, v in key.items()) and clip_file.is_file():
            entry = dict(prev)
            valid = np.ones(entry["frames"], bool)
            if entry.get("invalid_frames"):
                with np.load(clip_file) as z:
                    valid = z["valid"]
            n_reused += 1
        else:
            try:
                motion = _import(src, fps)
            except Exception as e:   # InputError above all; anything else is reported the same way
                msg = _relative_message(e, root, src)
                failures.append({"source": src.rel, "error": msg})
                _emit(log, f"corpus: skipped {msg}", logging.WARNING)
                if not isinstance(e, InputError):
                    _log.debug("corpus: %s", src.rel, exc_info=True)
                continue
            save_motion(clip_file, motion, producer="scenemi.data.corpus", clip_id=src.clip_id, dataset=src.dataset,
                        licence=src.licence, split=split, source_file=src.rel, source_asf=src.asf_rel)
            valid = motion.valid
            n_imported += 1
            entry = {"id": src.clip_id, **key, "frames": len(motion), "seconds": round(len(motion) / fps, 4),
                     "invalid_frames": int((~motion.valid).sum())}
        entry["short"] = entry["frames"] < window
        entry["windows"] = len(window_starts(valid, window, stride))
        entries.append(entry)
    bar.close()

    keep = {e["id"] for e in entries}
    for cid in old_clips.keys() - keep:            # clips that are gone or now fail
        (clips_dir / f"{cid}.npz").unlink(missing_ok=True)

    split_ids = {s: [e["id"] for e in entries if e["split"] == s] for s in SPLITS}
    datasets = sorted({e["dataset"] for e in entries})
    corpus = {
        "format": _CORPUS_FORMAT,
        "producer": f"scenemi {__version__}",
        "params": {"fps": fps, "window": window, "stride": stride, "mirror": bool(mirror),
                   "fractions": list(fractions), "short_clips": SHORT_POLICY,
                   "split_rule": "sha1 of the clip id; a dataset's own train/test folders are kept; "
                                 "held-out sources (HOLDOUT_RULES) are heldout unless test",
                   "held_out": list(HOLDOUT_RULES)},
        "totals": {"all": _totals(entries, mirror),
                   "splits": {s: _totals((e for e in entries if e["split"] == s), mirror) for s in SPLITS},
                   "datasets": {d: {**_totals((e for e in entries if e["dataset"] == d), mirror),
                                    "licence": licence_of(d)} for d in datasets},
                   "failures": len(failures)},
        "failures": failures,
        "build": {"discovered": len(sources), "imported": n_imported, "reused": n_reused,
                  "seconds": round(time.time() - t0, 2)},
        "clips": entries,
    }
    write_json(out / "corpus.json", corpus)
    write_json(out / "split.json", split_ids)
    tot = corpus["totals"]["all"]
    _emit(log, f"corpus: {tot['clips']} clips, {tot['hours']:.2f} h, {tot['windows']} windows "
               f"({n_imported} imported, {n_reused} reused), {len(failures)} failures, "
               f"{corpus['build']['seconds']:.1f} s")
    return corpus


def _import(src: ClipSource, fps: float) -> Motion:
    from scenemi.core.retarget import import_motion

    motion = import_motion(src.path, asf=src.asf, fps=fps)
    if len(motion) == 0:
        raise InputError(src.path, "no frames")
    return motion


# ----------------------------------------------------------------------------------- reading
def read_corpus(out_dir) -> dict:
    """``out_dir/corpus.json`` (InputError when there is none)."""
    path = Path(out_dir) / "corpus.json"
    info = _read_json(path)
    if not isinstance(info, dict) or "clips" not in info:
        raise InputError(path, "no readable corpus.json: build the corpus first (scripts/build_corpus.py)")
    return info


def _split_names(split) -> list[str]:
    names = [split] if isinstance(split, str) else list(split)
    bad = [s for s in names if s not in SPLITS]
    if bad or not names:
        raise InputError(None, f"unknown split {split!r}; choose from {list(SPLITS)} (or a list of them)")
    return names


def eval_set_ids(out_dir, name: str) -> list[str]:
    """The clip ids of evaluation set ``name`` (:data:`EVAL_SETS`) in a built corpus, sorted;
    never a train or val clip."""
    if name not in EVAL_SETS:
        raise InputError(None, f"unknown evaluation set {name!r}; choose from {list(EVAL_SETS)}")
    info = read_corpus(out_dir)
    rule = EVAL_SETS[name]
    return sorted(c["id"] for c in info["clips"] if c["split"] in ("test", "heldout") and rule(c["id"]))


def load_eval_set(out_dir, name: str) -> list[Motion]:
    """The clips of evaluation set ``name`` as Motions (see :func:`eval_set_ids`)."""
    out = Path(out_dir)
    motions = []
    for cid in eval_set_ids(out, name):
        m = load_motion(out / "clips" / f"{cid}.npz")
        m.meta.setdefault("clip_id", cid)
        motions.append(m)
    return motions


def load_corpus(out_dir, split="train") -> list[Motion]:
    """The clips of one split (or a list of splits) as Motions, in split.json order; each Motion's
    ``meta`` has ``clip_id``, ``dataset``, ``licence``, ``split`` and ``source_file``."""
    out = Path(out_dir)
    read_corpus(out)
    ids = _read_json(out / "split.json")
    if not isinstance(ids, dict):
        raise InputError(out / "split.json", "missing or unreadable: rebuild the corpus")
    motions = []
    for s in _split_names(split):
        for cid in ids.get(s, []):
            m = load_motion(out / "clips" / f"{cid}.npz")
            m.meta.setdefault("clip_id", cid)
            motions.append(m)
    return motions


class CorpusWindows(MotionWindowDataset):
    """The windows of a corpus split, for :func:`scenemi.model.train.train`.

    Args:
        out_dir: a folder made by :func:`build_corpus`.
        split: ``"train"``, ``"val"``, ``"test"`` or a list of them.
        window, stride: default the corpus's build parameters.
        mirror: add the left/right mirror image of every clip (the whole clip mirrored, then cut):
            twice the windows; a clip's mirrored windows follow its own. Default: the corpus's
            build parameter (``--no-mirror`` builds have none).
        scene_fn: ``scene_fn(window_motion, seed) -> Scene | None``, called lazily per window with
            the window cut out of the (mirrored) clip in the world frame (grounded: floor z = 0) and
            ``seed = window_seed(clip_id, start, mirrored)``; the scene must be in that world frame.
            Scenes are kept in an LRU of ``scene_cache`` windows (rebuilt on a miss, so scene_fn
            must be deterministic in its seed). None: no scene (c_g dropped, zero BPS).
        cache: keep computed items in memory (about 0.25 MB a window, so off by default: the
            reference corpus's 2,418 train windows would hold 0.6 GB).
        body, signed, min_frames, grid_centre: as :class:`MotionWindowDataset`.

    Clips shorter than a window give no window, unless ``min_frames``. ``window_info(i)`` tells which clip, start and
    mirror an item comes from.
    """

    def __init__(self, out_dir, split="train", window: int | None = None, stride: int | None = None,
                 mirror: bool | None = None, scene_fn: Callable[[Motion, int], Scene | None] | None = None,
                 scene_cache: int = 256, cache: bool = False, body=None, signed: bool | None = None,
                 min_frames: int | None = None, grid_centre: str = "first"):
        info = read_corpus(out_dir)
        params = info.get("params", {})
        window = int(params.get("window", 121) if window is None else window)
        stride = int(params.get("stride", 30) if stride is None else stride)
        mirror = bool(params.get("mirror", True)) if mirror is None else bool(mirror)
        self.split, self.mirror, self.out_dir = split, mirror, Path(out_dir)
        clips = load_corpus(out_dir, split)
        if not clips:
            raise InputError(out_dir, f"split {split!r} of the corpus has no clips")
        motions, self._keys = [], []
        for m in clips:
            cid = m.meta["clip_id"]
            motions.append(m)
            self._keys.append((cid, False))
            if self.mirror:
                L, tr, sk = mirror_motion(m.local_rotmats, m.transl, m.skeleton)
                motions.append(Motion(L, tr, sk, m.fps, m.valid.copy(), {**m.meta, "mirrored": True}))
                self._keys.append((cid, True))
        super().__init__(motions, None, window, stride, cache=cache, body=body, signed=signed,
                         fps=float(params.get("fps", 30.0)), min_frames=min_frames, grid_centre=grid_centre)
        self.scene_fn = scene_fn
        self.scene_cache = int(scene_cache)
        self._scenes: OrderedDict[tuple, Scene | None] = OrderedDict()

    def window_info(self, i: int) -> dict:
        mi, s = self.index[i]
        cid, mirrored = self._keys[mi]
        return {"clip_id": cid, "start": s, "mirrored": mirrored, "seed": window_seed(cid, s, mirrored)}

    def window_sources(self) -> list[str]:
        """The source (:func:`source_of`) of every window, for source-balanced training."""
        return [source_of(self._keys[mi][0]) for mi, _ in self.index]

    def window_room_kinds(self) -> list[str | None]:
        """The kind of every window's room (``"around"``, ``"shortcut"``; None: no room), where the
        ``scene_fn`` can tell it without building the room (``scene_fn.kind(seed)``, as
        :class:`scenemi.data.rooms.PrecomputedRooms` can); all None otherwise."""
        kind = getattr(self.scene_fn, "kind", None)
        return [kind(self.window_info(i)["seed"]) if kind else None for i in range(len(self))]

    def window_motion(self, i: int) -> tuple[int, Motion]:
        """``(seed, window)``: window ``i`` cut out of its (mirrored) clip, world frame, as
        ``scene_fn`` receives it."""
        mi, s = self.index[i]
        cid, mirrored = self._keys[mi]
        m = self.motions[mi]
        w = m.slice(s, s + self.window)
        w._joints = m.joints[s:s + self.window]           # FK of the clip, already there
        w.meta.update(clip_id=cid, window_start=s, mirrored=mirrored)
        return window_seed(cid, s, mirrored), w

    def scene(self, i: int) -> Scene | None:
        """The scene of window ``i`` (None without ``scene_fn``)."""
        if self.scene_fn is None:
            return None
        mi, s = self.index[i]
        cid, mirrored = self._keys[mi]
        key = (cid, s, mirrored)
        if key in self._scenes:
            self._scenes.move_to_end(key)
            return self._scenes[key]
        seed, w = self.window_motion(i)
        scene = self.scene_fn(w, seed)
        if scene is not None and not isinstance(scene, Scene):
            raise TypeError(f"scene_fn must return a scenemi.core.scene.Scene or None, got {type(scene).__name__}")
        self._scenes[key] = scene
        while len(self._scenes) > self.scene_cache:
            self._scenes.popitem(last=False)
        return scene

    def __getitem__(self, i: int) -> dict:
        if self.scene_fn is None or (self.cache and i in self._cache):
            return super().__getitem__(i)
        # MotionWindowDataset reads the scene of motion ``mi`` as self.scenes[mi]: give it this
        # window's scene for the duration of the call (DataLoader workers are processes, not threads)
        saved, self.scenes = self.scenes, _Constant(self.scene(i))
        try:
            return super().__getitem__(i)
        finally:
            self.scenes = saved


class _Constant:
    """A sequence whose every element is one value."""

    def __init__(self, value):
        self.value = value

    def __getitem__(self, _):
        return self.value


# ----------------------------------------------------------------------------------- statistics
def corpus_stats(out_dir, mirror: bool | None = None, stride: int | None = None, progress: bool = False):
    """Mean / std of the 201-D canonical features over the train windows, via
    :func:`scenemi.model.train.compute_stats`: with their mirror images when ``mirror`` (default: the
    corpus's build parameter, as the windows are trained). Written to ``out_dir/stats.json``
    (``mean``, ``std`` as :meth:`Stats.to_dict`, plus what they cover); returns the
    :class:`scenemi.model.checkpoint.Stats` (for ``scenemi.model.train.train(..., stats=...)``)."""
    from scenemi.model.checkpoint import STD_FLOOR

    ds = CorpusWindows(out_dir, "train", stride=stride, mirror=mirror)
    stats = compute_stats(_Progress(ds) if progress else ds)
    write_json(Path(out_dir) / "stats.json",
               {**stats.to_dict(), "split": "train", "windows": len(ds), "frames": len(ds) * ds.window,
                "window": ds.window, "stride": ds.stride, "mirror": ds.mirror, "std_floor": STD_FLOOR,
                "producer": f"scenemi {__version__}"})
    return stats


class _Progress:
    """A dataset wrapper that advances a tqdm bar as items are read in order."""

    def __init__(self, ds):
        from tqdm.auto import tqdm

        self.ds = ds
        self.bar = tqdm(total=len(ds), desc="stats", unit="window", file=sys.stderr, dynamic_ncols=True)

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        item = self.ds[i]
        self.bar.update(1)
        if self.bar.n >= len(self.ds):
            self.bar.close()
        return item
