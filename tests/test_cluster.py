"""Cluster execution: the workflow through Snakemake's generic cluster executor with a local
submit script (each job its own `snakemake` process, as on a cluster node), and the GPU
resources the rules and the profiles give each job."""
from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.paths import Layout
from test_workflow import make_video

REPO = Path(__file__).resolve().parents[1]
SNAKEFILE = REPO / "workflows" / "Snakefile"
PROFILES = REPO / "workflows" / "profiles"
#: The rules that ask for a GPU with the default config (DESIGN: "GPU stages ... declare
#: resources: gpu=1", as they need: depth and objects only with their GPU backends, hmr's
#: MediaPipe runs on the CPU).
GPU_RULES = {"refine"}
OPTIONAL_GPU_RULES = set()

# The "cluster": records rule and gpu of each job, then runs the job script in the background
# (as a scheduler would, detached from the submitter) and prints a job id.
SUBMIT = """#!/bin/bash
rule="$1"; gpu="$2"; jobscript="$3"
echo "$rule gpu=$gpu" >> "{log}"
bash "$jobscript" > "$jobscript.out" 2>&1 &
echo "local-$!"
"""


def _snakemake(workdir: Path, *args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "snakemake", "-s", str(SNAKEFILE), "--directory", str(workdir), *args,
           "--config", f"videos={workdir / 'videos'}", f"results={workdir / 'results'}"]
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "OMP_NUM_THREADS": "1"}
    env.pop("SNAKEMAKE_PROFILE", None)  # a user's global profile must not leak into the test
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture
def workdir(tmp_path):
    (tmp_path / "videos").mkdir()
    make_video(tmp_path / "videos" / "walk.avi", 60, 24)  # 12 frames at 30 fps, 48x32
    return tmp_path


def _dry_run_resources(p: subprocess.CompletedProcess) -> dict[str, dict[str, str]]:
    """{rule: {resource: value}} from a dry run's job listing (`rule X:` ... `resources: a=1, ...`)."""
    out, res, rule = p.stdout + p.stderr, {}, None
    for line in out.splitlines():
        m = re.match(r"^(?:rule|checkpoint|localrule) (\w+):$", line)
        if m:
            rule = m.group(1)
        elif rule and line.strip().startswith("resources:"):
            items = (kv.split("=", 1) for kv in line.split(":", 1)[1].split(", "))
            res[rule] = {k.strip(): v.strip() for k, v in items}
            rule = None
    return res


def test_workflow_runs_through_the_generic_cluster_executor(workdir):
    log = workdir / "submitted.txt"
    submit = workdir / "submit.sh"
    submit.write_text(SUBMIT.format(log=log))
    submit.chmod(submit.stat().st_mode | stat.S_IXUSR)
    lay = Layout(workdir / "results")
    targets = [lay.segment_json("walk"), lay.intrinsics_json("walk")]  # frames -> segment, intrinsics
    # The shipped profile (its default gpu=0 is what lets {resources.gpu} format for CPU rules),
    # with the local submit script in place of its qsub line.
    p = _snakemake(workdir, "--profile", str(PROFILES / "cluster-generic"), "--jobs", "2",
                   "--cluster-generic-submit-cmd", f"{submit} {{rule}} {{resources.gpu}}",
                   "--seconds-between-status-checks", "1", "--latency-wait", "5", "--retries", "0",
                   *map(str, targets))
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    for path in targets + [lay.video_json("walk"), lay.background("walk")]:
        assert path.is_file(), (path, out)
    assert "wrote" in lay.log("frames", "walk").read_text()
    submitted = sorted(log.read_text().splitlines())
    assert submitted == ["frames gpu=0", "intrinsics gpu=0", "segment gpu=0"], out
    assert len(re.findall(r"Submitted job \d+ with external jobid 'local-\d+'", out)) == 3, out


def test_gpu_rules_ask_for_a_gpu_and_the_slurm_profile_sends_them_to_the_gpu_partition(workdir):
    # The rules as declared (no profile): gpu=1 on the GPU rules, no gpu on any other.
    p = _snakemake(workdir, "--dry-run", "--cores", "1")
    assert p.returncode == 0, p.stdout + p.stderr
    res = _dry_run_resources(p)
    assert GPU_RULES <= set(res) and {"frames", "segment", "calibrate", "assemble"} <= set(res), res
    asks = {rule for rule, r in res.items() if r.get("gpu") not in (None, "0")}
    assert GPU_RULES <= asks <= GPU_RULES | OPTIONAL_GPU_RULES, res
    assert all(res[rule]["gpu"] == "1" for rule in asks), res

    # The SLURM profile: GPU rules on the GPU partition, the others on the default (CPU) one.
    p = _snakemake(workdir, "--dry-run", "--profile", str(PROFILES / "slurm"))
    assert p.returncode == 0, p.stdout + p.stderr
    res = _dry_run_resources(p)
    for rule, r in res.items():
        want = "gpu" if rule in asks else "cpu"
        assert r.get("slurm_partition") == want, (rule, r)
        assert r.get("runtime") and r.get("mem_mb"), (rule, r)

    # What the SLURM plugin would put on sbatch's command line for those resources: --gpus=1 for
    # a GPU rule and nothing for a CPU rule, and nothing in slurm_extra the plugin forbids.
    from snakemake_executor_plugin_slurm.utils import set_gres_string
    from snakemake_executor_plugin_slurm.validation import validate_slurm_extra

    class Job:  # the two attributes those functions read
        def __init__(self, r):
            self.resources = type("Resources", (), {"get": lambda _, k, d=None: r.get(k, d),
                                                    **{k: v for k, v in r.items()}})()

    for rule, r in res.items():
        validate_slurm_extra(Job(r))
        assert set_gres_string(Job(r)).strip() == ("--gpus=1" if rule in asks else ""), (rule, r)


def test_generic_profile_picks_the_queue_from_the_gpu_resource(workdir):
    # Its submit line, as Snakemake formats it for a GPU job and a CPU job, run through a shell
    # with a qsub that prints its arguments.
    import yaml

    cfg = yaml.safe_load((PROFILES / "cluster-generic" / "config.yaml").read_text())
    assert cfg["executor"] == "cluster-generic" and cfg["default-resources"]["gpu"] == 0
    fake = workdir / "bin"
    fake.mkdir()
    (fake / "qsub").write_text('#!/bin/bash\necho "$@"\n')
    (fake / "qsub").chmod(0o755)
    for gpu, queue in ((1, "gpu"), (0, "cpu")):
        cmd = cfg["cluster-generic-submit-cmd"].format(
            rule="hmr", threads=1, resources=type("R", (), {"gpu": gpu, "mem_mb": 4000, "runtime": 60}))
        out = subprocess.run(f'{cmd} "job.sh"', shell=True, capture_output=True, text=True, check=True,
                             env={**os.environ, "PATH": f"{fake}:{os.environ['PATH']}"}).stdout
        assert out.split()[:2] == ["-q", queue], out
        assert f"ngpus={gpu}" in out and "walltime=3600" in out and out.split()[-1] == "job.sh", out
