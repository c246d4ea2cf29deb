"""The stature the furniture suggests: ``scenemi run --stature-from-furniture``'s second pass.

The world's metric scale comes from the person: ``subject_height_m``, or BlazePose's own size
(about 1.6 m for every adult). The objects stage also measures it the other way round: each
catalogue item has its real size, and in a world k times too large the furniture fits at about
k times that size (``objects/objects.json``'s ``meta.world_scale``,
:func:`stages.objects.stage.scale_evidence`, which also says whether the two disagree).
:func:`furniture_statures` reads that evidence for each video and gives the stature that would
agree with the furniture where they do; :func:`write_stature_config` writes it as a
Snakemake config file (a ``subject_height_m`` mapping), so that the second pass reruns ``hmr``
and everything after it for those videos only.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from pipeline.paths import Layout


def furniture_statures(results: str | os.PathLike, videos) -> dict[str, dict]:
    """``{video: {"subject_height_m", "median_scale", "objects", "body_height_m"}}`` for the videos
    whose objects stage found the furniture disagreeing with the world's scale (``disagrees``); a
    video without ``objects.json``, without evidence or without a suggestion is left out."""
    lay = Layout(results)
    out = {}
    for video in videos:
        path = lay.objects_json(video)
        if not path.is_file():
            continue
        ev = (json.loads(path.read_text()).get("meta") or {}).get("world_scale") or {}
        if not ev.get("disagrees") or ev.get("suggested_subject_height_m") is None:
            continue
        out[video] = {"subject_height_m": float(ev["suggested_subject_height_m"]),
                      "median_scale": float(ev["median_scale"]), "objects": int(ev["objects"]),
                      "body_height_m": ev.get("body_height_m")}
    return out


def write_stature_config(statures: dict[str, dict], path: str | os.PathLike) -> Path:
    """A Snakemake config file (JSON, which YAML reads) with ``subject_height_m: {video: metres}``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"subject_height_m": {v: s["subject_height_m"] for v, s in statures.items()}},
                               indent=2) + "\n")
    return path
