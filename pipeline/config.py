"""The workflow configuration: ONE schema, its defaults, and validation.

The schema lives in ``workflows/schemas/config.schema.yaml`` (JSON Schema, also used by
snakemake's ``validate()`` in the Snakefile). :class:`Config` documents every key in Python;
a test keeps the two in step (same keys, same defaults).

>>> cfg = load_config({"videos": "my_videos", "fps": 25})
>>> cfg["results"], cfg["fps"], cfg["max_frames"]
('results', 25, None)

Stages take a plain ``dict``; they call :func:`load_config` with ``require_videos=False`` to
fill in what the caller left out.
"""
from __future__ import annotations

import dataclasses
import difflib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import jsonschema
import yaml

from scenemi.errors import InputError

#: The JSON schema file (YAML), shared with the Snakefile.
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "workflows" / "schemas" / "config.schema.yaml"

# Strings that mean "no value" for nullable keys. ``snakemake --config max_frames=null`` hands
# the string "null" over (its parser does not resolve YAML null), so we accept these spellings.
_NULL_STRINGS = {"null", "none", "~", ""}


class ConfigError(InputError):
    """A bad configuration value. The message names the key and says why it is wrong."""


@dataclass(frozen=True)
class Config:
    """Every configuration key, with its default. ``load_config`` returns these as a dict."""

    videos: str | None = None
    """Folder of inputs, one per video: video files, image folders or PROX recording folders
    (``<rec>/Color/``). Relative to the working directory. Required by the workflow; stages
    called directly do not need it."""

    results: str = "results"
    """Folder for every artifact (``<results>/<video>/<stage>/...``, ``<results>/logs/``,
    ``<results>/benchmarks/``)."""

    fps: float = 30
    """Target frame rate. Faster sources are brought down to it (nearest source frame for each
    output time, never blended); a source within 1% keeps every frame; a slower source keeps
    its own frames and timestamps (never duplicated)."""

    max_frames: int | None = None
    """Optional cap on the number of frames written per video (after rate conversion)."""

    image_fps: float = 30
    """Frame rate assumed for image folders whose names carry no timestamps (frame i at
    i / image_fps s). PROX-style names give their own times."""

    jpeg_quality: int = 95
    """JPEG quality (1-100) of the extracted frames and of the preview sheet."""

    resize_max: int | None = None
    """Optional cap, in pixels, on the longest side of the extracted frames; None keeps the size."""
    intrinsics: dict | None = None
    """Known pinhole intrinsics ``{fx, fy, cx, cy}`` in pixels of the source video; the first
    choice when set. None: the calibration file, then vanishing points, then the FOV prior."""
    calibration_file: str | None = None
    """A calibration JSON to read the intrinsics from (PROX ``calibration/Color.json``: its
    ``camera_mtx``). None: look for one next to the video (``<video dir>/calibration/Color.json``
    or ``<video stem>.calibration.json``). A file named here that does not exist is an error."""
    fov_prior_deg: float = 60.0
    """Horizontal field of view (degrees) assumed when nothing better is known."""
    static_camera: bool | str = "auto"
    """``auto`` decides static vs moving from the background motion; true/false forces it."""
    pose_model_complexity: int = 1
    """BlazePose landmark model: 0 lite, 1 full, 2 heavy (the heavy model must be installed)."""
    min_pose_confidence: float = 0.5
    """Detection/tracking confidence below which a frame has no person (marked invalid)."""
    mask_threshold: float = 0.5
    """Person-mask probability above which a pixel is the person."""
    subject_height_m: float | dict | None = None
    """The person's known stature (sole to head top) in metres, or ``{video name: metres}`` for
    some videos. It fixes the world's metric scale (the monocular scale comes from the body);
    None: BlazePose's own size (about 1.6 m for every adult). ``scenemi run
    --stature-from-furniture`` sets it per video from the catalogue furniture's fitted size."""
    lean_correction: bool = True
    """Turn the raw body, about the camera's horizontal axis, by the angle that puts its centre over
    its feet where it stands (BlazePose leans it towards or away from the camera;
    :func:`stages.raw_motion.correct_lean`)."""
    feet_on_floor: bool = True
    """Slide the raw body, per frame, along the camera ray through its supporting toe until that toe
    stands on the floor: the image fixes the ray, the floor the depth along it
    (:func:`stages.raw_motion.put_feet_on_floor`)."""
    detectors: tuple = ("centernet", "objectron")
    """Learned object detectors of the detect stage (shipped ONNX models in ``stages/models/``),
    merged with the class-agnostic regions that stand on the floor. Empty: regions only."""
    detector_thresholds: dict = dataclasses.field(default_factory=dict)
    """Score thresholds per detector (defaults: centernet 0.3, objectron 0.15)."""
    depth_backend: str = "geometric"
    """``geometric`` (floor plane, objects' floor-contact planes, the person as a depth probe) or
    ``onnx`` (``depth_model``, aligned in scale and shift to the geometric floor and objects)."""
    depth_model: str | None = None
    """An ONNX monocular depth model (input 1x3xSxS RGB, output relative inverse depth)."""
    depth_person_probe: bool = True
    """Move each object's depth to agree with where the raw body is seen in front of or hidden
    behind it."""
    furniture: str | None = None
    """The furniture catalogue for retrieval: a Sweet Home 3D catalogue folder or its cache
    (.npz). None: the shipped CC0 catalogue (``scenemi/assets/furniture_cc0.npz``)."""
    objects_external_command: str | None = None
    """A command template that turns one object's crop into a mesh (``{crop}``, ``{mask}``,
    ``{mesh}`` replaced by paths). None: catalogue retrieval and extrusion only."""
    objects_backend: str = "catalogue"
    """How each object's mesh is made: ``catalogue`` (retrieval and alignment of CC0 furniture by
    silhouette; other labels extruded), ``extrude`` (every object) or ``external``
    (``objects_external_command``)."""
    objects_external_timeout_s: float = 600
    """Seconds one run of ``objects_external_command`` may take before it counts as failed."""
    objects_support: bool = True
    """Add a support where the raw motion sits or lies with nothing under it."""
    objects_walls: bool = False
    """Stand a wall (a slab 2.5 m high) on the floor's far edge, behind the raw body. Off by
    default: where the floor mask climbs the wall's lower band, the edge is not the wall's foot."""
    scene_sdf_step: float = 0.05
    """Spacing (metres) of the assembled scene's signed-distance grid (``scene/sdf.npz``)."""
    keyframe_every: int = 15
    """Frames between SceneMI's key poses taken from the raw motion (paper: 15); the first and
    last confident frames are always keys."""
    keyframe_min_visibility: float = 0.5
    """A frame gives a key only when its joints' mean landmark visibility reaches this."""
    keyframe_max_reproj_factor: float = 3.0
    """... and its reprojection error is at most this many times the clip's median ..."""
    keyframe_max_under_floor: float = 0.25
    """... and no joint is deeper than this (m) under the floor (a body that deep is a failed fit)."""
    keyframe_prefilter_median: int = 5
    """Robust pre-filter of the key poses: running median over this many frames (1: off)."""
    keyframe_prefilter_sigma: float = 2.0
    """... then a Gaussian of this many frames (0: off)."""
    refine_steps: int = 100
    """SceneMI sampling steps (respaced DDIM below the model's 1000; 1000: the full sampler)."""
    refine_guidance: float = 2.5
    """Classifier-free guidance weight of the scene (paper: 2.5)."""
    refine_collision_guidance: float = 3.0
    """Collision guidance step: pushes the generated frames out of the scene's objects (0: off, the
    paper's sampler; 3: measured in shortcut rooms, collisions -71%, docs/evaluation.md)."""
    refine_floor_contact: bool = True
    """Lift the refined body out of the floor (z = 0) where it sinks in (false: as the model leaves
    it; the lift is measured in docs/end-to-end.md)."""
    refine_key_validation: bool = False
    """Hold every other key out, in-between the rest too, and blend the refined motion towards the
    keys' interpolation as far as the held-out keys say the network is worse there (scenemi.model.keyval).
    Off: on the rendered clips it brings back the captured keys' gliding feet (foot skating 0.071 ->
    0.098) for a 2% lower W-MPJPE100 (docs/evaluation.md)."""
    refine_follow_sigma: float = 3.0
    """Follow the raw motion between the keys: its course below a Gaussian of this many frames
    (about 1.5 Hz at 30 fps) replaces the in-between's, whose faster part (no jitter, planted feet)
    stays (scenemi.model.refine.follow_evidence; 0: off, the paper's keys-only sampler). On the 8
    rendered clips, before the raw_motion stage's corrections: world-frame error no worse than the raw's
    on 8 of 8 (5 of 8 off; docs/end-to-end.md)."""
    refine_t_star: int | None = 20
    """Noise-aware sampling: keys are imputed only while t > T* (paper: 20); null: the model's."""
    refine_overlap: int = 60
    """Frames each autoregressive 121-frame window reuses from the previous one (paper: 60)."""
    refine_use_scene: bool = True
    """Give SceneMI the reconstructed scene (false: the model runs without scene)."""
    refine_checkpoint: str | None = None
    """A SceneMI checkpoint (.safetensors / .pt); null: $SCENEMI_CHECKPOINT, else the shipped one."""
    refine_device: str | None = None
    """torch device for refine (cpu, cuda, cuda:1); null: a GPU when present, else the CPU."""
    refine_seed: int = 0
    """Seed of SceneMI's sampling noise (the same inputs and seed give the same motion)."""


