"""docker-compose.cluster.yml, the farm's cluster topology (docs/cluster.md,
"Containers"), on top of docker-compose.yml: read by podman-compose and docker compose
where they exist; everywhere, the commands it runs are parsed by Dask's own command
line (which imports the worker preload) and by racebound's, the addresses fit
together, and the Kubernetes manifests under deploy/ run the same commands. The
containers themselves run in CI: ``.ci/farm``, run C."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from distributed.cli import dask_scheduler, dask_worker

from racebound.analysis.cli import build_parser
from test_farm_compose import _has_compose, _podman_compose

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
FILES = (ROOT / "docker-compose.yml", ROOT / "docker-compose.cluster.yml")
PRELOAD = "racebound.server.runners.dask_preload"


@pytest.fixture(scope="module")
def cluster() -> dict[str, Any]:
    return dict(yaml.safe_load(FILES[1].read_text()))


def _dask(command: list[str]) -> dict[str, Any]:
    """The parameters Dask's own CLI reads from ``dask scheduler|worker ...`` (its
    ``--preload`` check imports the module)."""
    assert command[0] == "dask"
    main = {"scheduler": dask_scheduler.main, "worker": dask_worker.main}[command[1]]
    with main.make_context(f"dask {command[1]}", list(command[2:])) as ctx:
        return dict(ctx.params)


def _scheduler_address(cluster: dict[str, Any]) -> str:
    params = _dask(cluster["services"]["scheduler"]["command"])
    assert params["host"] == "0.0.0.0" and str(params["port"]) in \
        cluster["services"]["scheduler"]["expose"]
    return f"tcp://scheduler:{params['port']}"


def test_workers_run_dask_worker_with_the_preload_one_thread_each(
        cluster: dict[str, Any]) -> None:
    worker = cluster["services"]["worker"]
    params = _dask(worker["command"])
    assert params["scheduler"] == _scheduler_address(cluster)
    assert params["nthreads"] == 1 and params["preload"] == (PRELOAD,)
    assert worker["image"] == "racebound:latest"
    assert worker["depends_on"]["scheduler"]["condition"] == "service_healthy"
    # podman-compose reads replicas only with mode: replicated (docs/farm.md)
    assert worker["deploy"] == {"mode": "replicated", "replicas": 2}
    assert worker["restart"] == "unless-stopped"


def test_the_server_becomes_one_gateway_on_the_scheduler(cluster: dict[str, Any]) -> None:
    server = cluster["services"]["server"]
    args = build_parser("serve").parse_args(server["command"][1:])
    assert server["command"][0] == "racebound" and args.command == "serve"
    assert args.cluster.text == _scheduler_address(cluster)
    assert args.insecure  # tcp:// beyond loopback
    farm = dict(yaml.safe_load(FILES[0].read_text()))["services"]["server"]
    farm_args = build_parser("serve").parse_args(farm["command"][1:])
    assert (args.host, args.port) == (farm_args.host, farm_args.port)  # /healthz, campaign
    assert server["deploy"] == {"replicas": 1}
    assert cluster["services"]["campaign"]["environment"]["RACEBOUND_EXPECT_SERVERS"] \
        .endswith(":-1}")
    assert set(cluster["services"]) == {"scheduler", "worker", "server", "campaign"}


def test_kubernetes_runs_the_same_commands(cluster: dict[str, Any]) -> None:
    manifests = {d["metadata"]["name"]: d for path in sorted((ROOT / "deploy").glob("*.yaml"))
                 for d in yaml.safe_load_all(path.read_text())
                 if d and d["kind"] == "Deployment"}

    def command(name: str) -> list[str]:
        (c,) = manifests[name]["spec"]["template"]["spec"]["containers"]
        return list(c["command"])

    services = cluster["services"]
    assert command("racebound-scheduler") == services["scheduler"]["command"]
    assert command("racebound-gateway") == services["server"]["command"]
    # the pods add a memory limit matching theirs; compose workers share the host's
    k8s_worker = command("racebound-worker")
    at = k8s_worker.index("--memory-limit")
    assert k8s_worker[:at] + k8s_worker[at + 2:] == services["worker"]["command"]
    assert _dask(k8s_worker)["preload"] == (PRELOAD,)


def test_the_app_image_installs_dask() -> None:
    """The scheduler and worker services run ``dask`` from the app image, whose
    Dockerfile installs exactly pyproject's ``dependencies`` (not its extras)."""
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    names = {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower() for d in deps}
    assert {"dask", "distributed"} <= names
    assert "['project']['dependencies']" in (ROOT / "Dockerfile").read_text()


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items()
            if not k.startswith("RACEBOUND_") and k != "COMPOSE_FILE"}


