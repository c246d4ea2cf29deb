"""The ONE place that knows every artifact path of the DAG, and which inputs are videos.

``Layout(results)`` gives each artifact's path for one video (``layout.video_json("clip")``)
and, for Snakemake rules, the same path as a wildcard pattern
(``layout.pattern("video_json")`` -> ``"results/{video}/frames/video.json"``). Stages and
rules take their paths from here, so the layout is changed in one place only::

    <results>/<video>/frames/000000.jpg ...   frames/video.json, frames/preview.jpg
    <results>/<video>/segment/
    <results>/<video>/camera/camera.json
    <results>/<video>/detect/objects.json     + masks/, floor.png, overlay.jpg
    <results>/<video>/depth/depth.npz         + depth.png
    <results>/<video>/hmr/motion_raw.npz      + motion_raw.bvh, raw_world.png
    <results>/<video>/objects/objects.json    + one mesh per object, overlay.jpg
    <results>/<video>/scene/                  scene.glb, scene.ply, sdf.npz, objects.json, preview.png
    <results>/<video>/keyframes/keyframes.npz
    <results>/<video>/refine/motion.npz
    <results>/<video>/eval/metrics.json
    <results>/logs/<stage>/<video>.log
    <results>/benchmarks/<stage>/<video>.tsv

:func:`discover_videos` lists the inputs of a ``videos`` folder under names that are safe
wildcard values.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

from scenemi.errors import InputError

#: Video file extensions (lower case, no dot) that OpenCV's FFmpeg backend reads.
VIDEO_EXTENSIONS = ("mp4", "avi", "mov", "mkv", "webm", "m4v", "mpg", "mpeg", "wmv")
#: Image extensions of image-folder inputs.
IMAGE_EXTENSIONS = ("jpg", "jpeg", "png")

#: A video name: letters, digits, '.', '_', '-'; starts with a letter or digit. No '/'.
VIDEO_NAME_REGEX = r"[A-Za-z0-9][A-Za-z0-9._-]*"
_VIDEO_NAME_RE = re.compile(VIDEO_NAME_REGEX)
#: The wildcard that ``pattern`` leaves in place of the video name.
WILDCARD = "{video}"
#: Names that would collide with the folders kept next to the videos under <results>/.
RESERVED_NAMES = frozenset({"logs", "benchmarks", "report", "prox"})

# name -> (stage folder, file or None for the folder itself)
_ARTIFACTS: dict[str, tuple[str, str | None]] = {
    "frames_dir": ("frames", None),
    "video_json": ("frames", "video.json"),
    "frames_preview": ("frames", "preview.jpg"),
    "segment_dir": ("segment", None),
    "segment_json": ("segment", "segment.json"),
    "person_masks_dir": ("segment", "person"),
    "background": ("segment", "background.jpg"),
    "background_unseen": ("segment", "background_unseen.png"),
    "segment_overlay": ("segment", "overlay.jpg"),
    "intrinsics_json": ("camera", "intrinsics.json"),
    "camera_json": ("camera", "camera.json"),
    "floor_plot": ("camera", "floor_fit.png"),
    "camera_motion_plot": ("camera", "camera_motion.png"),
    "detect_dir": ("detect", None),
    "detect_json": ("detect", "objects.json"),
    "depth_dir": ("depth", None),
    "depth_npz": ("depth", "depth.npz"),
    "depth_png": ("depth", "depth.png"),
    "landmarks": ("hmr", "landmarks.npz"),
    "motion_cam": ("hmr", "motion_cam.npz"),
    "motion_raw": ("hmr", "motion_raw.npz"),
    "motion_raw_bvh": ("hmr", "motion_raw.bvh"),
    "raw_world_plot": ("hmr", "raw_world.png"),
    "hmr_overlay": ("hmr", "overlay.mp4"),
    "objects_dir": ("objects", None),
    "objects_json": ("objects", "objects.json"),
    "scene_dir": ("scene", None),
    "scene_glb": ("scene", "scene.glb"),
    "scene_ply": ("scene", "scene.ply"),
    "scene_sdf": ("scene", "sdf.npz"),
    "scene_json": ("scene", "objects.json"),
    "scene_preview": ("scene", "preview.png"),
    "keyframes": ("keyframes", "keyframes.npz"),
    "keyframes_plot": ("keyframes", "keyframes.png"),
    "motion_refined": ("refine", "motion.npz"),
    "motion_refined_bvh": ("refine", "motion.bvh"),
    "refine_overlay": ("refine", "overlay.mp4"),
    "refine_render": ("refine", "render.png"),
    "metrics_json": ("eval", "metrics.json"),
    "metrics_plot": ("eval", "metrics.png"),
    "viewer_html": ("eval", "viewer.html"),
    "hsi_glb": ("eval", "scene_motion.glb"),
}


#: The file name of the plate's never-seen mask inside ``segment/`` (the stages that take the
#: segment folder itself, not a Layout, use it).
BACKGROUND_UNSEEN = _ARTIFACTS["background_unseen"][1]


def _check_name(video: str) -> str:
    if video != WILDCARD and not _VIDEO_NAME_RE.fullmatch(video):
        raise ValueError(f"not a valid video name: {video!r} (allowed: {VIDEO_NAME_REGEX})")
    return video


class Layout:
    """Artifact paths under one results folder. Methods take the video name and return a Path.

    Pass ``"{video}"`` as the name (or use :meth:`pattern`) to get the Snakemake pattern.
    """

    #: Names accepted by :meth:`pattern` (besides ``log`` and ``benchmark``).
    ARTIFACTS = tuple(_ARTIFACTS)

    def __init__(self, results: str | os.PathLike = "results"):
        self.results = Path(results)

    def __repr__(self) -> str:
        return f"Layout({os.fspath(self.results)!r})"

    def video_dir(self, video: str) -> Path:
        """``<results>/<video>/``: every artifact of one video."""
        return self.results / _check_name(video)

    def _artifact(self, name: str, video: str) -> Path:
        stage, file = _ARTIFACTS[name]
        p = self.video_dir(video) / stage
        return p / file if file else p

    # -- frames -------------------------------------------------------------------------
    def frames_dir(self, video: str) -> Path:
        """``frames/``: 000000.jpg, 000001.jpg, ... + video.json + preview.jpg."""
        return self._artifact("frames_dir", video)

    def video_json(self, video: str) -> Path:
        """``frames/video.json``: fps, n_frames, size, source, source_fps, frame_times, ..."""
        return self._artifact("video_json", video)

    def frames_preview(self, video: str) -> Path:
        """``frames/preview.jpg``: a 4x2 contact sheet of evenly spaced frames."""
        return self._artifact("frames_preview", video)

    def frame(self, video: str, index: int) -> Path:
        """One extracted frame, ``frames/000042.jpg``."""
        return self.frames_dir(video) / frame_name(index)

    # -- later stages (declared so they plug in) -----------------------------------------
    def segment_dir(self, video: str) -> Path:
        """``segment/``: person masks, background plate, objects.json, one mask per object."""
        return self._artifact("segment_dir", video)

    def segment_json(self, video: str) -> Path:
        """``segment/segment.json``: per-frame person area, what made the masks, the plate's method."""
        return self._artifact("segment_json", video)

    def person_masks_dir(self, video: str) -> Path:
        """``segment/person/``: one 8-bit PNG person mask per frame (255 = person), frame names."""
        return self._artifact("person_masks_dir", video)

    def background(self, video: str) -> Path:
        """``segment/background.jpg``: the background plate (static camera)."""
        return self._artifact("background", video)

    def background_unseen(self, video: str) -> Path:
        """``segment/background_unseen.png``: the plate's pixels never seen free (255), inpainted."""
        return self._artifact("background_unseen", video)

    def segment_overlay(self, video: str) -> Path:
        """``segment/overlay.jpg``: masks over frames, a contact sheet."""
        return self._artifact("segment_overlay", video)

    def intrinsics_json(self, video: str) -> Path:
        """``camera/intrinsics.json``: K, width, height, fov_deg, method, source."""
        return self._artifact("intrinsics_json", video)

    def floor_plot(self, video: str) -> Path:
        """``camera/floor_fit.png``: the floor fit (contact points, inliers, plane)."""
        return self._artifact("floor_plot", video)

    def camera_motion_plot(self, video: str) -> Path:
        """``camera/camera_motion.png``: the camera and person paths, the camera's rotation, speeds."""
        return self._artifact("camera_motion_plot", video)

    def camera_json(self, video: str) -> Path:
        """``camera/camera.json``: K, size, static, cam2world, floor, camera_height, method."""
        return self._artifact("camera_json", video)

    def detect_dir(self, video: str) -> Path:
        """``detect/``: objects.json, masks/objNN.png, floor.png, overlay.jpg."""
        return self._artifact("detect_dir", video)

    def detect_json(self, video: str) -> Path:
        """``detect/objects.json``: the objects found in the image (label, score, box, mask)."""
        return self._artifact("detect_json", video)

    def depth_dir(self, video: str) -> Path:
        """``depth/``: depth.npz (metres) + depth.png."""
        return self._artifact("depth_dir", video)

    def depth_npz(self, video: str) -> Path:
        """``depth/depth.npz``: depth (H, W) metres along the camera z axis, its source per pixel."""
        return self._artifact("depth_npz", video)

    def depth_png(self, video: str) -> Path:
        """``depth/depth.png``: the depth map in colour."""
        return self._artifact("depth_png", video)

    def landmarks(self, video: str) -> Path:
        """``hmr/landmarks.npz``: BlazePose 2D/3D landmarks per frame, SMPL-22 joints (camera frame)."""
        return self._artifact("landmarks", video)

    def motion_cam(self, video: str) -> Path:
        """``hmr/motion_cam.npz``: the raw motion in the camera frame (motion file format)."""
        return self._artifact("motion_cam", video)

    def motion_raw(self, video: str) -> Path:
        """``hmr/motion_raw.npz``: raw motion from pose estimation, world frame."""
        return self._artifact("motion_raw", video)

    def motion_raw_bvh(self, video: str) -> Path:
        """``hmr/motion_raw.bvh``: the same as SMPL-22 BVH."""
        return self._artifact("motion_raw_bvh", video)

    def raw_world_plot(self, video: str) -> Path:
        """``hmr/raw_world.png``: the raw_motion stage's two corrections over time (lean, feet on the floor)."""
        return self._artifact("raw_world_plot", video)

    def hmr_overlay(self, video: str) -> Path:
        """``hmr/overlay.mp4``: the fitted skeleton projected on the video."""
        return self._artifact("hmr_overlay", video)

    def objects_dir(self, video: str) -> Path:
        """``objects/``: one mesh per object + objects.json."""
        return self._artifact("objects_dir", video)

    def objects_json(self, video: str) -> Path:
        """``objects/objects.json``: per object its mesh, pose, size, source and fit."""
        return self._artifact("objects_json", video)

    def scene_dir(self, video: str) -> Path:
        """``scene/``: scene.glb, scene.ply, sdf.npz, objects.json, preview.png."""
        return self._artifact("scene_dir", video)

    def scene_glb(self, video: str) -> Path:
        """``scene/scene.glb``: the scene, one named node per object and the floor (world frame)."""
        return self._artifact("scene_glb", video)

    def scene_ply(self, video: str) -> Path:
        """``scene/scene.ply``: every object merged into one mesh (world frame)."""
        return self._artifact("scene_ply", video)

    def scene_sdf(self, video: str) -> Path:
        """``scene/sdf.npz``: signed distance grid (negative inside), ``scenemi.core.scene`` reads it."""
        return self._artifact("scene_sdf", video)

    def scene_json(self, video: str) -> Path:
        """``scene/objects.json``: the objects as placed, and the floor."""
        return self._artifact("scene_json", video)

    def scene_preview(self, video: str) -> Path:
        """``scene/preview.png``: the scene over the background plate, and a top view with the path."""
        return self._artifact("scene_preview", video)

    def keyframes(self, video: str) -> Path:
        """``keyframes/keyframes.npz``."""
        return self._artifact("keyframes", video)

    def motion_refined(self, video: str) -> Path:
        """``refine/motion.npz``: the SceneMI result."""
        return self._artifact("motion_refined", video)

    def metrics_json(self, video: str) -> Path:
        """``eval/metrics.json``: {"raw": {...}, "refined": {...}}."""
        return self._artifact("metrics_json", video)

    def keyframes_plot(self, video: str) -> Path:
        """``keyframes/keyframes.png``: the key poses chosen, moved and dropped, on the raw motion."""
        return self._artifact("keyframes_plot", video)

    def motion_refined_bvh(self, video: str) -> Path:
        """``refine/motion.bvh``: the SceneMI result as BVH (SMPL-22 names, metres, z up)."""
        return self._artifact("motion_refined_bvh", video)

    def refine_overlay(self, video: str) -> Path:
        """``refine/overlay.mp4``: the raw (left) and the refined (right) body projected on the video."""
        return self._artifact("refine_overlay", video)

    def refine_render(self, video: str) -> Path:
        """``refine/render.png``: the refined body in the reconstructed scene, rendered."""
        return self._artifact("refine_render", video)

    def metrics_plot(self, video: str) -> Path:
        """``eval/metrics.png``: raw against refined metrics, and per-frame curves."""
        return self._artifact("metrics_plot", video)

    def viewer_html(self, video: str) -> Path:
        """``eval/viewer.html``: a self-contained page that plays raw and refined body in the scene."""
        return self._artifact("viewer_html", video)

    def hsi_glb(self, video: str) -> Path:
        """``eval/scene_motion.glb``: the scene and the animated refined body, for Blender."""
        return self._artifact("hsi_glb", video)

    # -- logs and benchmarks ------------------------------------------------------------
    def log(self, stage: str, video: str) -> Path:
        """``<results>/logs/<stage>/<video>.log``."""
        return self.results / "logs" / _check_stage(stage) / f"{_check_name(video)}.log"

    def benchmark(self, stage: str, video: str) -> Path:
        """``<results>/benchmarks/<stage>/<video>.tsv``."""
        return self.results / "benchmarks" / _check_stage(stage) / f"{_check_name(video)}.tsv"

    # -- Snakemake patterns -------------------------------------------------------------
    def pattern(self, name: str, stage: str | None = None) -> str:
        """The path of artifact ``name`` with ``{video}`` left as a wildcard, as a string.

        ``pattern("video_json")`` -> ``"<results>/{video}/frames/video.json"``;
        ``pattern("log", stage="frames")`` -> ``"<results>/logs/frames/{video}.log"``.
        """
        if name in ("log", "benchmark"):
            if stage is None:
                raise ValueError(f"pattern({name!r}) needs stage=")
            return os.fspath(getattr(self, name)(stage, WILDCARD))
        if name not in _ARTIFACTS and name != "video_dir":
            raise KeyError(f"unknown artifact {name!r}; known: {', '.join(('video_dir',) + self.ARTIFACTS)}")
        return os.fspath(getattr(self, name)(WILDCARD))


