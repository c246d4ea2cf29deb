"""The detect stage's structure test (:mod:`stages.detect.structure`) on rendered furniture.

    python benchmarks/structure.py [--clips scene_room scene_side] [--slide-m 1.2] [--frames 61]
                                   [--patches 6] [--json OUT]

Each scene clip's furniture (``scripts/make_sample_video.py``'s ``SCENE_CLIPS``) is rendered,
without a person, from a camera that slides sideways by ``--slide-m`` over ``--frames`` frames.
Its first view is the clip's own camera. Each item's true mask (the pixels that change when the
item is left out) goes through the plane + parallax test, and so do ``--patches`` floor
quadrilaterals between the items, 0.5-1.5 m a side, that stand at least 10 cm tall when lifted
upright (smaller ones are left out as flat before this test). An item should come out "standing", a patch
"floor". Prints a Markdown table and writes JSON (``--json``).

The same masks also go through the floor-lines test of the first view alone
(:func:`stages.detect.regions.floor_lines_test`, the test of any camera, static ones included),
against the true floor mask of that view (the floor's pixels that no item covers): an item must
not come out "floor" ("standing" or "undecided" are both right for it), a patch should.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "scripts")]

from scenemi.data import render  # noqa: E402
from scenemi.data.rooms import FurnitureLibrary  # noqa: E402
from stages.detect import regions as R  # noqa: E402
from stages.detect import structure as S  # noqa: E402
from stages.geometry import project_points  # noqa: E402

W, H = 640, 360


def sliding_cameras(eye, target, slide_m: float, n: int) -> np.ndarray:
    """(n, 4, 4) cam2world: the clip's camera moved sideways (perpendicular to its view, level)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    side = np.cross(target - eye, [0.0, 0.0, 1.0])
    side[2] = 0.0
    side /= np.linalg.norm(side)
    offs = np.linspace(-0.5, 0.5, n) * slide_m
    return np.stack([render.look_at(eye + side * o, target + side * o) for o in offs])


def floor_patches(items, K, cam, n: int, rng) -> list[np.ndarray]:
    """Masks of ``n`` floor quadrilaterals (0.5-1.5 m a side), in view, 0.3 m clear of every
    item, that stand at least ``FLAT_HEIGHT_M`` tall when lifted upright: the patches that the
    region test alone would keep as objects."""
    from stages.detect.stage import FLAT_HEIGHT_M, region_top_height

    fdepth, rays = R.floor_depth(K, cam, W, H), R.pixel_rays(K, W, H)
    out, tries = [], 0
    while len(out) < n and tries < 2000:
        tries += 1
        c = np.array([rng.uniform(-2.5, 2.5), rng.uniform(-1.5, 1.5)])
        yaw = rng.uniform(0, np.pi)
        R2 = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        a, b = rng.uniform(0.25, 0.75, 2)
        q = c + np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) @ R2.T
        pts = np.concatenate([q, np.zeros((4, 1))], 1)
        if render.furniture_sdf(items, np.concatenate([pts, [[*c, 0.0]]])).min() < 0.3:
            continue
        uv, z = project_points(pts, K, cam)
        if (z <= 0).any() or (uv[:, 0] < 0).any() or (uv[:, 0] > W - 1).any() or (uv[:, 1] < 0).any() \
                or (uv[:, 1] > H - 1).any():
            continue
        m = np.zeros((H, W), np.uint8)
        cv2.fillPoly(m, [np.round(uv).astype(np.int32)], 1)
        if m.sum() >= S.MIN_PIXELS and region_top_height(m.astype(bool), fdepth, rays, cam) >= FLAT_HEIGHT_M:
            out.append(m.astype(bool))
    return out


