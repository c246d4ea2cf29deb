# Rule `segment`: frames -> <results>/<video>/segment/
#   person/000000.png ... (8-bit person masks, 255 = person), background.jpg (temporal median of
#   the pixels where no person is), overlay.jpg (masks over frames), segment.json (per-frame
#   person area, people tracks and the one followed).
# The declared output is segment.json; the folder is written under a temporary name and renamed.


rule segment:
    input:
        video_json=LAYOUT.pattern("video_json"),
    output:
        segment_json=LAYOUT.pattern("segment_json"),
    params:
        cfg=stage_config("mask_threshold"),
    log:
        log_path("segment"),
    benchmark:
        benchmark_path("segment")
    run:
        from pipeline.logging import stage_log
        from stages import segment

        with stage_log("segment", log[0]) as logger:
            segment.run(input.video_json, os.path.dirname(output.segment_json), params.cfg, log=logger)
