# Rule `depth`: a metric depth map of detect's picture -> <results>/<video>/depth/depth.npz
#   (metres along the camera z axis, NaN unknown; the source of each pixel) + depth.png.
# Geometric by default (floor plane, objects' floor-contact planes, the person as a depth probe);
# `depth_backend: onnx` runs a user's Depth-Anything-style model (then it may want a GPU).


rule depth:
    input:
        objects_json=LAYOUT.pattern("detect_json"),
        camera_json=LAYOUT.pattern("camera_json"),
        motion_raw=LAYOUT.pattern("motion_raw"),
        segment_json=LAYOUT.pattern("segment_json"),
    output:
        depth_npz=LAYOUT.pattern("depth_npz"),
        depth_png=report(LAYOUT.pattern("depth_png"), category="depth"),
    params:
        cfg=stage_config("depth_backend", "depth_model", "depth_person_probe"),
    resources:
        # a GPU only for the GPU backend; nothing at all otherwise (sbatch gets no --gpus=0)
        **({"gpu": 1} if config["depth_backend"] == "onnx" else {}),
    log:
        log_path("depth"),
    benchmark:
        benchmark_path("depth")
    run:
        from pipeline.logging import stage_log
        from stages import depth

        with stage_log("depth", log[0]) as logger:
            depth.run(os.path.dirname(input.objects_json), input.camera_json, input.motion_raw,
                      os.path.dirname(output.depth_npz), params.cfg, log=logger,
                      segment_dir=os.path.dirname(input.segment_json))