def run_clip(name: str, slide_m: float, n_frames: int, n_patches: int, library) -> list[dict]:
    import make_sample_video as mk

    spec = mk.SCENE_CLIPS[name]
    items = mk.scene_furniture(name, library)
    K = render.intrinsics(W, H, mk.HFOV_DEG)
    cams = sliding_cameras(spec["eye"], spec["target"], slide_m, n_frames)
    room = render.Room(wall_y=spec["wall_y"], texture=spec["texture"], seed=mk.SCENE_SEED)
    cache: dict[int, np.ndarray] = {}

    def frame(t: int) -> np.ndarray:
        if t not in cache:
            cache[t] = render.render_clip(None, cams[t], K, W, H, room=room, ss=1, furniture=items)[0] \
                .astype(np.float32).mean(-1)
        return cache[t]

    fdepth, rays = R.floor_depth(K, cams[0], W, H), R.pixel_rays(K, W, H)
    first = render.render_clip(None, cams[0], K, W, H, room=room, ss=1, furniture=items)[0]
    empty_rgb = render.render_clip(None, cams[0], K, W, H, room=room, ss=1)[0]
    # the true floor of the first view: pixels whose ray meets the floor short of the back wall,
    # and that no item covers
    ground = cams[0][:3, 3] + rays @ cams[0][:3, :3].T * fdepth[..., None]
    free = np.abs(first.astype(np.float32) - empty_rgb.astype(np.float32)).max(-1) <= 1.0
    floor = np.isfinite(fdepth) & (ground[..., 1] < spec["wall_y"]) & free
    rows = []
    for it in items:
        others = [o for o in items if o is not it]
        without = render.render_clip(None, cams[0], K, W, H, room=room, ss=1, furniture=others)[0]
        mask = np.abs(frame(0) - without.astype(np.float32).mean(-1)) > 1.0
        r = S.floor_parallax(mask, fdepth, rays, K, cams, frame)
        lines = R.floor_lines_test(first, floor & ~mask, [mask])[0]
        rows.append({"clip": name, "what": it.name, "truth": "standing", **r, "floor_lines": lines})
    empty = render.render_clip(None, cams[0], K, W, H, room=room, ss=1)[0].astype(np.float32).mean(-1)
    seen_floor = np.abs(frame(0) - empty) <= 1.0          # a region holds no furniture pixel
    for k, m in enumerate(floor_patches(items, K, cams[0], n_patches, np.random.default_rng(0))):
        r = S.floor_parallax(m & seen_floor, fdepth, rays, K, cams, frame)
        lines = R.floor_lines_test(first, floor & ~m, [m & seen_floor])[0]
        rows.append({"clip": name, "what": f"floor patch {k}", "truth": "floor", **r, "floor_lines": lines})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", nargs="+", default=["scene_room", "scene_side"])
    ap.add_argument("--slide-m", type=float, default=1.2)
    ap.add_argument("--frames", type=int, default=61)
    ap.add_argument("--patches", type=int, default=6)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    lib = FurnitureLibrary.open()
    t0 = time.perf_counter()
    rows = [r for c in args.clips for r in run_clip(c, args.slide_m, args.frames, args.patches, lib)]
    print("| clip | what | truth | verdict | frame | parallax (px) | NCC floor | NCC upright "
          "| floor lines: verdict | continued / inner (px) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fl = r["floor_lines"]
        print(f"| {r['clip']} | {r['what']} | {r['truth']} | {r['verdict']} | {r['frame']} | {r['parallax_px']} | "
              f"{r['ncc_floor']} | {r['ncc_upright']} | {fl['verdict']} | {fl['continued_px']:.0f} / {fl['inner_px']:.0f} |")
    right = sum(r["verdict"] == r["truth"] for r in rows)
    items = [r for r in rows if r["truth"] == "standing"]
    lines_wrong = sum(r["floor_lines"]["verdict"] == "floor" for r in items)
    lines_floor = sum(r["floor_lines"]["verdict"] == "floor" for r in rows if r["truth"] == "floor")
    print(f"\n{right} of {len(rows)} right ({time.perf_counter() - t0:.0f} s); floor lines: {lines_wrong} of "
          f"{len(items)} items taken for floor, {lines_floor} of {len(rows) - len(items)} patches found floor")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "right": right, "n": len(rows), "floor_lines_items_wrong": lines_wrong,
                                               "slide_m": args.slide_m, "frames": args.frames}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