@pytest.mark.skipif(_podman_compose() is None, reason="no podman-compose here; .ci/farm "
                                                      "installs it")
def test_podman_compose_merges_the_two_files(tmp_path: Path) -> None:
    done = subprocess.run([str(_podman_compose()), "-f", str(FILES[0]), "-f", str(FILES[1]),
                           "config"], capture_output=True, text=True, timeout=60,
                          check=False, env=_clean_env(), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    seen = yaml.safe_load(done.stdout)["services"]
    assert set(seen) == {"store", "scheduler", "worker", "server", "campaign"}
    server = seen["server"]
    assert server["deploy"] == {"mode": "replicated", "replicas": 1}
    assert "--cluster" in server["command"] and "--workers" not in server["command"]
    # the farm's settings stay: store DSN, token, health check, restart policy
    assert server["environment"]["RACEBOUND_STORE"].startswith("postgresql://")
    assert server["environment"]["RACEBOUND_TOKEN"] == \
        seen["campaign"]["environment"]["RACEBOUND_TOKEN"]
    assert set(server["depends_on"]) == {"store", "scheduler"}
    assert "/healthz" in server["healthcheck"]["test"][-1]
    assert seen["worker"]["deploy"] == {"mode": "replicated", "replicas": 2}
    assert seen["campaign"]["environment"]["RACEBOUND_EXPECT_SERVERS"] == "1"


@pytest.mark.skipif(_podman_compose() is None, reason="no podman-compose here")
def test_plain_compose_up_is_still_todays_farm(tmp_path: Path) -> None:
    done = subprocess.run([str(_podman_compose()), "-f", str(FILES[0]), "config"],
                          capture_output=True, text=True, timeout=60, check=False,
                          env=_clean_env(), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    seen = yaml.safe_load(done.stdout)["services"]
    assert set(seen) == {"store", "server", "campaign"}
    assert "--cluster" not in seen["server"]["command"]


@pytest.mark.skipif(not _has_compose(), reason="no docker compose here")
def test_docker_compose_config_accepts_both_files() -> None:
    done = subprocess.run(["docker", "compose", "-f", str(FILES[0]), "-f", str(FILES[1]),
                           "config", "--quiet"], capture_output=True, text=True, timeout=60,
                          check=False, env=_clean_env())
    assert done.returncode == 0, done.stderr


def test_ci_farm_runs_the_cluster_topology_and_kills_a_worker() -> None:
    """``.ci/farm`` run C: both compose files, N worker replicas, a kill -9, the same
    checks as the other runs plus the gateway's record of the races the kill lost."""
    text = (ROOT / ".ci" / "farm").read_text()
    assert 'compose -f "$ROOT/docker-compose.cluster.yml" up' in text
    assert '--scale "worker=$WORKERS"' in text and "kill -9" in text
    run_c = text[text.index("cluster_run() {"):]
    run_c = run_c[:run_c.index("\n}\n")]
    assert "check_run" in run_c and "HAVING count(*) > 1" in run_c
    assert "kill -STOP" in run_c and '"cluster_call_lost"' in run_c
    assert '"cluster_stream_open"' in run_c
    assert "cluster_run farm-c" in text
