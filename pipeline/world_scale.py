"""The stature the furniture suggests: ``scenemi run --stature-from-furniture``'s second pass.

The world's metric scale comes from the person: ``subject_height_m``, or BlazePose's own size
(about 1.6 m for every adult). The objects stage also measures it the other way round: each
catalogue item has its real size, and in a world k times too large the furniture fits at about
k times that size (``objects/objects.json``'s ``meta.world_scale``,
:func:`stages.objects.stage.scale_evidence`). :func:`furniture_statures` reads that evidence for
each video and gives the stature that would agree with the furniture where the two disagree by
more than :data:`stages.objects.stage.SCALE_WARN`; :func:`write_stature_config` writes it as a
Snakemake config file (a ``subject_height_m`` mapping), so that the second pass reruns ``hmr``
and everything after it for those videos only.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from pipeline.paths import Layout


def furniture_statures(results: str | os.PathLike, videos, threshold: float | None = None) -> dict[str, dict]:
    """``{video: {"subject_height_m", "median_scale", "objects", "body_height_m"}}`` for the videos
    whose furniture fits at a median scale more than ``threshold`` (default
    :data:`stages.objects.stage.SCALE_WARN`) away from 1; a video without ``objects.json``
    or without evidence (fewer than 2 named catalogue objects) is left out."""
    from stages.objects.stage import SCALE_WARN

    threshold = SCALE_WARN if threshold is None else float(threshold)
    lay = Layout(results)
    out = {}
    for video in videos:
        path = lay.objects_json(video)
        if not path.is_file():
            continue
        ev = (json.loads(path.read_text()).get("meta") or {}).get("world_scale") or {}
        k, h = ev.get("median_scale"), ev.get("suggested_subject_height_m")
        if k is None or h is None or abs(float(k) - 1.0) <= threshold:
            continue
        out[video] = {"subject_height_m": float(h), "median_scale": float(k), "objects": int(ev["objects"]),
                      "body_height_m": ev.get("body_height_m")}
    return out


def write_stature_config(statures: dict[str, dict], path: str | os.PathLike) -> Path:
    """A Snakemake config file (JSON, which YAML reads) with ``subject_height_m: {video: metres}``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"subject_height_m": {v: s["subject_height_m"] for v, s in statures.items()}},
                               indent=2) + "\n")
    return path