def _check_stage(stage: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_-]+", stage):
        raise ValueError(f"not a valid stage name: {stage!r}")
    return stage


def frame_name(index: int) -> str:
    """File name of frame ``index``: ``000042.jpg`` (6 digits, more when needed)."""
    return f"{index:06d}.jpg"


# ----------------------------------------------------------------------------------------
# Discovering the videos of a folder
# ----------------------------------------------------------------------------------------

def _has_images(folder: Path) -> bool:
    try:
        return any(p.is_file() and p.suffix.lower().lstrip(".") in IMAGE_EXTENSIONS
                   and not p.name.startswith(".") for p in folder.iterdir())
    except OSError:
        return False


def sanitize_name(name: str) -> str:
    """A safe wildcard value for ``name``: runs of other characters become ``_``."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", name)
    s = re.sub(r"^[^A-Za-z0-9]+", "", s)  # must start with a letter or digit
    s = s.rstrip("._-") or "video"
    if s.lower() in RESERVED_NAMES:
        s = f"{s}_video"
    return s


def discover_videos(videos_dir: str | os.PathLike) -> dict[str, Path]:
    """``{name: path}`` for every input directly inside ``videos_dir``, sorted by name.

    Inputs: video files (by extension, see ``VIDEO_EXTENSIONS``, any case); image folders
    (a folder with .jpg/.jpeg/.png files directly inside; path = the folder); PROX-style
    recording folders ``<rec>/Color/`` (name ``<rec>``, path = ``<rec>/Color``). Hidden
    entries are skipped. Names are made safe wildcard values (:func:`sanitize_name`); when two
    inputs would get the same name, the files among them get their extension appended
    (``clip.mp4`` -> ``clip_mp4``), then a number. Raises :class:`InputError` when the folder
    does not exist or holds nothing usable.
    """
    root = Path(videos_dir)
    if not root.exists():
        raise InputError(root, "videos folder does not exist")
    if not root.is_dir():
        raise InputError(root, "videos must be a folder of videos or image folders, not a file")

    found: list[tuple[str, Path, bool]] = []  # (stem, path, is_file)
    for entry in sorted(root.iterdir(), key=lambda p: p.name):
        if entry.name.startswith("."):
            continue
        if entry.is_file() and entry.suffix.lower().lstrip(".") in VIDEO_EXTENSIONS:
            found.append((entry.stem, entry, True))
        elif entry.is_dir():
            if _has_images(entry):
                found.append((entry.name, entry, False))
            elif (entry / "Color").is_dir() and _has_images(entry / "Color"):
                found.append((entry.name, entry / "Color", False))

    if not found:
        hint = ""
        if _has_images(root):
            hint = " (it holds images directly: put each video's images in a sub-folder of their own)"
        raise InputError(root, "holds no videos (" + ", ".join(VIDEO_EXTENSIONS)
                         + ") and no image folders" + hint)

    bases = [sanitize_name(stem) for stem, _, _ in found]
    counts: dict[str, int] = {}
    for b in bases:
        counts[b.lower()] = counts.get(b.lower(), 0) + 1
    names: list[str] = []
    for (stem, path, is_file), base in zip(found, bases):
        if counts[base.lower()] > 1 and is_file:
            base = sanitize_name(f"{base}_{path.suffix.lstrip('.')}")
        names.append(base)

    result: dict[str, Path] = {}
    taken: set[str] = set()
    for name, (_, path, _) in zip(names, found):
        unique, n = name, 2
        while unique.lower() in taken:  # case-insensitive: results may live on such a file system
            unique, n = f"{name}_{n}", n + 1
        taken.add(unique.lower())
        result[unique] = path
    return dict(sorted(result.items()))
