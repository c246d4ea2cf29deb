"""File formats: mocap (``bvh``, ``asf_amc``; ``joint_names`` maps their skeletons to SMPL-22) and
atomic writes (``atomic``)."""
from __future__ import annotations

import hashlib
from pathlib import Path

from scenemi.errors import InputError


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file, read in 1 MB chunks (for asset manifests)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_text(path: str | Path) -> str:
    """A text file, decoded tolerantly (mocap files carry Latin-1 comments), without a BOM;
    missing, folder or unreadable -> InputError naming the file."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, "is a folder, not a file")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(path, f"cannot read file ({e.strerror or e})") from e
    return data.decode("utf-8", errors="replace").lstrip("\ufeff")
