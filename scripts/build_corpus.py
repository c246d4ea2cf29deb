"""Build the SceneMI training corpus from a folder of public mocap.

    python scripts/build_corpus.py MOCAP_ROOT OUT_DIR [--stride 30] [--window 121] [--no-mirror]
                                   [--split-asset scenemi/assets/corpus_split.json]

MOCAP_ROOT holds one folder per dataset (``bandai-namco/``, ``cmu/``, ``hdm05/{train,test}/...``);
every BVH, and every AMC with the ASF beside it, becomes a clip. Writes OUT_DIR/clips/*.npz,
corpus.json, split.json and stats.json (see ``scenemi.data.corpus``), then prints the totals as JSON.
Re-running reuses the clips whose source files did not change. ``--split-asset`` also writes the
clip ids per split to that file (the committed ``scenemi/assets/corpus_split.json`` is made so).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from scenemi.data.corpus import SPLITS, build_corpus, corpus_stats
from scenemi.errors import InputError
from scenemi.core.io.atomic import write_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mocap_root", help="folder of mocap datasets (BVH, ASF/AMC)")
    ap.add_argument("out_dir", help="where the corpus goes")
    ap.add_argument("--stride", type=int, default=30, help="frames between window starts (default 30)")
    ap.add_argument("--window", type=int, default=121, help="window length in frames (default 121)")
    ap.add_argument("--fps", type=float, default=30.0, help="frame rate of the clips (default 30)")
    ap.add_argument("--no-mirror", action="store_true", help="no left/right mirrored copies")
    ap.add_argument("--no-stats", action="store_true", help="skip the normalisation statistics")
    ap.add_argument("--split-asset", metavar="JSON", help="also write {split: [clip ids]} to this file")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t0 = time.time()
    try:
        corpus = build_corpus(args.mocap_root, args.out_dir, fps=args.fps, window=args.window,
                              stride=args.stride, mirror=not args.no_mirror)
        t_build = time.time() - t0
        if not args.no_stats:
            corpus_stats(args.out_dir, progress=True)
    except InputError as e:
        print(f"build_corpus: error: {e}", file=sys.stderr)
        return 2
    if args.split_asset:
        write_json(args.split_asset, {s: [c["id"] for c in corpus["clips"] if c["split"] == s]
                                      for s in SPLITS})
    report = {"totals": corpus["totals"], "failures": corpus["failures"], "build": corpus["build"],
              "build_seconds": round(t_build, 1), "stats_seconds": round(time.time() - t0 - t_build, 1),
              "total_seconds": round(time.time() - t0, 1)}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
