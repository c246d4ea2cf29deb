"""Rooms built once, before training, and read back as a ``scene_fn``.

Placing furniture costs 0.4-3 s a window on this CPU (the swept body and the gap checks), which a
training run would pay again for every window of its first epoch: 2,500 rooms for 30% of the 4x
corpus. :func:`build_room_specs` places them once, in parallel worker processes, and writes one
JSON line per window (``{"seed", "kind", "spec"}``); :class:`PrecomputedRooms` rebuilds a window's
geometry from its line in milliseconds.

Which windows get a room, and of which kind, is a function of the window's seed
(:func:`scenemi.data.corpus.window_seed`) alone: ``seed < fraction * 2**32`` gets one, and of those
a further ``shortcut_fraction`` (an independent hash of the seed) is tried as a ``"shortcut"`` room
first, falling back to ``"around"`` where the window has no shortcut (:class:`NoShortcut`).
"""
from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Iterable

from scenemi.errors import InputError

from .catalogue import FurnitureLibrary
from .placement import NoShortcut, synthesize_room
from .spec import RoomSpec

_FORMAT = "scenemi-room-specs"


def wants_room(seed: int, fraction: float) -> bool:
    """Whether the window of ``seed`` gets a room (the rule of ``train_corpus.py --room-fraction``)."""
    return int(seed) < int(fraction * 2**32)


def wants_shortcut(seed: int, shortcut_fraction: float) -> bool:
    """Whether a room window is tried as a shortcut room: a second, independent hash of the seed."""
    return (int(seed) * 2654435761 + 12345) % 2**32 < int(shortcut_fraction * 2**32)


_WORKER: dict = {}


def _init(library: FurnitureLibrary) -> None:
    _WORKER["library"] = library


def _place(job: tuple) -> dict:
    seed, window, shortcut, key_every = job
    lib = _WORKER["library"]
    if shortcut:
        try:
            spec = synthesize_room(window, lib, seed, kind="shortcut", key_every=key_every)
            return {"seed": seed, "kind": "shortcut", "spec": spec.to_dict()}
        except NoShortcut:
            pass
    spec = synthesize_room(window, lib, seed)
    return {"seed": seed, "kind": "around", "spec": spec.to_dict()}


def build_room_specs(windows: Iterable[tuple[int, object]], library: FurnitureLibrary, out_path, *, fraction: float = 0.3,
                     shortcut_fraction: float = 0.5, key_every: int = 60, workers: int | None = None,
                     progress: bool = True) -> dict:
    """Place the rooms of ``windows`` (``(seed, motion window)`` pairs) and write them to
    ``out_path`` (JSON lines, after a header line); returns counts. Windows already in an
    existing file are kept (so a build can be resumed or extended)."""
    from tqdm.auto import tqdm

    out = Path(out_path)
    done = {}
    if out.is_file():
        done = {r["seed"]: r for r in _read_lines(out)}
    jobs = [(int(s), w, wants_shortcut(s, shortcut_fraction), key_every)
            for s, w in windows if wants_room(s, fraction) and int(s) not in done]
    workers = workers or max(1, (os.cpu_count() or 1))
    rows = list(done.values())
    tmp = out.with_name(out.name + ".partial")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(tmp, "w") as f:
        f.write(json.dumps({"format": _FORMAT, "fraction": fraction, "shortcut_fraction": shortcut_fraction,
                            "key_every": key_every}) + "\n")
        for r in rows:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
        with ProcessPoolExecutor(workers, initializer=_init, initargs=(library,)) as ex:
            for r in tqdm(ex.map(_place, jobs, chunksize=4), total=len(jobs), desc="rooms", disable=not progress):
                rows.append(r)
                f.write(json.dumps(r, separators=(",", ":")) + "\n")
                f.flush()
    os.replace(tmp, out)
    kinds = [r["kind"] for r in rows]
    return {"rooms": len(rows), "shortcut": kinds.count("shortcut"), "around": kinds.count("around"),
            "placed_now": len(jobs)}


def _read_lines(path: Path) -> list[dict]:
    with open(path) as f:
        head = f.readline()
        try:
            ok = json.loads(head).get("format") == _FORMAT
        except (json.JSONDecodeError, AttributeError):
            ok = False
        if not ok:
            raise InputError(path, f"not a room-spec file (its first line is not a {_FORMAT} header)")
        return [json.loads(line) for line in f if line.strip()]


class PrecomputedRooms:
    """``scene_fn(window, seed)`` from a :func:`build_room_specs` file: the window's room, or None
    for a window that has none (picklable, like :class:`~scenemi.data.rooms.RoomSceneFn`)."""

    def __init__(self, path, library: FurnitureLibrary):
        self.path = Path(path)
        self.specs = {int(r["seed"]): r["spec"] for r in _read_lines(self.path)}
        self.library = library

    def __len__(self) -> int:
        return len(self.specs)

    def spec(self, seed: int) -> RoomSpec | None:
        d = self.specs.get(int(seed))
        return None if d is None else RoomSpec.from_json(d)

    def kind(self, seed: int) -> str | None:
        """The kind of the room of the window with this seed (``"around"``, ``"shortcut"``), None
        where it has none."""
        d = self.specs.get(int(seed))
        return None if d is None else str(d.get("kind", "around"))

    def __call__(self, window, seed):
        spec = self.spec(seed)
        return None if spec is None else spec.scene(self.library)
