# Shared helpers of the rules: the artifact layout, the videos, the inputs and config of stages.
# Every path comes from pipeline.paths.Layout; rules never spell a path themselves.
import os

from snakemake.exceptions import WorkflowError

from pipeline.config import check_subject_heights, subject_height
from pipeline.paths import VIDEO_NAME_REGEX, Layout, discover_videos
from scenemi.errors import InputError

#: Artifact paths under the results folder (LAYOUT.pattern(...) for rule inputs/outputs).
LAYOUT = Layout(config["results"])

#: {video name: source path} for every video file / image folder in config["videos"].
try:
    VIDEOS = {name: os.fspath(path) for name, path in discover_videos(config["videos"]).items()}
except InputError as e:
    raise WorkflowError(f"config 'videos': {e}\n(point it at your videos: --config videos=path/to/videos)")
try:
    check_subject_heights(config, VIDEOS)
except InputError as e:
    raise WorkflowError(f"bad configuration: {e}")


wildcard_constraints:
    video=VIDEO_NAME_REGEX,


def video_source(wildcards):
    """The source (video file or image folder) of {video}."""
    try:
        return VIDEOS[wildcards.video]
    except KeyError:
        raise WorkflowError(
            f"no video named '{wildcards.video}' in {config['videos']} (it holds: {', '.join(VIDEOS)})"
        )


def stage_config(*keys):
    """The config keys a stage reads, as a dict (used as `params:` so changing one reruns it)."""
    return {k: config[k] for k in keys}


def hmr_config(wildcards):
    """hmr's config: the pose model's keys and this video's known stature (or None)."""
    return {**stage_config("pose_model_complexity", "min_pose_confidence"),
            "subject_height_m": subject_height(config, wildcards.video)}


def log_path(stage):
    return LAYOUT.pattern("log", stage=stage)


def benchmark_path(stage):
    return LAYOUT.pattern("benchmark", stage=stage)