_SCHEMA_CACHE: dict | None = None


def schema() -> dict:
    """The config JSON schema (parsed once)."""
    global _SCHEMA_CACHE
    if _SCHEMA_CACHE is None:
        with open(SCHEMA_PATH) as f:
            _SCHEMA_CACHE = yaml.safe_load(f)
    return _SCHEMA_CACHE


def default_config() -> dict:
    """Every key that has a default, with that default (``videos`` has none)."""
    out = {}
    for f in dataclasses.fields(Config):
        if f.name == "videos":
            continue
        v = f.default_factory() if f.default is dataclasses.MISSING else f.default
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def _read(source: Mapping | str | os.PathLike | None) -> tuple[dict, str | None]:
    if source is None:
        return {}, None
    if isinstance(source, Mapping):
        return dict(source), None
    path = Path(source)
    if not path.is_file():
        raise ConfigError(path, "config file not found")
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except yaml.YAMLError as e:
        raise ConfigError(path, f"not valid YAML: {e}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, f"the top level must be a mapping of keys to values, not {type(data).__name__}")
    return data, os.fspath(path)


def load_config(source: Mapping | str | os.PathLike | None = None, *, require_videos: bool = True) -> dict:
    """Read (a dict or a YAML file), apply the defaults and validate against the schema.

    Returns a new dict with every key. Raises :class:`ConfigError` naming the bad key and why
    (unknown key, with a suggestion; wrong type; out of range; ``videos`` missing when
    ``require_videos``).
    """
    data, where = _read(source)
    sch = schema()
    props = sch["properties"]

    unknown = sorted(k for k in data if k not in props)
    if unknown:
        msgs = []
        for k in unknown:
            close = difflib.get_close_matches(str(k), list(props), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            msgs.append(f"unknown config key '{k}'{hint}")
        raise ConfigError(where, "; ".join(msgs) + f". Known keys: {', '.join(props)}")

    cfg = default_config()
    cfg["videos"] = None
    for k, v in data.items():
        types = props[k].get("type")
        nullable = isinstance(types, list) and "null" in types
        if nullable and isinstance(v, str) and v.strip().lower() in _NULL_STRINGS:
            v = None
        cfg[k] = v

    if cfg["videos"] is None:
        if require_videos:
            raise ConfigError(where, "config key 'videos' is required: the folder of videos to process "
                                     "(e.g. --config videos=path/to/videos)")
        check = {k: v for k, v in cfg.items() if k != "videos"}
    else:
        check = cfg
    validator = jsonschema.Draft202012Validator({**sch, "required": []})
    errors = sorted(validator.iter_errors(check), key=lambda e: list(e.absolute_path))
    if errors:
        msgs = []
        for e in errors:
            key = ".".join(str(p) for p in e.absolute_path) or "(top level)"
            msgs.append(f"config key '{key}': {e.message}")
        raise ConfigError(where, "; ".join(msgs))
    return cfg


def subject_height(cfg: Mapping, video: str) -> float | None:
    """The stature ``subject_height_m`` gives for ``video`` (one number for all, a mapping's
    entry for this video, or None)."""
    value = cfg.get("subject_height_m")
    if isinstance(value, Mapping):
        value = value.get(video)
    return None if value is None else float(value)


def check_subject_heights(cfg: Mapping, videos) -> None:
    """A ``subject_height_m`` mapping may only name videos of the ``videos`` folder (a typo
    would silently leave the prior in place)."""
    value = cfg.get("subject_height_m")
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - set(videos))
        if unknown:
            raise ConfigError(None, f"config key 'subject_height_m' names videos that are not among the inputs: "
                                    f"{', '.join(unknown)} (inputs: {', '.join(sorted(videos))})")


def describe() -> dict[str, str]:
    """``{key: description}`` from the schema (for --help texts and docs/workflow.md)."""
    return {k: " ".join(v.get("description", "").split()) for k, v in schema()["properties"].items()}
