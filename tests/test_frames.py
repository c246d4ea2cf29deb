"""stages.frames: frame-rate rule, image folders, errors, atomic output, video.json."""
from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest

from pipeline.formats import VIDEO_JSON_KEYS
from pipeline.logging import progress
from scenemi.errors import InputError
from stages import frames

W, H = 64, 48


def gray(i: int) -> int:
    """The grey level that marks source frame i (distinct for i < 128)."""
    return (i * 2) % 256


def make_video(path, fps, n, size=(W, H), fourcc="MJPG"):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert w.isOpened()
    for i in range(n):
        w.write(np.full((size[1], size[0], 3), gray(i), np.uint8))
    w.release()
    return path


def frame_gray(out, k):
    img = cv2.imread(str(out / f"{k:06d}.jpg"), cv2.IMREAD_GRAYSCALE)
    return float(img.mean())


def written(out):
    return sorted(p.name for p in out.glob("*.jpg") if p.name != "preview.jpg")


@pytest.mark.parametrize("fps, n, fourcc", [(60, 120, "MJPG"), (59.94, 120, "mp4v"), (120, 240, "MJPG")])
def test_faster_source_is_brought_down_to_30(tmp_path, fps, n, fourcc):
    src = make_video(tmp_path / f"v.{'avi' if fourcc == 'MJPG' else 'mp4'}", fps, n, fourcc=fourcc)
    out = tmp_path / "frames"
    rec = frames.run(src, out, {})
    assert rec["fps"] == 30 and rec["source_fps"] == pytest.approx(fps)
    assert rec["n_frames"] == 60 and len(written(out)) == 60
    assert rec["meta"]["rate_rule"] == "downsample"
    step = round(fps / 30)
    assert rec["source_frame_indices"] == list(range(0, n, step))
    np.testing.assert_allclose(np.diff(rec["frame_times"]), 1 / 30, atol=2e-3)
    assert len(set(rec["source_frame_indices"])) == rec["n_frames"]  # never duplicated
    # the written frames are the picked source frames themselves (not blends)
    if fps == 60:
        for k in (0, 1, 17, 59):
            assert frame_gray(out, k) == pytest.approx(gray(2 * k), abs=2)


@pytest.mark.parametrize("fps", [30, 29.97])
def test_source_at_target_rate_keeps_every_frame(tmp_path, fps):
    src = make_video(tmp_path / "v.avi", fps, 45)
    rec = frames.run(src, tmp_path / "frames", {"fps": 30})
    assert rec["n_frames"] == 45 and rec["source_frame_indices"] == list(range(45))
    assert rec["fps"] == 30 and rec["source_fps"] == pytest.approx(fps)
    assert rec["meta"]["rate_rule"] == "keep"
    np.testing.assert_allclose(rec["frame_times"], np.arange(45) / fps, atol=1e-3)  # true source times


def test_slower_source_keeps_its_frames_and_times(tmp_path):
    src = make_video(tmp_path / "v.avi", 10, 20)
    out = tmp_path / "frames"
    rec = frames.run(src, out, {})
    assert rec["fps"] == pytest.approx(10) and rec["meta"]["rate_rule"] == "slower"
    assert rec["n_frames"] == 20 and len(written(out)) == 20  # not 60: never duplicated
    assert rec["source_frame_indices"] == list(range(20))
    np.testing.assert_allclose(rec["frame_times"], np.arange(20) / 10, atol=1e-3)
    levels = [frame_gray(out, k) for k in range(20)]
    np.testing.assert_allclose(levels, [gray(i) for i in range(20)], atol=2)


def test_select_indices_rules():
    t45 = [i / 45 for i in range(90)]
    sel = frames.select_indices(t45, 45, 30)
    assert sel[:6] == [0, 1, 3, 4, 6, 7]  # nearest; a tie goes to the earlier frame
    # a variable-rate source with a gap: no frame is picked twice, the gap stays a gap
    t = [i / 60 for i in range(30)] + [1.0 + i / 60 for i in range(30)]
    sel = frames.select_indices(t, 60, 30)
    assert len(sel) == len(set(sel)) and sel == sorted(sel)
    assert frames.select_indices([i / 10 for i in range(5)], 10, 30) == list(range(5))
    assert frames.rate_rule(29.97, 30) == ("keep", 30.0)
    assert frames.rate_rule(59.94, 30) == ("downsample", 30.0)
    assert frames.rate_rule(10, 30) == ("slower", 10.0)


def write_images(folder, names, size=(W, H)):
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        sz = size(i) if callable(size) else size
        cv2.imwrite(str(folder / name), np.full((sz[1], sz[0], 3), gray(i), np.uint8))


def prox_name(i: int) -> str:
    t = 0.029 + i / 30  # names carry milliseconds: spacings of 33 and 34 ms
    h, rem = divmod(t, 3600)
    m, s = divmod(rem, 60)
    return f"s001_frame_{i + 1:05d}__{int(h):02d}.{int(m):02d}.{int(s):02d}.{round((s % 1) * 1000):03d}.jpg"


def test_prox_image_folder_times_from_names(tmp_path):
    rec_dir = tmp_path / "N3OpenArea_00157_01"
    names = [prox_name(i) for i in range(40)]
    write_images(rec_dir / "Color", names)
    rec = frames.run(rec_dir, tmp_path / "frames", {})  # a recording folder resolves to its Color/
    assert rec["kind"] == "images" and rec["source"].endswith("Color")
    assert rec["n_frames"] == 40 and rec["meta"]["rate_rule"] == "keep" and rec["fps"] == 30
    assert rec["meta"]["time_source"] == "names"
    assert rec["frame_times"][0] == pytest.approx(0.029)
    assert rec["frame_times"][1] == pytest.approx(0.062)
    assert rec["source_fps"] == pytest.approx(30, rel=5e-3)


