"""Synthetic rooms around a motion: furniture placed near the body's path, never through it.

SceneMI is trained on TRUMANS, where every motion comes with the furniture it was captured in.
Our mocap (Bandai, CMU, HDM05) has no scene, so this package makes one per training window, the
way TRUMANS pairs motion and furniture: objects beside the path, at its ends and beside turns,
within reach of the body (10 to 60 cm from it) but never intersecting it, and a seat under the
buttocks where the motion sits (``kind="around"``); or, so that a model must use the scene, with
an object across the straight in-between of the key poses where the true motion goes round it
(``kind="shortcut"``).

One module per job, each importing only those above it in this list:

- :mod:`~scenemi.data.rooms.solids`: open catalogue surfaces rebuilt as closed solids (voxels,
  filling, surface nets, decimation) and the ray-casting helpers.
- :mod:`~scenemi.data.rooms.catalogue`: :class:`FurnitureItem`, :class:`FurnitureLibrary`
  (``INDEX.tsv`` + OBJ files in, the object frame, kinds and seats, the ``.npz`` cache).
- :mod:`~scenemi.data.rooms.motion`: the posed body, :func:`analyse_motion` (path, turns,
  activity and support), the swept volume, :func:`synthetic_sit_motion`.
- :mod:`~scenemi.data.rooms.spec`: :class:`RoomSpec`, the stored form, and the floor, walls and
  furniture geometry rebuilt from it.
- :mod:`~scenemi.data.rooms.placement`: :func:`synthesize_room` ("around" and "shortcut" rooms,
  the seat), :class:`RoomSceneFn` / :func:`room_scene_fn` for the corpus.
- :mod:`~scenemi.data.rooms.render`: :func:`render_room`, a PNG of a room and its motion.
- :mod:`~scenemi.data.rooms.precomputed`: :func:`build_room_specs` places a corpus's rooms once,
  in parallel, and :class:`PrecomputedRooms` reads them back as a ``scene_fn``.

``CONSTANTS`` is every tunable of the package in one read-only view; each module owns its part
(``placement.PLACEMENT``, ``motion.ACTIVITY``, ``catalogue.SAMPLE_STEP_M``).
"""
from __future__ import annotations

from types import MappingProxyType

from .catalogue import KINDS, OBJ_TO_OBJECT, SAMPLE_STEP_M, SEAT_KINDS, SHIPPED_CATALOGUE, FurnitureItem, FurnitureLibrary
from .motion import ACTIVITY, analyse_motion, synthetic_sit_motion
from .placement import PLACEMENT, ROOM_KINDS, NoShortcut, RoomSceneFn, room_scene_fn, synthesize_room
from .precomputed import PrecomputedRooms, build_room_specs
from .render import render_room
from .spec import RoomSpec

CONSTANTS = MappingProxyType({**PLACEMENT, **ACTIVITY, "sample_step_m": SAMPLE_STEP_M})

__all__ = [
    "SHIPPED_CATALOGUE",
    "FurnitureItem", "FurnitureLibrary", "RoomSpec", "synthesize_room", "room_scene_fn", "RoomSceneFn",
    "render_room", "analyse_motion", "synthetic_sit_motion", "OBJ_TO_OBJECT", "KINDS", "SEAT_KINDS", "CONSTANTS",
    "NoShortcut", "ROOM_KINDS", "PrecomputedRooms", "build_room_specs",
]
