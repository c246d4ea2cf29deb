# Rule `refine`: SceneMI in the reconstructed scene -> <results>/<video>/refine/
#   motion.npz + motion.bvh (the clean motion; meta says which sampler ran), overlay.mp4 (raw left,
#   refined right, on the video), render.png (the refined body in the scene). Runs on a GPU when
#   the node has one (resources: gpu=1 sends it to a GPU partition on a cluster).


rule refine:
    input:
        keyframes=LAYOUT.pattern("keyframes"),
        scene_sdf=LAYOUT.pattern("scene_sdf"),
        scene_glb=LAYOUT.pattern("scene_glb"),
        motion_raw=LAYOUT.pattern("motion_raw"),
        video_json=LAYOUT.pattern("video_json"),
        camera_json=LAYOUT.pattern("camera_json"),
    output:
        motion=LAYOUT.pattern("motion_refined"),
        bvh=LAYOUT.pattern("motion_refined_bvh"),
        overlay=LAYOUT.pattern("refine_overlay"),
        render=report(LAYOUT.pattern("refine_render"), category="refine", caption="../report/refine.rst"),
    params:
        cfg=stage_config("refine_steps", "refine_guidance", "refine_collision_guidance", "refine_floor_contact",
                         "refine_key_validation", "refine_follow_sigma", "refine_t_star", "refine_overlap", "refine_use_scene", "refine_checkpoint", "refine_device",
                         "refine_seed"),
    resources:
        gpu=1,
    log:
        log_path("refine"),
    benchmark:
        benchmark_path("refine")
    run:
        from pipeline.logging import stage_log
        from stages import refine

        with stage_log("refine", log[0]) as logger:
            refine.run(input.keyframes, input.scene_sdf, input.motion_raw, input.video_json, input.camera_json,
                       output.motion, output.bvh, output.overlay, output.render, params.cfg, log=logger,
                       scene_mesh_path=input.scene_glb)
