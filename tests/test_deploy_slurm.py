"""deploy/slurm/jobqueue.yaml, racebound's dask-jobqueue settings for SLURM
(docs/cluster.md, "SLURM"), read the way Dask reads a config directory. No SLURM here:
``SLURMCluster(...).job_script()`` writes the batch script, whose resources are checked,
and the script itself (its ``#SBATCH`` lines are comments to bash) is run as a real
process: it starts a Dask worker with racebound preloaded that joins the cluster's
scheduler (on loopback) with one thread."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import dask.config
import dask_jobqueue
import pytest
from dask_jobqueue import SLURMCluster
from distributed import Client

from racebound.server.runners.dask_preload import identity

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "deploy" / "slurm"
#: Where these tests' scheduler listens: loopback only, no dashboard.
LOOPBACK = {"host": "127.0.0.1", "dashboard": False}


@pytest.fixture
def racebound_jobqueue() -> Iterator[None]:
    """Dask's configuration as with ``DASK_CONFIG=deploy/slurm``: Dask's own loader
    (:func:`dask.config.collect`) reads the directory, merged over the defaults."""
    ours = dask.config.collect(paths=[str(CONFIG_DIR)], env={})
    assert ours["jobqueue"]["slurm"], "deploy/slurm has no jobqueue.slurm section"
    with dask.config.set(dask.config.merge(dask.config.config, ours)):
        yield


def _worker_line(script: str) -> list[str]:
    (line,) = [ln for ln in script.splitlines() if "distributed.cli.dask_worker" in ln]
    return line.split()


def test_dask_jobqueue_is_the_pinned_release() -> None:
    assert dask_jobqueue.__version__.startswith("0.9.")


def test_the_job_script_starts_racebound_workers_with_sane_resources(
        racebound_jobqueue: None) -> None:
    with SLURMCluster(scheduler_options=LOOPBACK, queue="compute", account="proj") as cluster:
        script = cluster.job_script()
        address = cluster.scheduler_address
    directives = dict(re.findall(r"^#SBATCH (\S+?)[ =](\S+)$", script, re.M))
    assert directives["-J"] == "racebound-worker"
    assert directives["-p"] == "compute" and directives["-A"] == "proj"
    assert directives["-n"] == "1" and directives["--cpus-per-task"] == "8"
    assert directives["--mem"] == "16G" and directives["-t"] == "04:00:00"
    argv = _worker_line(script)
    assert argv[:3] == [sys.executable, "-m", "distributed.cli.dask_worker"]
    assert argv[3] == address
    option = {a: argv[i + 1] for i, a in enumerate(argv) if a.startswith("--")
              and i + 1 < len(argv) and not argv[i + 1].startswith("--")}
    # one race slot per worker process, a slot per core, memory split over them
    assert option["--nthreads"] == "1" and option["--nworkers"] == "8"
    assert option["--memory-limit"] == "2.00GiB"
    assert option["--preload"] == "racebound.server.runners.dask_preload"
    assert option["--death-timeout"] == "120" and "--nanny" in argv


def test_arguments_override_the_file(racebound_jobqueue: None) -> None:
    with SLURMCluster(scheduler_options=LOOPBACK, cores=32, processes=32, memory="64GiB",
                      walltime="12:00:00") as cluster:
        script = cluster.job_script()
    argv = _worker_line(script)
    assert "#SBATCH --cpus-per-task=32" in script and "#SBATCH -t 12:00:00" in script
    assert argv[argv.index("--nworkers") + 1] == "32"
    assert argv[argv.index("--preload") + 1] == "racebound.server.runners.dask_preload"


def _stop(job: subprocess.Popen[str]) -> None:
    """SIGTERM the job's process group (bash, the nanny, the worker, its race process),
    SIGKILL after 30 s."""
    for sig, wait_s in ((signal.SIGTERM, 30.0), (signal.SIGKILL, None)):
        try:
            os.killpg(job.pid, sig)
        except ProcessLookupError:
            break
        try:
            job.wait(wait_s)
            break
        except subprocess.TimeoutExpired:
            continue
    job.wait()


def test_the_job_script_runs_a_preloaded_worker_that_joins(racebound_jobqueue: None,
                                                           tmp_path: Path) -> None:
    """The generated script, run by bash as a SLURM node would (one core, one worker
    process): its worker joins the scheduler, with one thread and racebound's race
    process warmed by the preload."""
    with SLURMCluster(scheduler_options=LOOPBACK, cores=1, processes=1, memory="2GiB",
                      local_directory=str(tmp_path)) as cluster:
        (tmp_path / "job.sh").write_text(cluster.job_script())
        job = subprocess.Popen(["bash", str(tmp_path / "job.sh")], cwd=tmp_path,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
        try:
            with Client(cluster, timeout=30) as client:
                for _ in range(60):  # up to 120 s; at once if the job ends
                    try:
                        client.wait_for_workers(1, timeout=2)
                        break
                    except TimeoutError:
                        if job.poll() is not None:
                            pytest.fail(f"the job ended ({job.returncode}) with no worker "
                                        f"joined: {job.communicate()[1][-3000:]}")
                else:
                    pytest.fail("no worker joined in 120 s")
                (info,) = client.scheduler_info()["workers"].values()
                assert info["nthreads"] == 1
                (seen,) = client.run(identity).values()
        finally:
            _stop(job)
    assert seen is not None, "the worker runs without racebound's preload"
    from racebound import sim

    assert seen["version"] == sim.__version__ and len(seen["race_pids"]) == 1


def test_the_documented_job_script_is_the_generated_one(racebound_jobqueue: None) -> None:
    """docs/cluster.md shows the script for queue ``compute``, account ``my-project``:
    the same directives and worker options as SLURMCluster writes (paths and the
    scheduler's address aside)."""
    docs = (ROOT / "docs" / "cluster.md").read_text()
    section = docs[docs.index("## SLURM"):docs.index("## Kubernetes")]
    shown = next(block for block in re.findall(r"```sh\n(.*?)```", section, re.S)
                 if "#SBATCH" in block)
    with SLURMCluster(scheduler_options=LOOPBACK, queue="compute",
                      account="my-project") as cluster:
        generated = cluster.job_script()

    def shape(script: str) -> tuple[list[str], list[str]]:
        directives = re.findall(r"^#SBATCH .*$", script, re.M)
        argv = _worker_line(script)
        return directives, [a for a in argv[2:] if "://" not in a]

    assert shape(shown) == shape(generated)
