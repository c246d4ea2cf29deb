"""Checkpoint selection on a held-out source.

The in-distribution validation loss keeps falling while a run fits its training studio at the
cost of the others (evaluation.md, the augmentation ablation), so a run scores its EMA weights on
windows of a source it never trains on and keeps the best of them (``best.safetensors``).

The score of one setting is the default output's MPJE-all over that of slerp interpolation of
the same keys (:func:`scenemi.core.baselines.interpolate`): below 1 the network beats
interpolating its keys, and settings of very different errors weigh alike. The score of the
weights is the mean over the settings. Keys, key noise and sampling noise are seeded per window,
so two calls on the same weights give the same score, and scoring never touches the training's
random streams.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from scenemi.core import metrics as M
from scenemi.core.baselines import interpolate, noisy_keys
from scenemi.core.motion import Motion
from scenemi.errors import InputError

WINDOW = 121


def key_frames(interval: int, n: int = WINDOW) -> np.ndarray:
    """Key indices every ``interval`` frames of an ``n``-frame window, its last frame included."""
    return np.unique(np.r_[np.arange(0, n, interval), n - 1])


def cut_windows(motions: list[Motion], max_windows: int, window: int = WINDOW) -> list[tuple[str, Motion]]:
    """Non-overlapping ``window``-frame windows of the clips, named ``clip@start``; at most
    ``max_windows``, spread evenly over all candidates (deterministic)."""
    cands = []
    for m in motions:
        for s in range(0, len(m) - window + 1, window):
            cands.append((f"{m.meta.get('clip_id', m.meta.get('source', '?'))}@{s}", m.slice(s, s + window)))
    if len(cands) > max_windows:
        idx = np.linspace(0, len(cands) - 1, max_windows).astype(int)
        cands = [cands[i] for i in idx]
    return cands


@dataclass
class HeldOutScore:
    """Scores weights on fixed windows: ``score(bundle)`` returns ``{"score", "<setting>": ratio}``.

    Attributes:
        windows: ground-truth windows of the held-out source (``window`` frames each).
        settings: ``(key interval, key noise level)`` pairs; the default is the pipeline's case
            (noisy keys every 15 frames) and the sparse one (clean keys every 60).
        steps: respaced sampling steps; fewer than the default 100 to keep a score cheap (the
            ranking of checkpoints is what matters, not the figure).
        name: the source's name, for the log.
    """

    windows: list[Motion]
    settings: tuple[tuple[int, float], ...] = ((15, 1.0), (60, 0.0))
    steps: int = 25
    name: str = "held-out"
    _cases: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self):
        if not self.windows:
            raise InputError(None, f"checkpoint selection: no window of at least {WINDOW} frames in {self.name!r}")
        for interval, level in self.settings:
            keys = key_frames(interval, len(self.windows[0]))
            kins = [noisy_keys(gt, keys, level, seed=i) if level > 0 else gt for i, gt in enumerate(self.windows)]
            interp = float(np.mean([M.mpje_all(interpolate(k, keys).joints, gt.joints)
                                    for k, gt in zip(kins, self.windows)]))
            self._cases.append((f"{'noisy' if level > 0 else 'clean'}_{interval}", keys, kins, interp))

    @classmethod
    def from_corpus(cls, corpus_dir, set_name: str, max_windows: int = 8, **kw) -> "HeldOutScore":
        """Windows of evaluation set ``set_name`` (:data:`scenemi.data.corpus.EVAL_SETS`) of a corpus."""
        from scenemi.data.corpus import load_eval_set

        wins = cut_windows(load_eval_set(corpus_dir, set_name), max_windows)
        return cls([w for _, w in wins], name=set_name, **kw)

    @torch.no_grad()
    def __call__(self, bundle) -> dict:
        from scenemi.model.sampler import inbetween_many, prepare_keys

        out = {}
        quiet = logging.getLogger("scenemi")
        level = quiet.level
        quiet.setLevel(logging.ERROR)   # the key-departure warning of every window of every score
        try:
            for name, keys, kins, interp in self._cases:
                seqs = [prepare_keys(k, keys, fps=k.fps, seed=i) for i, k in enumerate(kins)]
                # the network's own output: selection measures the network, not the safety net
                res = inbetween_many(seqs, bundle, steps=self.steps, key_validation=False)
                err = float(np.mean([M.mpje_all(r.joints, gt.joints) for r, gt in zip(res, self.windows)]))
                out[name] = err / interp
        finally:
            quiet.setLevel(level)
        out["score"] = float(np.mean(list(out.values())))
        return out


@dataclass
class CombinedScore:
    """Several held-out sets scored together: each set's :class:`HeldOutScore`, and the mean of
    their scores as ``"score"`` (so that a set with more windows does not outweigh a smaller
    one). Keys ``"<set>/<setting>"`` and ``"<set>/score"`` hold each set's figures."""

    parts: list[HeldOutScore]

    @classmethod
    def from_corpus(cls, corpus_dir, set_names, max_windows: int = 8, **kw) -> "CombinedScore | HeldOutScore":
        """One set (a name) gives its :class:`HeldOutScore`; several (a list, or names joined by
        commas) give their combination."""
        names = [n.strip() for n in (set_names.split(",") if isinstance(set_names, str) else set_names) if n.strip()]
        if not names:
            raise InputError(None, "checkpoint selection: no evaluation set named")
        parts = [HeldOutScore.from_corpus(corpus_dir, n, max_windows, **kw) for n in names]
        return parts[0] if len(parts) == 1 else cls(parts)

    def __call__(self, bundle) -> dict:
        out = {}
        for part in self.parts:
            for k, v in part(bundle).items():
                out[f"{part.name}/{k}"] = v
        out["score"] = float(np.mean([out[f"{p.name}/score"] for p in self.parts]))
        return out
