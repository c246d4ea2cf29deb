"""Wall time of the whole front end (frames -> segment -> intrinsics -> hmr -> calibrate ->
raw_motion) through Snakemake on a folder of videos, and the seconds of each stage from the
rules' `benchmark:` files.

    python benchmarks/frontend.py VIDEOS_DIR [--cores 2]

Prints one JSON object: total wall seconds, and per video and stage the seconds Snakemake
measured (each job also pays the start of a Python process with its imports).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.formats import read_rule_seconds  # noqa: E402
from pipeline.paths import WILDCARD, Layout  # noqa: E402

STAGES = ("frames", "segment", "intrinsics", "hmr", "calibrate", "raw_motion")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("videos", type=Path)
    ap.add_argument("--cores", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "results"
        t = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(REPO / "workflows" / "Snakefile"),
                            "--cores", str(args.cores), "--keep-going", "--directory", tmp,
                            "--config", f"videos={args.videos.resolve()}", f"results={res}"],
                           cwd=REPO, capture_output=True, text=True)
        wall = time.perf_counter() - t
        per = {}
        for stage in STAGES:
            for f in sorted(Layout(res).benchmark(stage, WILDCARD).parent.glob("*.tsv")):
                sec = read_rule_seconds(f)
                if sec is not None:
                    per.setdefault(f.stem, {})[stage] = round(sec, 2)
    print(json.dumps({"machine": f"{platform.machine()}, {os.cpu_count()} cores", "cores": args.cores,
                      "returncode": p.returncode, "wall_s": round(wall, 1), "stages_s": per}, indent=2))


if __name__ == "__main__":
    main()
