# Rules `intrinsics` and `calibrate`: the camera.
#
# intrinsics: camera/intrinsics.json, in this order of preference: the config (`intrinsics`), a
#   calibration file (`calibration_file`, or one next to the video, e.g. PROX calibration/Color.json),
#   vanishing points of line segments, the field-of-view prior (`fov_prior_deg`).
# calibrate: camera/camera.json {K, width, height, static, cam2world, floor, camera_height,
#   method.motion (static | rotation | sfm), camera_motion (why), checks, ...}, camera/floor_fit.png
#   and camera/camera_motion.png: the camera-motion model that stands (SfM, else the rotation
#   from background tracks, else static), an upright floor from the person's foot contacts.


rule intrinsics:
    input:
        video_json=LAYOUT.pattern("video_json"),
    output:
        intrinsics_json=LAYOUT.pattern("intrinsics_json"),
    params:
        cfg=stage_config("intrinsics", "calibration_file", "fov_prior_deg"),
    log:
        log_path("intrinsics"),
    benchmark:
        benchmark_path("intrinsics")
    run:
        from pipeline.logging import stage_log
        from stages import calibrate

        with stage_log("intrinsics", log[0]) as logger:
            calibrate.run_intrinsics(input.video_json, output.intrinsics_json, params.cfg, log=logger)


rule calibrate:
    input:
        video_json=LAYOUT.pattern("video_json"),
        segment_json=LAYOUT.pattern("segment_json"),
        landmarks=LAYOUT.pattern("landmarks"),
        intrinsics_json=LAYOUT.pattern("intrinsics_json"),
    output:
        camera_json=LAYOUT.pattern("camera_json"),
        floor_plot=report(LAYOUT.pattern("floor_plot"), category="camera"),
        motion_plot=report(LAYOUT.pattern("camera_motion_plot"), category="camera"),
    params:
        cfg=stage_config("static_camera"),
    log:
        log_path("calibrate"),
    benchmark:
        benchmark_path("calibrate")
    run:
        from pipeline.logging import stage_log
        from stages import calibrate

        with stage_log("calibrate", log[0]) as logger:
            calibrate.run(input.video_json, os.path.dirname(input.segment_json), input.landmarks,
                          input.intrinsics_json, output.camera_json, output.floor_plot, params.cfg, log=logger,
                          motion_png=output.motion_plot)
