"""Place the synthetic rooms of a corpus's training windows once, in parallel, for training.

    python scripts/build_rooms.py CORPUS_DIR FURNITURE OUT.jsonl [--fraction 0.3]
        [--shortcut-fraction 0.5] [--key-every 60] [--split train] [--workers N]

A ``--fraction`` of the windows (chosen by their seed, as ``train_corpus.py --room-fraction``)
get a room; of those, ``--shortcut-fraction`` are tried as "shortcut" rooms (an object across
the straight in-between of keys ``--key-every`` frames apart; an "around" room where the window
has none). Rerunning keeps the rooms already in OUT. Train with
``scripts/train_corpus.py CORPUS --rooms OUT.jsonl --furniture FURNITURE``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from scenemi.data.corpus import CorpusWindows
from scenemi.data.rooms import FurnitureLibrary, build_room_specs
from scenemi.data.rooms.precomputed import wants_room
from scenemi.errors import InputError


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus")
    ap.add_argument("furniture", help="the furniture catalogue folder or its cache (.npz)")
    ap.add_argument("out", help="the room-spec file to write (JSON lines)")
    ap.add_argument("--fraction", type=float, default=0.3)
    ap.add_argument("--shortcut-fraction", type=float, default=0.5)
    ap.add_argument("--key-every", type=int, default=60)
    ap.add_argument("--split", default="train")
    ap.add_argument("--workers", type=int)
    args = ap.parse_args(argv)
    t0 = time.time()
    try:
        lib = FurnitureLibrary.open(args.furniture)
        ds = CorpusWindows(args.corpus, args.split)
        windows = (ds.window_motion(i) for i in range(len(ds)) if wants_room(ds.window_info(i)["seed"], args.fraction))
        counts = build_room_specs(windows, lib, args.out, fraction=args.fraction,
                                  shortcut_fraction=args.shortcut_fraction, key_every=args.key_every,
                                  workers=args.workers)
    except InputError as e:
        print(f"build_rooms: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({**counts, "windows": len(ds), "seconds": round(time.time() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
