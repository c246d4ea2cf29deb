# Rules `hmr` and `raw_motion`: the person's raw 3D motion.
#
# hmr: MediaPipe BlazePose (2D + 3D landmarks, tracking mode) on every frame, the main person of
#   the segment stage when there are several; landmarks -> SMPL-22 joints; placed in the camera
#   frame by PnP with the intrinsics; IK -> hmr/motion_cam.npz (camera frame), hmr/landmarks.npz,
#   hmr/overlay.mp4 (the fitted skeleton on the video). A video with no person fails here with
#   that message in its log (run with --keep-going so the others go on).
#   The default backend runs on the CPU (MediaPipe), so the rule asks for no GPU.
# raw_motion: camera -> world (camera.json), the body's lean towards the camera turned back
#   (`lean_correction`), its supporting toe slid along the camera ray onto the floor (`feet_on_floor`),
#   on the 30 fps grid -> hmr/motion_raw.npz + .bvh, hmr/raw_world.png (both corrections over time).


rule hmr:
    input:
        video_json=LAYOUT.pattern("video_json"),
        intrinsics_json=LAYOUT.pattern("intrinsics_json"),
        segment_json=LAYOUT.pattern("segment_json"),
    output:
        landmarks=LAYOUT.pattern("landmarks"),
        motion_cam=LAYOUT.pattern("motion_cam"),
        overlay=LAYOUT.pattern("hmr_overlay"),
    params:
        cfg=hmr_config,
    log:
        log_path("hmr"),
    benchmark:
        benchmark_path("hmr")
    run:
        from pipeline.logging import stage_log
        from stages import hmr

        with stage_log("hmr", log[0]) as logger:
            hmr.run(input.video_json, input.intrinsics_json, input.segment_json, output.landmarks,
                    output.motion_cam, output.overlay, params.cfg, log=logger)


rule raw_motion:
    input:
        motion_cam=LAYOUT.pattern("motion_cam"),
        camera_json=LAYOUT.pattern("camera_json"),
        video_json=LAYOUT.pattern("video_json"),
    output:
        motion_raw=LAYOUT.pattern("motion_raw"),
        motion_raw_bvh=LAYOUT.pattern("motion_raw_bvh"),
        plot=report(LAYOUT.pattern("raw_world_plot"), category="hmr", caption="../report/raw_world.rst"),
    params:
        cfg=stage_config("lean_correction", "feet_on_floor"),
    log:
        log_path("raw_motion"),
    benchmark:
        benchmark_path("raw_motion")
    run:
        from pipeline.logging import stage_log
        from stages import raw_motion

        with stage_log("raw_motion", log[0]) as logger:
            raw_motion.run(input.motion_cam, input.camera_json, input.video_json, output.motion_raw,
                           output.motion_raw_bvh, params.cfg, log=logger, out_plot=output.plot)
