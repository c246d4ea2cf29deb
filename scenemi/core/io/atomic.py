"""Atomic file writes: write to a temporary name in the same folder, then rename.

An interrupted job therefore never leaves a half-written artifact under the final name.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Iterator

import numpy as np


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` only on success.

    The temporary name keeps the suffix so writers that infer the format from it work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if tmp.exists():  # mkstemp makes owner-only files; artifacts get the usual umask mode
            os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_npz(path: str | os.PathLike, meta: dict | None = None, **arrays) -> None:
    """``np.savez_compressed`` with a ``meta`` JSON string (frame, units, fps, producer, version)."""
    if meta is not None:
        arrays["meta"] = np.array(json.dumps(meta))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


# ---- folders: write everything into a hidden sibling, then rename it into place ---------------

def temp_dir_for(out_dir: str | os.PathLike) -> Path:
    """A new hidden temporary folder beside ``out_dir`` (same file system, so the rename is atomic)."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))


def publish_dir(tmp: str | os.PathLike, out_dir: str | os.PathLike) -> None:
    """Rename ``tmp`` onto ``out_dir``; an old ``out_dir`` is replaced only now."""
    tmp, out_dir = Path(tmp), Path(out_dir)
    os.chmod(tmp, 0o777 & ~_UMASK)  # mkdtemp makes owner-only folders
    if out_dir.exists() or out_dir.is_symlink():
        old = out_dir.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink()
    else:
        os.replace(tmp, out_dir)


def discard_dir(tmp: str | os.PathLike, out_dir: str | os.PathLike) -> None:
    """After a failure: remove ``tmp``, and ``out_dir`` too if it is empty (the workflow engine
    creates output folders before a job runs)."""
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        Path(out_dir).rmdir()  # only succeeds on an empty folder
    except OSError:
        pass
