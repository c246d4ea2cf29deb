#!/usr/bin/env bash
# Train SceneMI for a fixed number of minutes on a GPU and leave the weights in OUT.
#
#   scripts/train_gpu.sh CORPUS FURNITURE OUT MINUTES [CONFIG] [BATCH]
#
# CORPUS: a corpus of scripts/build_corpus.py (or a mocap root, then the corpus is built in
# OUT/corpus first); FURNITURE: the furniture catalogue folder or its cache (.npz), or - for no
# rooms; CONFIG: the
# network (default cpu; "paper" is the official size, 319 M parameters, for long GPU runs);
# BATCH: default 128 on a GPU. OUT gets model.safetensors (EMA weights), checkpoint.pt (resumable:
# run again with the same OUT to continue the chunk), log.jsonl and train.log. A run of
# OUT/checkpoint.pt continues where it stopped, with its own settings. DEVICE=cpu runs it here.
# ROOMS=rooms.jsonl (scripts/build_rooms.py) reads rooms placed beforehand, shortcut rooms drawn
# SHORTCUT_BOOST times as often (default 5); LAMBDA_PEN sets the scene-penetration loss (default 0);
# SHORT_CLIPS=30 trains on clips shorter than a window too (held at their last pose);
# GRID_CENTRE=keys centres the network's occupancy grid on the window's keys (a fresh run; a resumed
# one keeps its checkpoint's). SELECT_ON=cmu (or cmu,bandai_feminine) keeps in OUT/best.safetensors the weights best on that
# held-out evaluation set, scored every SELECT_EVERY steps (default 1000): longer training on one
# studio costs the others, so ship best.safetensors after checking it on the sets not selected on
# (scripts/ship_checkpoint.py OUT --weights best).
set -euo pipefail
CORPUS=$1; FURNITURE=$2; OUT=$3; MINUTES=$4; CONFIG=${5:-cpu}; BATCH=${6:-128}
HERE=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$HERE/.venv/bin/python}
mkdir -p "$OUT"
if [ ! -f "$CORPUS/corpus.json" ]; then
  "$PY" "$HERE/scripts/build_corpus.py" "$CORPUS" "$OUT/corpus" > "$OUT/build_corpus.log" 2>&1
  CORPUS=$OUT/corpus
fi
ARGS=(--out "$OUT" --max-minutes "$MINUTES" --device "${DEVICE:-cuda}")
if [ "$FURNITURE" != "-" ]; then
  ARGS+=(--furniture "$FURNITURE" --room-fraction 0.3)
  if [ -n "${ROOMS:-}" ]; then ARGS+=(--rooms "$ROOMS" --shortcut-boost "${SHORTCUT_BOOST:-5}"); fi
fi
if [ -f "$OUT/checkpoint.pt" ]; then
  ARGS+=(--resume "$OUT/checkpoint.pt")
else
  ARGS+=(--config "$CONFIG" --steps 200000 --batch-size "$BATCH" --lr 3e-4 --warmup-steps 500
         --aug-bones 0.1 0.05 --aug-speed 0.8 1.25 --lambda-pen "${LAMBDA_PEN:-0}")
  if [ -n "${GRID_CENTRE:-}" ]; then ARGS+=(--grid-centre "$GRID_CENTRE"); fi
fi
# the dataset's own options, on a fresh run and a resumed one alike (a resumed run must see the same windows)
if [ -n "${SHORT_CLIPS:-}" ]; then ARGS+=(--short-clips "$SHORT_CLIPS"); fi
if [ -n "${SELECT_ON:-}" ]; then ARGS+=(--select-on "$SELECT_ON" --select-every "${SELECT_EVERY:-1000}"); fi
"$PY" "$HERE/scripts/train_corpus.py" "$CORPUS" "${ARGS[@]}" > "$OUT/train.log" 2>&1
ls -la "$OUT"
