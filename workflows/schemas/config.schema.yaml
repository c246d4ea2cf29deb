# The ONE configuration schema of the workflow (JSON Schema 2020-12, written in YAML).
# Used by pipeline.config.load_config (Python) and by snakemake's validate() in
# workflows/Snakefile. Every key has a description; keys with a default may be omitted.
# Later stages add their keys here (keep additionalProperties: false so typos are caught).
$schema: "https://json-schema.org/draft/2020-12/schema"
title: scenemi-hsi workflow configuration
type: object
additionalProperties: false
required: [videos]
properties:
  videos:
    type: string
    minLength: 1
    description: >-
      Folder holding the inputs, one per video: video files (mp4, avi, mov, mkv, webm, m4v,
      mpg, mpeg, wmv), folders of images (.jpg/.jpeg/.png directly inside) or PROX-style
      recording folders (<rec>/Color/*.jpg). Relative paths are relative to the working
      directory. Required by the workflow.
  results:
    type: string
    minLength: 1
    default: results
    description: >-
      Folder that receives every artifact: <results>/<video>/<stage>/..., plus
      <results>/logs/<stage>/<video>.log and <results>/benchmarks/<stage>/<video>.tsv.
  fps:
    type: number
    exclusiveMinimum: 0
    maximum: 1000
    default: 30
    description: >-
      Target frame rate (frames per second). Faster sources are brought down to it by picking
      the nearest source frame for each output time; a source within 1% of it keeps every
      frame; a slower source keeps its own frames and timestamps (never duplicated).
  max_frames:
    type: [integer, "null"]
    minimum: 1
    default: null
    description: >-
      Optional cap on the number of frames written per video (the first ones, after frame-rate
      conversion); null writes them all.
  image_fps:
    type: number
    exclusiveMinimum: 0
    maximum: 1000
    default: 30
    description: >-
      Frame rate assumed for image folders whose file names carry no timestamps (frame i is at
      i / image_fps seconds). PROX-style names (..._frame_00001__00.00.00.029) give their own
      times.
  jpeg_quality:
    type: integer
    minimum: 1
    maximum: 100
    default: 95
    description: JPEG quality (1-100) of the extracted frames and of the preview sheet.
  resize_max:
    type: [integer, "null"]
    minimum: 16
    default: null
    description: >-
      Optional cap, in pixels, on the longest side of the extracted frames (downscaled with
      area interpolation, aspect ratio kept); null keeps the source size.
  intrinsics:
    type: ["object", "null"]
    default: null
    additionalProperties: false
    required: [fx, fy, cx, cy]
    properties:
      fx: {type: number, exclusiveMinimum: 0}
      fy: {type: number, exclusiveMinimum: 0}
      cx: {type: number}
      cy: {type: number}
    description: >-
      Known pinhole intrinsics {fx, fy, cx, cy} in pixels of the source video; the first choice
      when set. null: the calibration file, then vanishing points, then the FOV prior.
  calibration_file:
    type: [string, "null"]
    default: null
    description: >-
      A calibration JSON to read the intrinsics from (PROX calibration/Color.json: camera_mtx).
      null: look for one next to the video (<video dir>/calibration/Color.json or
      <video stem>.calibration.json). A file named here that does not exist is an error.
  fov_prior_deg:
    type: number
    exclusiveMinimum: 5
    exclusiveMaximum: 170
    default: 60
    description: Horizontal field of view (degrees) assumed when nothing better is known.
  static_camera:
    anyOf:
      - type: boolean
      - enum: [auto]
    default: auto
    description: auto decides static vs moving camera from the background motion; true/false forces it.
  pose_model_complexity:
    type: integer
    enum: [0, 1, 2]
    default: 1
    description: BlazePose landmark model, 0 lite, 1 full, 2 heavy (the heavy model must be installed).
  min_pose_confidence:
    type: number
    minimum: 0
    maximum: 1
    default: 0.5
    description: Detection/tracking confidence below which a frame has no person (marked invalid).
  mask_threshold:
    type: number
    minimum: 0
    maximum: 1
    default: 0.5
    description: Person-mask probability above which a pixel is the person.
  subject_height_m:
    type: ["number", "object", "null"]
    minimum: 0.5
    maximum: 2.5
    additionalProperties: {type: number, minimum: 0.5, maximum: 2.5}
    default: null
    description: >-
      The person's known stature (sole to head top) in metres, or a mapping {video name: metres}
      for some videos. It fixes the world's metric scale (the monocular scale comes from the
      body); null: BlazePose's own size (about 1.6 m for every adult). A value outside 0.5-2.5 is
      refused (centimetres are not metres).
  lean_correction:
    type: boolean
    default: true
    description: >-
      Turn the raw body, about the camera's horizontal axis, by the angle that puts its centre over
      its feet where it stands (BlazePose leans it towards or away from the camera).
  feet_on_floor:
    type: boolean
    default: true
    description: >-
      Slide the raw body, per frame, along the camera ray through its supporting toe until that
      toe stands on the floor: the image fixes the ray, the floor the depth along it.
  detectors:
    type: array
    items: {enum: [centernet, objectron]}
    uniqueItems: true
    default: [centernet, objectron]
    description: >-
      Learned object detectors of the detect stage (shipped ONNX models in stages/models/), merged
      with the class-agnostic regions that stand on the floor. []: regions only.
  detector_thresholds:
    type: object
    additionalProperties: {type: number, minimum: 0, maximum: 1}
    default: {}
    description: "Score thresholds per detector, e.g. {centernet: 0.3, objectron: 0.15} (those are the defaults)."
  depth_backend:
    enum: [geometric, onnx]
    default: geometric
    description: >-
      geometric: the floor plane and each object's floor-contact plane, checked by the person as a
      depth probe. onnx: a Depth-Anything-style model (depth_model), aligned in scale and shift to
      the geometric floor and objects.
  depth_model:
    type: [string, "null"]
    default: null
    description: An ONNX monocular depth model (input 1x3xSxS RGB, output relative inverse depth), for depth_backend onnx.
  depth_person_probe:
    type: boolean
    default: true
    description: Move each object's depth to agree with where the raw body is seen in front of or hidden behind it.
  furniture:
    type: [string, "null"]
    default: null
    description: >-
      The furniture catalogue the objects stage retrieves meshes from: a Sweet Home 3D catalogue
      folder (INDEX.tsv + OBJ) or its cache (.npz). null: the shipped CC0 catalogue
      (scenemi/assets/furniture_cc0.npz, 46 meshes).
  objects_external_command:
    type: [string, "null"]
    default: null
    description: >-
      A command template that turns one object's crop into a mesh (e.g. an InstantMesh or
      Hunyuan3D run on a GPU node): {crop}, {mask} and {mesh} are replaced by paths. null: catalogue
      retrieval and extrusion only.
  scene_sdf_step:
    type: number
    minimum: 0.01
    maximum: 0.5
    default: 0.05
    description: Spacing (metres) of the assembled scene's signed-distance grid (scene/sdf.npz).
  keyframe_every:
    type: integer
    minimum: 1
    maximum: 120
    default: 15
    description: Frames between SceneMI's key poses taken from the raw motion (paper 15); the first and last confident frames are always keys.
  keyframe_min_visibility:
    type: number
    minimum: 0
    maximum: 1
    default: 0.5
    description: A frame gives a key only when its joints' mean landmark visibility reaches this.
  keyframe_max_reproj_factor:
    type: number
    exclusiveMinimum: 0
    default: 3.0
    description: A frame gives a key only when its reprojection error is at most this many times the clip's median.
  keyframe_max_under_floor:
    type: number
    exclusiveMinimum: 0
    default: 0.25
    description: A frame gives a key only when no joint is deeper than this (m) under the floor (a body that deep is a failed fit).
  keyframe_prefilter_median:
    type: integer
    minimum: 1
    maximum: 31
    default: 5
    description: Robust pre-filter of the key poses, a running median over this many frames (1 turns it off).
  keyframe_prefilter_sigma:
    type: number
    minimum: 0
    maximum: 15
    default: 2.0
    description: Robust pre-filter of the key poses, then a Gaussian of this many frames (0 turns it off).
  refine_steps:
    type: integer
    minimum: 1
    maximum: 1000
    default: 100
    description: SceneMI sampling steps (respaced DDIM below the model's 1000; 1000 is the full sampler).
  refine_guidance:
    type: number
    minimum: 0
    default: 2.5
    description: Classifier-free guidance weight of the scene (paper 2.5).
  refine_collision_guidance:
    type: number
    minimum: 0
    default: 3.0
    description: Collision guidance step, pushing the generated frames out of the scene's objects (0 is off, the paper's sampler).
  refine_floor_contact:
    type: boolean
    default: true
    description: Lift the refined body out of the floor (z = 0) where it sinks in (false leaves it as the model does).
  refine_key_validation:
    type: boolean
    default: false
    description: Hold every other key out and blend the refined motion towards the keys' interpolation as far as the held-out keys say the network is worse (off by default, it brings back the captured keys' gliding feet).
  refine_follow_sigma:
    type: number
    minimum: 0
    default: 3.0
    description: Follow the raw motion between the keys, its course below a Gaussian of this many frames replacing the in-between's (0 is off, the paper's keys-only sampler).
  refine_t_star:
    type: [integer, "null"]
    minimum: 0
    maximum: 999
    default: 20
    description: Noise-aware sampling, keys imputed only while t > T* (paper 20); null takes the model's.
  refine_overlap:
    type: integer
    minimum: 0
    maximum: 120
    default: 60
    description: Frames each autoregressive 121-frame window reuses from the previous one (paper 60).
  refine_use_scene:
    type: boolean
    default: true
    description: Give SceneMI the reconstructed scene (false runs the model without scene).
  refine_checkpoint:
    type: [string, "null"]
    default: null
    description: A SceneMI checkpoint (.safetensors or .pt); null takes $SCENEMI_CHECKPOINT, else the shipped one.
  refine_device:
    type: [string, "null"]
    default: null
    description: torch device for refine (cpu, cuda, cuda:1); null takes a GPU when present, else the CPU.
  refine_seed:
    type: integer
    minimum: 0
    default: 0
    description: Seed of SceneMI's sampling noise (same inputs and seed give the same motion).
  objects_backend:
    enum: [catalogue, extrude, external]
    default: catalogue
    description: >-
      How the objects stage makes each object's mesh: catalogue (retrieve and align CC0 furniture
      by silhouette; other labels extruded from their mask and depth), extrude (every object), or
      external (objects_external_command, e.g. an image-to-3D model on a GPU node).
  objects_external_timeout_s:
    type: number
    exclusiveMinimum: 0
    default: 600
    description: Seconds one run of objects_external_command may take before it counts as failed.
  objects_support:
    type: boolean
    default: true
    description: Add a support (a box of the right height) where the raw motion sits or lies with nothing under it.
  objects_walls:
    type: boolean
    default: false
    description: Stand a wall (a slab 2.5 m high) on the floor's far edge, behind the raw body (off by default, see docs/scene.md).
