"""Stage ``detect``: the objects of the background plate (boxes, labels, masks) and the floor.

Learned detectors (:mod:`stages.detect.learned`: two shipped ONNX models run with onnxruntime)
and class-agnostic regions of the plate (:mod:`stages.detect.regions`) are merged into
``detect/objects.json``.
"""
