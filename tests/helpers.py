"""Small builders shared by several test modules (importable: pytest puts tests/ on sys.path)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stages import frames

FIXTURES = Path(__file__).parent / "fixtures"
REPO = Path(__file__).resolve().parents[1]


def load_script(relpath: str, name: str | None = None):
    """A script of the repository that is not in a package (``benchmarks/world.py``,
    ``scripts/build_corpus.py``) imported as a module, to test its functions."""
    import importlib.util

    path = REPO / relpath
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def astronaut() -> np.ndarray:
    """The public-domain NASA portrait (512x512, BGR): an upper body for BlazePose."""
    img = cv2.imread(str(FIXTURES / "images" / "astronaut.jpg"), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (512, 512, 3)
    return img


def make_clip(folder: Path, images: list[np.ndarray]) -> Path:
    """Write ``images`` as an image-folder input and extract it with stages.frames; returns video.json."""
    src = folder / "src"
    src.mkdir(parents=True)
    for i, img in enumerate(images):
        assert cv2.imwrite(str(src / f"{i:04d}.png"), img)
    frames.run(src, folder / "frames", {})
    return folder / "frames" / "video.json"


def union_of_boxes(specs):
    """One trimesh of boxes given as (min xyz, max xyz) in the object frame (m, z up): a piece of
    furniture built from its seat, top and legs."""
    import trimesh

    parts = []
    for lo, hi in specs:
        lo, hi = np.array(lo, float), np.array(hi, float)
        parts.append(trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2)))
    return trimesh.util.concatenate(parts)


def legs(w, d, h, t=0.04):
    """The four (min, max) leg boxes of a w x d piece of furniture, h high, legs t thick."""
    return [((x, y, 0.0), (x + t, y + t, h)) for x in (-w / 2, w / 2 - t) for y in (-d / 2, d / 2 - t)]
