# Snakemake 9 profile: every job of the workflow as its own SLURM job
# (snakemake-executor-plugin-slurm, pinned in pyproject.toml). See docs/cluster.md.
#
#   snakemake -s workflows/Snakefile --profile workflows/profiles/slurm \
#       --config videos=path/to/videos results=path/to/results
#
# PLACEHOLDERS: the partition names `cpu` and `gpu` (and the commented account) are examples:
# replace them with your cluster's (`sinfo -s` lists the partitions) before the first run.
#
# GPU rules (hmr, depth, objects, refine) declare `resources: gpu=1` in workflows/rules/; the
# plugin turns that into `sbatch --gpus=1`. Do not also set `gres: gpu:1` or put --gres/--gpus
# in slurm_extra: the plugin rejects both (gpu and gres are mutually exclusive).

executor: slurm              # submit with sbatch, poll with sacct/squeue
jobs: 100                    # at most this many jobs queued or running at once
latency-wait: 60             # seconds to wait for outputs to show up on a shared file system
retries: 1                   # resubmit a failed job once (node failures, preemption)
keep-going: true             # a failed video does not stop the other videos
rerun-incomplete: true       # redo outputs left half-written by a killed job
use-conda: false             # the environment is the project's .venv / conda env, not per rule

default-resources:           # every job, unless set-resources below says otherwise
  slurm_partition: cpu       # PLACEHOLDER: your CPU partition
  # slurm_account: my_account  # PLACEHOLDER: uncomment where the cluster wants an account
  runtime: 60                # wall-clock limit, minutes (sbatch -t)
  mem_mb: 4000               # memory per job, MB (sbatch --mem)

set-resources:               # per rule: the GPU stages go to the GPU partition
  # hmr (MediaPipe), depth (geometric) and objects (catalogue) run on the CPU with their default
  # backends; depth and objects ask for gpu=1 only with depth_backend: onnx / objects_backend:
  # external. Uncomment their blocks when you switch those backends on:
  # hmr:
  #   slurm_partition: gpu     # PLACEHOLDER: your GPU partition
  #   cpus_per_gpu: 4          # sbatch --cpus-per-gpu (decoding frames, IK)
  #   mem_mb: 16000
  #   runtime: 120
  #   # gpu_model: a100        # optional: sbatch --gpus=a100:1 (a model your cluster names)
  #   # slurm_extra: "'--mail-type=FAIL'"  # other sbatch flags; the nested quotes keep it a string
  # depth:
  #   slurm_partition: gpu
  #   cpus_per_gpu: 4
  #   mem_mb: 16000
  #   runtime: 60
  # objects:
  #   slurm_partition: gpu
  #   cpus_per_gpu: 4
  #   mem_mb: 16000
  #   runtime: 120
  refine:                    # SceneMI diffusion: always gpu=1
    slurm_partition: gpu
    cpus_per_gpu: 4
    mem_mb: 32000
    runtime: 240
