"""stages.segment: person masks, tracks, background plate, atomic output.

The person video is the astronaut portrait (tests/fixtures/images/astronaut.jpg, NASA, public
domain) repeated as a short static clip, extracted by ``stages.frames`` like a real input.
"""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from scenemi.errors import InputError
from helpers import astronaut, make_clip
from stages import segment

N_FRAMES = 8






@pytest.fixture(scope="module")
def segmented(tmp_path_factory):
    root = tmp_path_factory.mktemp("segment")
    vj = make_clip(root, [astronaut()] * N_FRAMES)
    rec = segment.run(vj, root / "segment", {})
    return root, rec


def test_masks_cover_the_person_in_every_frame(segmented):
    root, rec = segmented
    out = root / "segment"
    masks = sorted((out / "person").glob("*.png"))
    assert [p.name for p in masks] == [f"{i:06d}.png" for i in range(N_FRAMES)]
    for p in masks:
        m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        assert m.dtype == np.uint8 and m.shape == (512, 512)
        assert set(np.unique(m)) <= {0, 255}
        # the face and the chest are the person, the top-right corner (flag, background) is not
        assert m[120:150, 200:250].mean() > 250
        assert m[300:360, 180:280].mean() > 250
        assert m[0:40, 470:512].mean() < 5
        frac = (m > 0).mean()
        assert 0.1 < frac < 0.9
    assert rec["n_frames"] == N_FRAMES and len(rec["person_fraction"]) == N_FRAMES
    assert all(0.1 < f < 0.9 for f in rec["person_fraction"])


def test_segment_json_tracks_and_main_person(segmented):
    root, rec = segmented
    on_disk = json.loads((root / "segment" / "segment.json").read_text())
    assert on_disk == json.loads(json.dumps(rec))
    for k in ("n_frames", "person_fraction", "tracks", "main_track", "main_bbox", "method", "threshold",
              "background", "meta", "n_people"):
        assert k in rec
    assert rec["threshold"] == 0.5
    main = rec["tracks"][rec["main_track"]]
    assert main["frames"] == list(range(N_FRAMES))  # one person, followed in every frame
    assert len(main["bbox_per_frame"]) == N_FRAMES and main["mean_area"] > 0.1 * 512 * 512
    assert rec["n_people"] == 1
    for b in rec["main_bbox"]:
        x0, y0, x1, y1 = b
        assert x0 < 222 < x1 and y0 < 134 < y1  # the nose is inside the main box
    assert set(rec["background"]) >= {"method", "coverage"}


def test_background_plate_and_overlay_written(segmented):
    root, rec = segmented
    out = root / "segment"
    bg = cv2.imread(str(out / "background.jpg"))
    assert bg is not None and bg.shape == (512, 512, 3)
    # a static clip: the person is never away, so their pixels are inpainted, coverage < 1
    assert 0.1 < rec["background"]["coverage"] < 0.9
    # ... and the mask of those pixels says where
    unseen = cv2.imread(str(out / rec["background"]["unseen_mask"]), cv2.IMREAD_GRAYSCALE)
    assert unseen is not None and unseen.shape == (512, 512)
    assert (unseen > 127).mean() == pytest.approx(1 - rec["background"]["coverage"], abs=1e-3)
    ov = cv2.imread(str(out / "overlay.jpg"))
    assert ov is not None and ov.shape[0] > 100
    # nothing temporary is left next to the output
    assert sorted(p.name for p in root.iterdir()) == ["frames", "segment", "src"]


def test_temporal_median_of_free_pixels(rng):
    N, H, W = 9, 5, 7
    frames_ = rng.integers(0, 256, (N, H, W, 3)).astype(np.uint8)
    free = rng.random((N, H, W)) < 0.6
    free[:, 0, 0] = False  # never free
    free[:, 1, 1] = False
    free[4, 1, 1] = True   # free once
    plate, covered = segment.temporal_median(frames_, free, rows_per_chunk=2)
    assert not covered[0, 0] and covered[1, 1]
    for y in range(H):
        for x in range(W):
            for c in range(3):
                vals = np.sort(frames_[free[:, y, x], y, x, c])
                if len(vals):
                    assert plate[y, x, c] == vals[(len(vals) - 1) // 2]
    assert (plate[1, 1] == frames_[4, 1, 1]).all()


def test_a_person_the_masks_miss_stays_out_of_the_plate():
    """The masks miss a person standing still in the first plate frames (an unclothed body in a
    rendered clip). Those frames would put it into the median wherever it stood; they are not
    free near its boxes in the nearest frames that see it, and the plate shows the wall."""
    H, W, n = 40, 60, 10
    wall, skin = np.array([200, 200, 200], np.uint8), np.array([150, 180, 230], np.uint8)
    frames_ = np.tile(wall, (n, H, W, 1))
    frames_[:, 10:30, 20:30] = skin                  # the person, never moving
    free = np.ones((n, H, W), bool)
    main_bbox = [None] * 6 + [[20, 10, 30, 30]] * 4    # masked from frame 6 on
    free[6:, 10:30, 20:30] = False
    before, _ = segment.temporal_median(frames_, free.copy())
    assert (before[20, 25] == skin).all()            # the missed frames win the median
    changed = segment.hide_missed_person(free, np.arange(n), main_bbox, W, H)
    assert changed == [0, 1, 2, 3, 4, 5]
    assert not free[:6, 10:30, 20:30].any() and not free[:6, 5:35, 15:35].any()   # the box, grown by half
    assert free[:6, :, :12].all() and free[:6, :, 38:].all()   # far from it: untouched
    plate, covered = segment.temporal_median(frames_, free)
    assert not covered[20, 25]                       # never seen free: inpainted by the stage
    assert segment.hide_missed_person(free, np.arange(n), [None] * n, W, H) == []   # nobody tracked


def _labels(h, w, boxes):
    lab = np.zeros((h, w), np.int32)
    comps = []
    for k, (x0, y0, x1, y1) in enumerate(boxes, start=1):
        lab[y0:y1, x0:x1] = k
        comps.append((k, (x1 - x0) * (y1 - y0), [x0, y0, x1, y1]))
    return lab, comps


def test_tracks_linked_by_iou_and_main_is_largest_and_longest():
    tracker = segment._Tracker()
    n = 20
    for f in range(n):
        boxes = [(10 + f, 10, 40 + f, 60)]  # a large person walking right, every frame
        if f < 12:
            boxes.append((100 - f, 20, 115 - f, 45))  # a smaller one walking left, 12 frames
        if f == 5:
            boxes.append((150, 70, 153, 73))  # a speck
        lab, comps = _labels(80, 160, boxes)
        tracker.update(f, lab, comps)
    tracks, main, n_people = segment.summarize_tracks(tracker.tracks, n)
    assert len(tracks) == 3
    assert main == 0 and tracks[0]["frames"] == list(range(n))
    assert tracks[1]["frames"] == list(range(12))
    assert n_people == 2  # the speck is no person


def test_missing_frame_fails_and_leaves_nothing(tmp_path, fixtures):
    vj = make_clip(tmp_path, [astronaut()] * 3)
    (tmp_path / "frames" / "000001.jpg").unlink()
    with pytest.raises(InputError, match="000001.jpg"):
        segment.run(vj, tmp_path / "segment", {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "src"]
