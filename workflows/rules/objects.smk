# Rule `objects`: a mesh per detected object, placed in the world -> <results>/<video>/objects/
#   objects.json (per object: label, source, catalogue id, pose, size, mask IoU), objNN.ply (object
#   frame), overlay.jpg (each placed mesh's outline over the background plate).
# Catalogue retrieval and alignment by silhouette (config `furniture`, default the shipped CC0
# catalogue), extrusion of the other labels, supports under sitting or lying; or an external
# image-to-3D command (`objects_backend: external`), which then asks for a GPU.


rule objects:
    input:
        objects_json=LAYOUT.pattern("detect_json"),
        masks=detect_masks,
        depth_npz=LAYOUT.pattern("depth_npz"),
        camera_json=LAYOUT.pattern("camera_json"),
        motion_raw=LAYOUT.pattern("motion_raw"),
        segment_json=LAYOUT.pattern("segment_json"),
    output:
        objects_json=LAYOUT.pattern("objects_json"),
    params:
        cfg=stage_config("furniture", "objects_backend", "objects_external_command", "objects_external_timeout_s",
                         "objects_support", "objects_walls"),
    resources:
        # a GPU only for the GPU backend; nothing at all otherwise (sbatch gets no --gpus=0)
        **({"gpu": 1} if config["objects_backend"] == "external" else {}),
    log:
        log_path("objects"),
    benchmark:
        benchmark_path("objects")
    run:
        from pipeline.logging import stage_log
        from stages import objects

        with stage_log("objects", log[0]) as logger:
            objects.run(os.path.dirname(input.objects_json), input.depth_npz, input.camera_json, input.motion_raw,
                        os.path.dirname(output.objects_json), params.cfg, log=logger,
                        background=os.path.join(os.path.dirname(input.segment_json), "background.jpg"))
