# Rule `keyframes`: SceneMI's key poses from the raw motion -> <results>/<video>/keyframes/
#   keyframes.npz (a motion file whose `valid` marks the key frames: every `keyframe_every` frames,
#   first and last confident frames always; low-confidence frames moved or dropped, as the log
#   says; pre-filtered against the video's jitter) and keyframes.png (raw, filtered, keys).


rule keyframes:
    input:
        motion_raw=LAYOUT.pattern("motion_raw"),
        landmarks=LAYOUT.pattern("landmarks"),
    output:
        keyframes=LAYOUT.pattern("keyframes"),
        plot=report(LAYOUT.pattern("keyframes_plot"), category="keyframes", caption="../report/keyframes.rst"),
    params:
        cfg=stage_config("keyframe_every", "keyframe_min_visibility", "keyframe_max_reproj_factor",
                         "keyframe_max_under_floor",
                         "keyframe_prefilter_median", "keyframe_prefilter_sigma"),
    log:
        log_path("keyframes"),
    benchmark:
        benchmark_path("keyframes")
    run:
        from pipeline.logging import stage_log
        from stages import keyframes

        with stage_log("keyframes", log[0]) as logger:
            keyframes.run(input.motion_raw, input.landmarks, output.keyframes, output.plot, params.cfg, log=logger)
