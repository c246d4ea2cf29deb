"""The ``external`` backend: a mesh per object from any image-to-3D program (InstantMesh,
Hunyuan3D, TripoSR ...), then aligned like a catalogue candidate.

The command is a template (config ``objects_external_command``), for example
``python tools/instantmesh.py --image {crop} --mask {mask} --out {mesh}``. It is split like a
shell line (``shlex``) and each word formatted, then run **without a shell** (no quoting or
injection surprises), once per object, with a timeout. Placeholders:

``{crop}``   the object's crop of the background plate (PNG, the box grown by 10%, RGB)
``{mask}``   the same crop of the object's mask (PNG, 8-bit, 255 = object)
``{mesh}``   where the program must write the mesh (``.ply`` unless ``objects_external_format``
             says ``obj`` / ``glb`` / ``stl`` / ``off``)
``{id}``, ``{label}``, ``{workdir}`` (a scratch folder of this object)

A run that exits non-zero, times out, writes no mesh or an unreadable one raises
:class:`ExternalMeshError` (an :class:`~scenemi.errors.InputError`) naming the object and the
command, with the tail of its stderr.
"""
from __future__ import annotations

import os
import shlex
import subprocess
from pathlib import Path

import cv2
import numpy as np

from scenemi.errors import InputError

#: Grow the object's box by this fraction on each side for the crop.
CROP_MARGIN = 0.1
STDERR_TAIL = 800
FORMATS = ("ply", "obj", "glb", "gltf", "stl", "off")


class ExternalMeshError(InputError):
    """The external mesh program failed for one object."""


def crop_box(box, width: int, height: int, margin: float = CROP_MARGIN) -> tuple[int, int, int, int]:
    """The crop (x0, y0, x1, y1), exclusive ends, of ``box`` grown by ``margin`` and clipped."""
    x0, y0, x1, y1 = [float(v) for v in box]
    mx, my = margin * (x1 - x0), margin * (y1 - y0)
    return (max(0, int(np.floor(x0 - mx))), max(0, int(np.floor(y0 - my))),
            min(width, int(np.ceil(x1 + mx))), min(height, int(np.ceil(y1 + my))))


def format_command(template: str | list, values: dict) -> list[str]:
    """The argument list of ``template`` (a string split like a shell line, or a list) with the
    placeholders filled. An unknown placeholder is an error naming the known ones."""
    words = shlex.split(template) if isinstance(template, str) else [str(w) for w in template]
    if not words:
        raise InputError(None, "objects_external_command is empty")
    try:
        return [w.format(**values) for w in words]
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(None, f"objects_external_command {template!r}: bad placeholder {exc} "
                               f"(known: {', '.join('{' + k + '}' for k in values)})") from None


def generate_mesh(template, image: np.ndarray, mask: np.ndarray, box, obj_id: str, label: str,
                  workdir: str | os.PathLike, *, timeout_s: float = 600.0, fmt: str = "ply", log=None):
    """Run the external program for one object; returns the mesh it wrote (``trimesh.Trimesh``).

    ``image``: the background plate (BGR), ``mask``: the object's full-image mask, ``box``: its
    box (x0, y0, x1, y1). Raises :class:`ExternalMeshError` (see the module doc)."""
    import trimesh

    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FORMATS:
        raise InputError(None, f"objects_external_format {fmt!r}: one of {', '.join(FORMATS)}")
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    H, W = mask.shape[:2]
    x0, y0, x1, y1 = crop_box(box, W, H)
    if x1 <= x0 or y1 <= y0:
        raise ExternalMeshError(None, f"object {obj_id}: empty crop for box {list(box)}")
    crop_p, mask_p, mesh_p = work / f"{obj_id}_crop.png", work / f"{obj_id}_mask.png", work / f"{obj_id}.{fmt}"
    if not cv2.imwrite(str(crop_p), image[y0:y1, x0:x1]) or \
            not cv2.imwrite(str(mask_p), ((mask[y0:y1, x0:x1] > 0) * 255).astype(np.uint8)):
        raise OSError(f"{work}: could not write the crop of {obj_id}")
    if mesh_p.exists():
        mesh_p.unlink()
    values = {"crop": str(crop_p), "mask": str(mask_p), "mesh": str(mesh_p), "id": obj_id,
              "label": label, "workdir": str(work)}
    argv = format_command(template, values)
    cmd = shlex.join(argv)
    if log is not None:
        log.info("%s: external mesh: %s", obj_id, cmd)
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, cwd=os.getcwd())
    except FileNotFoundError as exc:
        raise ExternalMeshError(None, f"object {obj_id}: external mesh command not found: {cmd} ({exc})") from None
    except subprocess.TimeoutExpired as exc:
        tail = _tail(exc.stderr)
        raise ExternalMeshError(None, f"object {obj_id}: external mesh command timed out after {timeout_s:g} s: "
                                      f"{cmd}" + (f"; stderr: {tail}" if tail else "")) from None
    tail = _tail(proc.stderr)
    if proc.returncode != 0:
        raise ExternalMeshError(None, f"object {obj_id}: external mesh command failed (exit {proc.returncode}): "
                                      f"{cmd}" + (f"; stderr: {tail}" if tail else ""))
    if not mesh_p.is_file() or mesh_p.stat().st_size == 0:
        raise ExternalMeshError(mesh_p, f"object {obj_id}: the external mesh command wrote no mesh: {cmd}"
                                        + (f"; stderr: {tail}" if tail else ""))
    try:
        mesh = trimesh.load(str(mesh_p), force="mesh", process=False)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError("no triangles")
    except Exception as exc:
        raise ExternalMeshError(mesh_p, f"object {obj_id}: unreadable mesh from the external command "
                                        f"({type(exc).__name__}: {exc}): {cmd}") from None
    return mesh


def _tail(text) -> str:
    if text is None:
        return ""
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    text = text.strip()
    return text[-STDERR_TAIL:]