def test_plain_image_folder_natural_order_and_image_fps(tmp_path):
    folder = tmp_path / "imgs"
    names = [f"img{i}.png" for i in (1, 2, 10, 11, 3)]
    write_images(folder, names)
    rec = frames.run(folder, tmp_path / "frames", {"image_fps": 10})
    assert rec["fps"] == pytest.approx(10) and rec["n_frames"] == 5
    np.testing.assert_allclose(rec["frame_times"], [0, 0.1, 0.2, 0.3, 0.4])
    # natural order img1, img2, img3, img10, img11: grey levels of names index 0,1,4,2,3
    levels = [frame_gray(tmp_path / "frames", k) for k in range(5)]
    np.testing.assert_allclose(levels, [gray(0), gray(1), gray(4), gray(2), gray(3)], atol=2)


def test_mixed_image_sizes_name_the_file(tmp_path):
    folder = tmp_path / "imgs"
    write_images(folder, [f"{i:03d}.png" for i in range(4)], size=lambda i: (W, H) if i != 2 else (32, 32))
    out = tmp_path / "frames"
    with pytest.raises(InputError) as e:
        frames.run(folder, out, {})
    msg = str(e.value)
    assert "002.png" in msg and "32x32" in msg and f"{W}x{H}" in msg and "000.png" in msg
    assert not out.exists() and list(tmp_path.iterdir()) == [folder]


@pytest.mark.parametrize("content", [b"", b"this is not a video" * 100, b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 500])
def test_garbage_file_is_an_input_error(tmp_path, content):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(content)
    out = tmp_path / "frames"
    with pytest.raises(InputError, match="bad.mp4: "):
        frames.run(bad, out, {})
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.mp4"]


def test_zero_frame_video_and_missing_file(tmp_path):
    empty = make_video(tmp_path / "empty.avi", 30, 0)
    with pytest.raises(InputError, match="empty.avi: "):
        frames.run(empty, tmp_path / "frames", {})
    with pytest.raises(InputError, match="nope.mp4: no such file"):
        frames.run(tmp_path / "nope.mp4", tmp_path / "frames", {})
    with pytest.raises(InputError, match="holds no images"):
        (tmp_path / "emptydir").mkdir()
        frames.run(tmp_path / "emptydir", tmp_path / "frames", {})
    assert not (tmp_path / "frames").exists()


def test_interrupted_run_leaves_nothing(tmp_path, monkeypatch):
    src = make_video(tmp_path / "v.avi", 30, 30)
    out = tmp_path / "frames"
    real = cv2.imwrite
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt("simulated interruption")
        return real(*a, **k)

    monkeypatch.setattr(cv2, "imwrite", flaky)
    with pytest.raises(KeyboardInterrupt):
        frames.run(src, out, {})
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.avi"]  # no temporary folder left either

    # an old complete result survives a failed rerun, and a good rerun replaces it entirely
    monkeypatch.setattr(cv2, "imwrite", real)
    frames.run(src, out, {})
    assert len(written(out)) == 30
    calls["n"] = 0
    monkeypatch.setattr(cv2, "imwrite", flaky)
    with pytest.raises(KeyboardInterrupt):
        frames.run(src, out, {"max_frames": 10})
    assert json.loads((out / "video.json").read_text())["n_frames"] == 30
    monkeypatch.setattr(cv2, "imwrite", real)
    frames.run(src, out, {"max_frames": 10})
    assert len(written(out)) == 10  # no stale frames from the old run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "v.avi"]


def test_video_json_record_and_preview(tmp_path):
    src = make_video(tmp_path / "v.mp4", 60, 40, size=(160, 120), fourcc="mp4v")
    out = tmp_path / "frames"
    rec = frames.run(src, out, {"max_frames": 12, "resize_max": 80, "jpeg_quality": 80})
    on_disk = json.loads((out / "video.json").read_text())
    assert on_disk == rec
    assert set(rec) == set(VIDEO_JSON_KEYS)
    assert rec["kind"] == "video" and rec["source"] == str(src)
    assert (rec["width"], rec["height"]) == (80, 60) and (rec["source_width"], rec["source_height"]) == (160, 120)
    assert rec["n_frames"] == 12 == len(rec["frame_times"]) == len(rec["source_frame_indices"]) == len(written(out))
    assert written(out)[0] == "000000.jpg" and written(out)[-1] == "000011.jpg"
    assert cv2.imread(str(out / "000003.jpg")).shape == (60, 80, 3)
    assert set(rec["meta"]) >= {"producer", "version", "rate_rule", "target_fps", "time_source"}
    assert rec["meta"]["producer"] == "stages.frames"
    sheet = cv2.imread(str(out / "preview.jpg"))
    cols, rows = frames.PREVIEW_GRID
    assert sheet.shape[1] == cols * frames.PREVIEW_TILE_WIDTH and sheet.shape[0] == rows * frames.PREVIEW_TILE_WIDTH * 60 // 80


def test_progress_goes_to_the_log_when_not_a_tty(caplog, monkeypatch):
    import pipeline.logging as plog

    monkeypatch.setattr(plog, "_isatty", lambda stream: False)
    logger = logging.getLogger("test.progress")
    logger.propagate = True
    with caplog.at_level(logging.INFO, logger="test.progress"):
        for _ in progress(range(5), desc="work", logger=logger, log_interval=0):
            pass
    text = caplog.text
    assert "work" in text and "5/5" in text and "\r" not in text
