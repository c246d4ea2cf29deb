# Snakemake 9 profile for schedulers without their own plugin (PBS/Torque, LSF, SGE, ...), through
# snakemake-executor-plugin-cluster-generic (pinned in pyproject.toml). See docs/cluster.md.
#
#   snakemake -s workflows/Snakefile --profile workflows/profiles/cluster-generic \
#       --config videos=path/to/videos results=path/to/results
#
# TEMPLATE: the submit command below is written for PBS (qsub); the queue names `cpu` and `gpu` are
# placeholders for your cluster's. Snakemake fills {rule}, {threads}, {resources.*} per job and
# appends the job script; the command must print the job id on its first line.
# GPU rules (hmr, depth, objects, refine) declare `resources: gpu=1`; every other rule gets the
# default gpu=0 below, which {resources.gpu} needs (a rule without it would fail to format).

executor: cluster-generic
jobs: 100                    # at most this many jobs queued or running at once
latency-wait: 60             # seconds to wait for outputs to show up on a shared file system
retries: 1                   # resubmit a failed job once
keep-going: true             # a failed video does not stop the other videos
rerun-incomplete: true       # redo outputs left half-written by a killed job
use-conda: false             # the environment is the project's .venv / conda env, not per rule

default-resources:
  gpu: 0                     # CPU rules; the GPU rules' own gpu=1 wins
  runtime: 60                # wall-clock limit, minutes
  mem_mb: 4000               # memory per job, MB

# The queue from {resources.gpu}: `gpu` where the job wants a GPU, else `cpu` (PLACEHOLDERS).
# PBS Pro/Torque below (walltime in seconds). Other schedulers, the same idea:
#   LSF: bsub -q $([ {resources.gpu} -gt 0 ] && echo gpu || echo cpu) -n {threads} -M {resources.mem_mb}
#        -W {resources.runtime} -gpu "num={resources.gpu}" -J smk.{rule} <
#        (the trailing `<`: bsub reads the job script, which Snakemake appends, from stdin)
#   SGE: qsub -terse -q $([ {resources.gpu} -gt 0 ] && echo gpu.q || echo all.q) -pe smp {threads}
#        -l h_vmem={resources.mem_mb}M,h_rt=$(( {resources.runtime} * 60 )),gpu={resources.gpu} -N smk.{rule}
cluster-generic-submit-cmd: >-
  qsub -q $([ {resources.gpu} -gt 0 ] && echo gpu || echo cpu)
  -l select=1:ncpus={threads}:mem={resources.mem_mb}mb:ngpus={resources.gpu}
  -l walltime=$(( {resources.runtime} * 60 ))
  -N smk.{rule} -j oe

# Without a status command Snakemake waits for marker files the job script writes when it ends, so
# a job the scheduler kills (walltime, memory) is never seen to fail. Where that matters, give a
# command that takes a job id and prints one line, running, success or failed (for PBS: from
# `qstat -x -f ID`'s job_state and Exit_status), and one that cancels jobs on Ctrl-C:
# cluster-generic-status-cmd: /absolute/path/to/status.sh
# cluster-generic-cancel-cmd: qdel
