# Rule `frames`: one video file or image folder -> <results>/<video>/frames/
#   000000.jpg ..., video.json (fps, n_frames, size, source, source_fps, frame_times, ...), preview.jpg
#
# Output: the declared output is frames/video.json, the marker later rules depend on
# (`input: LAYOUT.pattern("video_json")`; the frames are the JPEGs beside it). stages.frames
# writes the whole folder under a temporary name and renames it into place at the end, so the
# JPEGs, video.json and preview.jpg appear together or not at all.
#
# Failures: a bad video (unreadable, corrupt, no frames, mixed image sizes) fails this job with
# the InputError message in results/logs/frames/<video>.log and leaves no output. Run with
#     snakemake -s workflows/Snakefile --cores 4 --keep-going
# so the other videos still go through; a rerun only redoes what is missing or changed.
# Changing fps, max_frames, image_fps, jpeg_quality or resize_max reruns it (they are params).


rule frames:
    input:
        source=video_source,  # a file, or for image folders the folder itself
    output:
        video_json=LAYOUT.pattern("video_json"),
    params:
        cfg=stage_config("fps", "max_frames", "image_fps", "jpeg_quality", "resize_max"),
    log:
        log_path("frames"),
    benchmark:
        benchmark_path("frames")
    run:
        from pipeline.logging import stage_log
        from stages import frames

        with stage_log("frames", log[0]) as logger:
            frames.run(input.source, os.path.dirname(output.video_json), params.cfg, log=logger)
