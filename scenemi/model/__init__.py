"""The SceneMI network and its use: the denoiser (``nn``), the diffusion schedule, training, the
sampler (``inbetween``) with its post-processes (``seams``, ``footlock``), checkpoints and the model CLI."""
