# Default configuration of the workflow (keys and meaning: workflows/schemas/config.schema.yaml).
# Override on the command line: snakemake -s workflows/Snakefile --cores 4 --config videos=path/to/videos
# Relative paths are relative to the working directory (where snakemake runs, or --directory).

# Folder of inputs: video files, image folders, PROX recording folders (<rec>/Color/).
videos: samples/videos
# Where every artifact goes: <results>/<video>/<stage>/..., <results>/logs/, <results>/benchmarks/.
results: results
# Target frame rate; faster sources are brought down to it, slower ones keep their own frames.
fps: 30
# Cap on the frames written per video (null: all).
max_frames: null
# Frame rate assumed for image folders without timestamps in their file names.
image_fps: 30
# JPEG quality of the extracted frames.
jpeg_quality: 95
# Longest side cap of the extracted frames in pixels (null: keep the source size).
resize_max: null
