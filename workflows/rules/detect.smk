# Checkpoint `detect`: the objects of the room in the picture -> <results>/<video>/detect/
#   objects.json (label, score, box, mask per object), masks/objNN.png, floor.png, overlay.jpg.
# Class-agnostic regions standing on the floor (grown from the raw motion's foot contacts) merged
# with the shipped learned detectors (config `detectors`). A checkpoint: how many objects there
# are is known only after it, and the objects rule reads their masks.


checkpoint detect:
    input:
        segment_json=LAYOUT.pattern("segment_json"),
        camera_json=LAYOUT.pattern("camera_json"),
        motion_raw=LAYOUT.pattern("motion_raw"),
    output:
        objects_json=LAYOUT.pattern("detect_json"),
    params:
        cfg=stage_config("detectors", "detector_thresholds"),
        frames_dir=lambda wc: LAYOUT.frames_dir(wc.video),
    log:
        log_path("detect"),
    benchmark:
        benchmark_path("detect")
    run:
        from pipeline.logging import stage_log
        from stages.detect import stage as detect

        with stage_log("detect", log[0]) as logger:
            detect.run(os.path.dirname(input.segment_json), input.camera_json, input.motion_raw,
                       os.path.dirname(output.objects_json), params.cfg, log=logger, frames_dir=params.frames_dir)


def detect_masks(wildcards):
    """The detect checkpoint's object masks of {video} (known once it has run)."""
    import json

    out = checkpoints.detect.get(video=wildcards.video).output.objects_json
    with open(out) as f:
        rec = json.load(f)
    return [os.path.join(os.path.dirname(out), o["mask"]) for o in rec["objects"]]
