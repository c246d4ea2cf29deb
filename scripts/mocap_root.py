"""Lay out the mocap root that the 4.4 h corpus is built from (links, no copies).

    python scripts/mocap_root.py MOCAP_DIR DATASET2_FULL_DIR OUT_ROOT

``MOCAP_DIR`` holds ``bandai-namco/{dataset-1,dataset-2-sample}``, ``cmu`` and ``hdm05`` (as the
shared data folder does); ``DATASET2_FULL_DIR`` is the extracted Bandai Namco dataset 2
(``tar -xJf dataset-2-full.tar.xz``: its ``data/*.bvh``). The full dataset repeats the 280 clips
of the sample under the same names: those keep their ids (``bandai-namco__dataset-2-sample__*``)
and so their committed split, and only the other 2,622 are linked under
``bandai-namco/dataset-2/``. Then ``scripts/build_corpus.py OUT_ROOT CORPUS``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mocap_dir", type=Path)
    ap.add_argument("dataset2_full", type=Path)
    ap.add_argument("out_root", type=Path)
    args = ap.parse_args(argv)
    src, full, out = args.mocap_dir.resolve(), args.dataset2_full.resolve(), args.out_root
    data = full / "data" if (full / "data").is_dir() else full
    full_bvh = sorted(data.glob("*.bvh"))
    sample = src / "bandai-namco" / "dataset-2-sample"
    missing = [p for p in (src / "bandai-namco" / "dataset-1", sample, src / "cmu", src / "hdm05") if not p.is_dir()]
    if missing or not full_bvh:
        what = ", ".join(map(str, missing)) or f"no .bvh under {data}"
        print(f"mocap_root: error: missing {what}", file=sys.stderr)
        return 2
    (out / "bandai-namco" / "dataset-2").mkdir(parents=True, exist_ok=True)
    for name, target in (("bandai-namco/dataset-1", src / "bandai-namco" / "dataset-1"),
                         ("bandai-namco/dataset-2-sample", sample), ("cmu", src / "cmu"), ("hdm05", src / "hdm05")):
        link = out / name
        if not link.exists():
            link.symlink_to(target, target_is_directory=True)
    in_sample = {p.name for p in sample.glob("*.bvh")}
    n = 0
    for p in full_bvh:
        link = out / "bandai-namco" / "dataset-2" / p.name
        if p.name not in in_sample and not link.exists():
            link.symlink_to(p)
        n += p.name not in in_sample
    print(f"mocap_root: {out}: dataset-2 {n} clips beside the sample's {len(in_sample)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
