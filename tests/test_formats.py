"""pipeline.formats: the one reader of frames/video.json."""
import json

import pytest

from pipeline.formats import read_video_json
from scenemi.errors import InputError


def write(tmp_path, **rec):
    p = tmp_path / "video.json"
    p.write_text(json.dumps(rec))
    return p


def test_defaults_for_a_minimal_record(tmp_path):
    rec = read_video_json(write(tmp_path, fps=30.0, n_frames=3, width=64, height=48))
    assert rec["frame_times"] == [0.0, 1 / 30, 2 / 30]
    assert (rec["source_width"], rec["source_height"]) == (64, 48)
    rec = read_video_json(write(tmp_path, fps=25, n_frames=2, width=64, height=48, source_width=1280,
                                source_height=960, frame_times=[0.0, 0.04]))
    assert (rec["source_width"], rec["source_height"]) == (1280, 960) and rec["frame_times"] == [0.0, 0.04]


@pytest.mark.parametrize("rec, match", [
    (dict(fps=30.0, width=64, height=48), "'n_frames' missing"),
    (dict(fps=30.0, n_frames=0, width=64, height=48), "'n_frames' missing or not a positive integer"),
    (dict(fps=30.0, n_frames=True, width=64, height=48), "'n_frames'"),
    (dict(fps=30.0, n_frames=2, width=64.5, height=48), "'width'"),
    (dict(fps=0, n_frames=2, width=64, height=48), "'fps' missing or not a positive number"),
    (dict(n_frames=2, width=64, height=48), "'fps'"),
    (dict(fps=30.0, n_frames=2, width=64, height=48, frame_times=[0.0]), "one time per frame"),
    (dict(fps=30.0, n_frames=2, width=64, height=48, source_width=-3), "'source_width'"),
])
def test_bad_records_name_the_file_and_the_key(tmp_path, rec, match):
    p = write(tmp_path, **rec)
    with pytest.raises(InputError, match=match) as e:
        read_video_json(p)
    assert str(p) in str(e.value)


def test_missing_and_unreadable(tmp_path):
    with pytest.raises(InputError, match="run the frames stage first"):
        read_video_json(tmp_path / "video.json")
    (tmp_path / "video.json").write_text("{not json")
    with pytest.raises(InputError, match="not a readable video.json"):
        read_video_json(tmp_path / "video.json")
    (tmp_path / "video.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="JSON object"):
        read_video_json(tmp_path / "video.json")
