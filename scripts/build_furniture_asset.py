"""Build the shipped furniture catalogue ``scenemi/assets/furniture_cc0.npz`` from the Sweet Home 3D
BlendSwap-CC-0 catalogue (the Debian package ``sweethome3d-furniture``, or any folder in its
layout: ``INDEX.tsv`` + OBJ files), and list it in ``scenemi/assets/MANIFEST.json``.

    python scripts/build_furniture_asset.py CATALOGUE_DIR [--out scenemi/assets/furniture_cc0.npz]

The objects stage retrieves and aligns these meshes to the detected objects, and the training
rooms are furnished with them. Each item is decimated to at most 1,500 triangles and rebuilt as
a closed solid (:class:`scenemi.data.rooms.FurnitureLibrary`), so the file is small (about 0.7 MB
for the 46 items) and loads in milliseconds. About 25 s on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scenemi.core.io import sha256_file  # noqa: E402
from scenemi.core.io.atomic import write_json  # noqa: E402
from scenemi.data.rooms import FurnitureLibrary  # noqa: E402

SOURCE = ("Sweet Home 3D furniture library, catalogue BlendSwap-CC-0 (Debian package sweethome3d-furniture; "
          "models by BlendSwap authors under CC0), decimated and closed by scenemi.data.rooms.FurnitureLibrary")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("catalogue", type=Path, help="a Sweet Home 3D catalogue folder (INDEX.tsv + OBJ files)")
    ap.add_argument("--out", type=Path, default=REPO / "scenemi" / "assets" / "furniture_cc0.npz")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    lib = FurnitureLibrary.load(args.catalogue)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    lib.save(args.out)
    args.out.chmod(0o644)
    manifest_path = args.out.parent / "MANIFEST.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {"assets": {}}
    kinds = sorted({it.kind for it in lib})
    manifest.setdefault("assets", {})[args.out.name] = {
        "description": f"furniture catalogue: {len(lib)} CC0 meshes ({', '.join(kinds)}), object frame "
                       "(metres, z up, base z = 0, front +y), closed solids",
        "size": args.out.stat().st_size,
        "sha256": sha256_file(args.out),
        "source": SOURCE,
        "licence": "CC0-1.0",
        "version": 1,
        "rebuild": "python scripts/build_furniture_asset.py CATALOGUE_DIR (the BlendSwap-CC-0 folder of sweethome3d-furniture)",
    }
    write_json(manifest_path, manifest)
    manifest_path.chmod(0o644)
    print(f"{args.out}: {len(lib)} items ({len(lib.skipped)} skipped), {args.out.stat().st_size / 1e6:.2f} MB, "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
