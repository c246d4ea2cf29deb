# Rule `assemble`: the scene in the world frame -> <results>/<video>/scene/
#   scene.glb (a node per object and the floor), scene.ply, sdf.npz (what scenemi reads),
#   objects.json (the objects as placed, the floor, the raw motion's check), preview.png.


rule assemble:
    input:
        objects_json=LAYOUT.pattern("objects_json"),
        camera_json=LAYOUT.pattern("camera_json"),
        motion_raw=LAYOUT.pattern("motion_raw"),
        segment_json=LAYOUT.pattern("segment_json"),
    output:
        scene_json=LAYOUT.pattern("scene_json"),
        scene_sdf=LAYOUT.pattern("scene_sdf"),
        scene_glb=LAYOUT.pattern("scene_glb"),
        scene_preview=report(LAYOUT.pattern("scene_preview"), category="scene"),
    params:
        cfg=stage_config("scene_sdf_step"),
    log:
        log_path("assemble"),
    benchmark:
        benchmark_path("assemble")
    run:
        from pipeline.logging import stage_log
        from stages import assemble

        with stage_log("assemble", log[0]) as logger:
            assemble.run(os.path.dirname(input.objects_json), input.camera_json, input.motion_raw,
                         os.path.dirname(output.scene_json), params.cfg, log=logger,
                         background=os.path.join(os.path.dirname(input.segment_json), "background.jpg"))
