"""The SceneMI network and its use: the denoiser (``nn``), the diffusion schedule, training, the
sampler (``inbetween``) with its validation on held-out keys (``keyval``) and its post-processes (``seams``,
``footlock``, ``floor``), checkpoints, checkpoint selection (``select``) and the model CLI."""
