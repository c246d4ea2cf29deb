# Rule `evaluate`: raw against refined -> <results>/<video>/eval/
#   metrics.json ({"raw", "smoothed" (a plain temporal smoothing: the baseline), "refined",
#   "change_refined_vs_raw_pct"}), metrics.png, viewer.html (self-contained 3D player of raw and
#   refined body in the scene) and scene_motion.glb (scene + animated body, for Blender).


rule evaluate:
    input:
        motion_raw=LAYOUT.pattern("motion_raw"),
        motion_refined=LAYOUT.pattern("motion_refined"),
        keyframes=LAYOUT.pattern("keyframes"),
        scene_sdf=LAYOUT.pattern("scene_sdf"),
        scene_glb=LAYOUT.pattern("scene_glb"),
    output:
        metrics=LAYOUT.pattern("metrics_json"),
        plot=report(LAYOUT.pattern("metrics_plot"), category="evaluate", caption="../report/evaluate.rst"),
        viewer=LAYOUT.pattern("viewer_html"),
        glb=LAYOUT.pattern("hsi_glb"),
    params:
        cfg=stage_config("keyframe_prefilter_median", "keyframe_prefilter_sigma"),
    log:
        log_path("evaluate"),
    benchmark:
        benchmark_path("evaluate")
    run:
        from pipeline.logging import stage_log
        from stages import evaluate

        with stage_log("evaluate", log[0]) as logger:
            evaluate.run(input.motion_raw, input.motion_refined, input.keyframes, input.scene_sdf, output.metrics,
                         output.plot, output.viewer, output.glb, scene_glb=input.scene_glb, cfg=params.cfg,
                         log=logger)
