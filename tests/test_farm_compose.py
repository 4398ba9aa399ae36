"""docker-compose.yml and the Dockerfile, validated: ``docker compose config`` and
``podman-compose config`` where they exist, and everywhere a structural check of the
parsed file (services, health checks, volumes, commands, replicas, token). The commands
compose runs are parsed by racebound's own parser and must be the ones the farm tests
run. The containers themselves run in CI: ``.ci/farm`` (docs/farm.md)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from analysis.cli import build_parser
from analysis.farm.topology import Farm
from test_farm import FARM_CAMPAIGN

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return dict(yaml.safe_load((ROOT / "docker-compose.yml").read_text()))


def _has_compose() -> bool:
    try:
        return subprocess.run(["docker", "compose", "version"], capture_output=True,
                              timeout=20, check=False).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not _has_compose(), reason="no docker compose here; the structural "
                                                "checks below still run")
def test_docker_compose_config_accepts_the_file() -> None:
    done = subprocess.run(["docker", "compose", "-f", str(ROOT / "docker-compose.yml"),
                           "config", "--quiet"], capture_output=True, text=True, timeout=60,
                          check=False)
    assert done.returncode == 0, done.stderr


def _podman_compose() -> str | None:
    """podman-compose on PATH, or the one .ci/farm installs in its cache."""
    cache = os.environ.get("RACEBOUND_FARM_CACHE", "/var/cache/racebound-farm")
    found = shutil.which("podman-compose") or str(Path(cache) / "tools/bin/podman-compose")
    return found if Path(found).is_file() and shutil.which("podman") else None


@pytest.mark.skipif(_podman_compose() is None, reason="no podman-compose here; .ci/farm "
                                                      "installs it")
def test_podman_compose_reads_four_replicas_and_the_token(tmp_path: Path) -> None:
    """podman-compose's own reading of the file: four server replicas without --scale
    (it reads deploy.replicas only with mode: replicated), and the same default token
    on servers and campaign."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RACEBOUND_")}
    done = subprocess.run([str(_podman_compose()), "-f", str(ROOT / "docker-compose.yml"),
                           "config"], capture_output=True, text=True, timeout=60,
                          check=False, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    seen = yaml.safe_load(done.stdout)
    server, campaign = seen["services"]["server"], seen["services"]["campaign"]
    assert server["deploy"] == {"mode": "replicated", "replicas": 4}
    token = server["environment"]["RACEBOUND_TOKEN"]
    assert token and campaign["environment"]["RACEBOUND_TOKEN"] == token
    assert campaign["environment"]["RACEBOUND_EXPECT_SERVERS"] == "4"
    assert "/results/campaign" in campaign["command"]


def test_store_is_postgres_with_a_named_volume_and_pg_isready(compose: dict[str, Any]) -> None:
    store = compose["services"]["store"]
    assert store["image"].startswith("postgres:")
    (mount,) = store["volumes"]
    volume, target = mount.split(":")[:2]
    assert target == "/var/lib/postgresql/data" and volume in compose["volumes"]
    assert "pg_isready" in " ".join(store["healthcheck"]["test"])


def test_server_scales_without_host_ports_and_checks_healthz_with_python(
        compose: dict[str, Any]) -> None:
    server = compose["services"]["server"]
    assert "ports" not in server, "published ports break --scale server=N"
    assert server["build"] == "." and isinstance(server["deploy"]["replicas"], int)
    assert server["deploy"]["replicas"] >= 2
    # docker compose's default mode, written out: podman-compose ignores replicas without it
    assert server["deploy"]["mode"] == "replicated"
    check = server["healthcheck"]["test"]
    assert check[:2] == ["CMD", "python"] and "/healthz" in check[-1]
    assert "curl" not in " ".join(check)  # python:3.11-slim has no curl
    args = build_parser("serve").parse_args(server["command"][1:])
    assert server["command"][0] == "racebound" and args.command == "serve"
    assert args.host == "0.0.0.0" and f":{args.port}/healthz" in check[-1]
    assert server["expose"] == [str(args.port)]
    assert server["environment"]["RACEBOUND_STORE"].startswith("postgresql://")
    assert "@store:5432/" in server["environment"]["RACEBOUND_STORE"]
    assert server["depends_on"]["store"]["condition"] == "service_healthy"
    # the farm starts the same subcommand with the same options (host, port, store)
    farm_argv = Farm(1, store="x.sqlite").serve_command(0)
    assert farm_argv[farm_argv.index("serve")] == args.command
    assert {a for a in server["command"] if a.startswith("--")} <= set(farm_argv)


def test_campaign_runs_the_farm_campaign_over_every_replica_into_results(
        compose: dict[str, Any]) -> None:
    campaign = compose["services"]["campaign"]
    assert campaign["depends_on"]["server"]["condition"] == "service_healthy"
    assert "./results:/results" in campaign["volumes"]
    command = campaign["command"]
    assert command[0] == "racebound" and tuple(command[1:3]) == FARM_CAMPAIGN
    args = build_parser("farm").parse_args(command[1:])
    assert str(args.run_dir).startswith("/results/")
    host, port = args.server_dns.split(":")
    server_args = build_parser("serve").parse_args(
        compose["services"]["server"]["command"][1:])
    assert host == "server" and int(port) == server_args.port


def test_servers_and_campaign_share_a_default_token(compose: dict[str, Any]) -> None:
    """``serve --host 0.0.0.0`` needs a token: compose gives servers and the campaign
    the same ``RACEBOUND_TOKEN``, with a non-empty default."""
    def default(value: str) -> str:
        match = re.fullmatch(r"\$\{RACEBOUND_TOKEN:-([^}]+)\}", value)
        assert match, value
        return match.group(1)

    server = compose["services"]["server"]["environment"]["RACEBOUND_TOKEN"]
    campaign = compose["services"]["campaign"]["environment"]["RACEBOUND_TOKEN"]
    assert default(server) == default(campaign)


def test_dockerfile_installs_what_it_tests() -> None:
    """A build stage compiles the project's wheel (its C kernels); the runtime stage
    installs the requirements first (not the project with empty package stubs, whose
    setuptools build/ directory a later install reused: every installed __init__.py was
    empty), then that wheel, and carries neither the sources nor a compiler. The smoke
    check runs outside any source tree and asserts every package comes from
    site-packages."""
    text = (ROOT / "Dockerfile").read_text()
    build, runtime = re.split(r"^FROM python:3\.11-slim", text, flags=re.M)[1:]
    assert build.startswith(" AS wheel") and "gcc" in build
    assert re.search(r"^RUN pip wheel [^\n]*--no-deps[^\n]* \.$", build, re.M)
    runs = re.findall(r"^RUN (.*?)(?<!\\)$", runtime, re.M | re.S)
    wheel = runtime.index("COPY --from=wheel")
    before = runtime[:wheel]
    assert "touch" not in before and not re.search(r"pip install [^\n]*\s\.(\s|$)", before)
    assert "tomllib" in before and "pip install -r" in before
    assert "COPY planners" not in runtime and "gcc" not in runtime
    smoke = next(r for r in runs if "sim.run_race" in r)
    assert runtime.index("pip install --no-deps /tmp/wheels/") < runtime.index(smoke)
    assert "/site-packages/" in smoke and "COST_STRUCTURES" in smoke
    workdirs = re.findall(r"^WORKDIR (\S+)$", runtime[:runtime.index(smoke)], re.M)
    assert workdirs[-1] == "/"


def test_dockerfile_builds_a_slim_non_root_image_that_serves(compose: dict[str, Any]) -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    assert re.search(r"^RUN pip install", text, re.M)
    user = re.findall(r"^USER (\S+)$", text, re.M)
    assert user and user[-1] not in ("root", "0")
    assert re.search(r"^HEALTHCHECK .*\n?.*healthz", text, re.M)
    assert 'CMD ["racebound", "serve"]' in text
    for package in ("planners", "sim", "server", "sembas_client", "analysis"):
        assert f"COPY {package} {package}" in text


def test_every_compose_variable_is_documented(compose: dict[str, Any]) -> None:
    used = set(re.findall(r"\$\{([A-Z_]+)", (ROOT / "docker-compose.yml").read_text()))
    docs = (ROOT / "docs" / "farm.md").read_text()
    assert used and not [v for v in sorted(used) if f"`{v}`" not in docs]
    for var in ("RACEBOUND_STORE", "RACEBOUND_HOST", "RACEBOUND_PORT", "RACEBOUND_WORKERS"):
        assert f"`{var}`" in docs


def test_ci_runs_the_container_farm_last() -> None:
    """``.ci/run`` ends with ``.ci/farm``, an executable bash script that parses, runs
    the compose file with podman-compose and checks the run with ``farm check``."""
    farm = ROOT / ".ci" / "farm"
    assert os.access(farm, os.X_OK)
    assert subprocess.run(["bash", "-n", str(farm)], capture_output=True, timeout=30,
                          check=False).returncode == 0
    commands = [line for line in (ROOT / ".ci" / "run").read_text().splitlines()
                if line.strip() and not line.lstrip().startswith("#")]
    assert commands[-1].strip() == ".ci/farm"
    text = farm.read_text()
    assert "racebound farm check" in text and "--scale" in text and "down -v" in text
