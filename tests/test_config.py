"""pipeline.config: one schema, defaults, clear errors naming the key."""
from __future__ import annotations

import dataclasses

import pytest
import yaml

from pipeline.config import SCHEMA_PATH, Config, ConfigError, default_config, describe, load_config, schema


def test_defaults_applied():
    cfg = load_config({"videos": "vids"})
    assert cfg == {"videos": "vids", "results": "results", "fps": 30, "max_frames": None,
                   "image_fps": 30, "jpeg_quality": 95, "resize_max": None, "intrinsics": None,
                   "calibration_file": None, "fov_prior_deg": 60.0, "static_camera": "auto",
                   "pose_model_complexity": 1, "min_pose_confidence": 0.5, "mask_threshold": 0.5,
                   "subject_height_m": None, "lean_correction": True, "feet_on_floor": True, "detectors": ["centernet", "objectron"], "detector_thresholds": {},
                   "depth_backend": "geometric", "depth_model": None, "depth_person_probe": True,
                   "furniture": None, "objects_external_command": None, "objects_backend": "catalogue",
                   "objects_external_timeout_s": 600, "objects_support": True, "objects_walls": False,
                   "scene_sdf_step": 0.05,
                   "keyframe_every": 15, "keyframe_min_visibility": 0.5, "keyframe_max_reproj_factor": 3.0,
                   "keyframe_max_under_floor": 0.25,
                   "keyframe_prefilter_median": 5, "keyframe_prefilter_sigma": 2.0, "refine_steps": 100,
                   "refine_guidance": 2.5, "refine_collision_guidance": 3.0, "refine_floor_contact": True, "refine_key_validation": False, "refine_follow_sigma": 3.0, "refine_t_star": 20, "refine_overlap": 60, "refine_use_scene": True,
                   "refine_checkpoint": None, "refine_device": None, "refine_seed": 0}
    assert "videos" not in default_config()


def test_user_values_kept_and_input_not_mutated():
    src = {"videos": "v", "fps": 25, "max_frames": 10, "resize_max": 640}
    cfg = load_config(src)
    assert (cfg["fps"], cfg["max_frames"], cfg["resize_max"]) == (25, 10, 640)
    assert src == {"videos": "v", "fps": 25, "max_frames": 10, "resize_max": 640}


def test_yaml_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("videos: vids\nfps: 60\n")
    assert load_config(p)["fps"] == 60
    p.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


@pytest.mark.parametrize("key, value, words", [
    ("fps", "fast", ["'fps'", "not of type"]),
    ("fps", 0, ["'fps'", "less than or equal"]),
    ("jpeg_quality", 101, ["'jpeg_quality'", "maximum"]),
    ("jpeg_quality", 9.5, ["'jpeg_quality'", "integer"]),
    ("max_frames", 0, ["'max_frames'", "minimum"]),
    ("resize_max", True, ["'resize_max'"]),
    ("results", "", ["'results'"]),
])
def test_bad_value_names_the_key(key, value, words):
    with pytest.raises(ConfigError) as e:
        load_config({"videos": "v", key: value})
    for w in words:
        assert w in str(e.value)


def test_unknown_key_suggests():
    with pytest.raises(ConfigError, match=r"unknown config key 'fsp' \(did you mean 'fps'\?\)"):
        load_config({"videos": "v", "fsp": 30})


def test_videos_required_for_the_workflow_only():
    with pytest.raises(ConfigError, match="'videos' is required"):
        load_config({})
    assert load_config({"fps": 10}, require_videos=False)["fps"] == 10


def test_null_strings_from_the_command_line():
    # `snakemake --config max_frames=null` hands over the string "null"
    cfg = load_config({"videos": "v", "max_frames": "null", "resize_max": "None"})
    assert cfg["max_frames"] is None and cfg["resize_max"] is None
    with pytest.raises(ConfigError, match="'fps'"):
        load_config({"videos": "v", "fps": "null"})  # not nullable


def test_schema_and_dataclass_agree():
    props = schema()["properties"]
    fields = {k: v for k, v in default_config().items()}
    fields["videos"] = None
    assert set(props) == set(fields)
    for k, sub in props.items():
        assert sub.get("description"), k
        if k != "videos":
            assert sub["default"] == fields[k], k
    assert set(describe()) == set(props)
    assert schema()["$schema"].endswith("2020-12/schema")  # snakemake's validate() needs $schema


def test_shipped_config_file_is_valid():
    shipped = SCHEMA_PATH.parents[1] / "config" / "config.yaml"
    data = yaml.safe_load(shipped.read_text())
    assert load_config(data) == {**default_config(), "videos": data["videos"]}


def test_subject_height_one_value_or_per_video():
    from pipeline.config import check_subject_heights, subject_height

    one = load_config({"subject_height_m": 1.52}, require_videos=False)
    assert subject_height(one, "any") == 1.52
    per = load_config({"subject_height_m": {"walk": 1.8}}, require_videos=False)
    assert subject_height(per, "walk") == 1.8 and subject_height(per, "run") is None
    assert subject_height(load_config({}, require_videos=False), "walk") is None
    check_subject_heights(per, ["walk", "run"])
    with pytest.raises(ConfigError, match="not among the inputs: wlak"):
        check_subject_heights(load_config({"subject_height_m": {"wlak": 1.8}}, require_videos=False), ["walk"])
    # centimetres are refused, with the key and the limit
    for bad, key in ((170, "'subject_height_m'"), ({"walk": 180}, "'subject_height_m.walk'")):
        with pytest.raises(ConfigError, match=f"{key}.*maximum of 2.5"):
            load_config({"subject_height_m": bad}, require_videos=False)


@pytest.mark.parametrize("prefix, rule", [("refine_", "refine"), ("objects_", "objects"), ("depth_", "depth"),
                                          ("keyframe_", "keyframes")])
def test_every_key_of_a_stage_reaches_its_rule(prefix, rule):
    """A key missing from the rule's stage_config(...) would silently run with its default."""
    from pathlib import Path

    text = (Path(__file__).parents[1] / "workflows" / "rules" / f"{rule}.smk").read_text()
    missing = [f.name for f in dataclasses.fields(Config) if f.name.startswith(prefix) and f'"{f.name}"' not in text]
    assert not missing, f"rules/{rule}.smk does not pass {missing}"
