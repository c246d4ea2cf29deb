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
