"""File formats: mocap (``bvh``, ``asf_amc``) and atomic writes (``atomic``)."""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError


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
