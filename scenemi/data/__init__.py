"""Training data: the mocap corpus, synthetic rooms of CC0 furniture, synthetic motions, and the
renderer of sample videos with ground truth."""
