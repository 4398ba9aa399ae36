"""deploy/, the Kubernetes manifests (docs/cluster.md, "Kubernetes"): every document
validates against the Kubernetes schemas bundled with ``kubernetes-validate`` (offline:
the network is refused while validating), only built-in kinds (no operator custom
resources), and the pieces fit together: selectors match their pods, Services reach
named container ports, the commands are the ones racebound and Dask parse and the
compose cluster topology runs, the DSN and scheduler addresses name the Services."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
#: The oldest Kubernetes the manifests are written for, and the newest schemas bundled.
K8S_VERSIONS = ("1.28.0", kubernetes_validate.utils.latest_version())
#: Built-in API groups only: anything else would be an operator's custom resource.
BUILT_IN = {"v1", "apps/v1", "networking.k8s.io/v1"}
PART_OF = {"app.kubernetes.io/part-of": "racebound"}


def _documents() -> list[tuple[str, dict[str, Any]]]:
    docs = []
    for path in sorted(DEPLOY.glob("*.yaml")):
        docs += [(path.name, d) for d in yaml.safe_load_all(path.read_text()) if d]
    return docs


DOCS = _documents()


def _one(kind: str, name: str) -> dict[str, Any]:
    (found,) = [d for _, d in DOCS if d["kind"] == kind and d["metadata"]["name"] == name]
    return found


def _container(deployment: str) -> dict[str, Any]:
    (container,) = _one("Deployment", deployment)["spec"]["template"]["spec"]["containers"]
    return dict(container)


@pytest.fixture
def no_network(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any connection attempt fails: the schemas must come from the installed package."""
    def refuse(*_args: Any, **_kwargs: Any) -> None:
        raise OSError("network access refused by the test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def test_the_manifests_are_the_expected_set() -> None:
    kinds = {(d["kind"], d["metadata"]["name"]) for _, d in DOCS}
    assert {("Deployment", n) for n in ("racebound-store", "racebound-scheduler",
                                        "racebound-worker", "racebound-gateway")} <= kinds
    assert {("Service", n) for n in ("store", "scheduler", "racebound")} <= kinds
    assert {d["apiVersion"] for _, d in DOCS} <= BUILT_IN
    for _, d in DOCS:
        assert d["metadata"]["labels"].items() >= PART_OF.items(), d["metadata"]["name"]


@pytest.mark.parametrize("version", K8S_VERSIONS)
def test_every_document_validates_strictly_offline(version: str, no_network: None) -> None:
    with pytest.raises(OSError):  # the guard is in place
        socket.create_connection(("127.0.0.1", 9))
    for filename, doc in DOCS:
        try:
            kubernetes_validate.validate(doc, version, strict=True)
        except kubernetes_validate.ValidationError as exc:
            pytest.fail(f"{filename}: {doc['kind']}/{doc['metadata']['name']} against "
                        f"{version}: {exc.message} at {list(exc.path)}")


@pytest.mark.parametrize("break_it", [
    lambda d: d["spec"].__setitem__("replicas", "four"),  # wrong type
    lambda d: d["spec"]["template"]["spec"]["containers"][0].__setitem__("comand", ["x"]),
    lambda d: d["spec"].pop("selector"),  # required
])
def test_the_validation_rejects_a_broken_deployment(break_it: Any, no_network: None) -> None:
    doc = yaml.safe_load(yaml.safe_dump(_one("Deployment", "racebound-worker")))
    break_it(doc)
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(doc, K8S_VERSIONS[0], strict=True)


def test_selectors_match_their_pods_and_services_reach_named_ports() -> None:
    deployments = [d for _, d in DOCS if d["kind"] == "Deployment"]
    for d in deployments:
        labels = d["spec"]["template"]["metadata"]["labels"]
        assert d["spec"]["selector"]["matchLabels"].items() <= labels.items()
    for _, svc in ((f, d) for f, d in DOCS if d["kind"] == "Service"):
        selector = svc["spec"]["selector"]
        (target,) = [d for d in deployments
                     if selector.items() <= d["spec"]["template"]["metadata"]["labels"].items()]
        named = {p["name"]: p["containerPort"]
                 for c in target["spec"]["template"]["spec"]["containers"]
                 for p in c.get("ports", [])}
        for port in svc["spec"]["ports"]:
            assert named[port["targetPort"]] == port["port"], svc["metadata"]["name"]


def test_every_secret_and_claim_a_pod_names_exists() -> None:
    secrets = {d["metadata"]["name"]: d for _, d in DOCS if d["kind"] == "Secret"}
    claims = {d["metadata"]["name"] for _, d in DOCS if d["kind"] == "PersistentVolumeClaim"}
    for _, d in DOCS:
        if d["kind"] != "Deployment":
            continue
        pod = d["spec"]["template"]["spec"]
        for c in pod["containers"]:
            for ref in c.get("envFrom", []):
                assert ref["secretRef"]["name"] in secrets
            for env in c.get("env", []):
                key = env.get("valueFrom", {}).get("secretKeyRef")
                if key:
                    assert key["key"] in secrets[key["name"]]["stringData"], env["name"]
        for volume in pod.get("volumes", []):
            assert volume["persistentVolumeClaim"]["claimName"] in claims


def test_the_gateway_serves_on_the_cluster_with_the_store_service() -> None:
    from racebound.analysis.cli import build_parser
    from racebound.server.store_url import parse_store_url

    gateway = _container("racebound-gateway")
    assert gateway["command"][0] == "racebound"
    args = build_parser("serve").parse_args(gateway["command"][1:])
    assert args.command == "serve" and args.host == "0.0.0.0"
    scheduler = _one("Service", "scheduler")["spec"]["ports"][0]["port"]
    assert args.cluster.text == f"tcp://scheduler:{scheduler}" and args.insecure
    assert gateway["ports"][0]["containerPort"] == args.port
    assert gateway["readinessProbe"]["httpGet"]["path"] == "/healthz"
    store = _one("Secret", "racebound-store")["stringData"]
    dsn = store["RACEBOUND_STORE"]
    assert parse_store_url(dsn).backend == "postgresql"
    assert dsn == (f"postgresql://{store['POSTGRES_USER']}:{store['POSTGRES_PASSWORD']}"
                   f"@store:5432/{store['POSTGRES_DB']}")
    env = {e["name"] for e in gateway["env"]}
    assert {"RACEBOUND_STORE", "RACEBOUND_TOKEN"} <= env  # 0.0.0.0 needs a token


def test_pods_of_the_app_image_run_as_its_unprivileged_user() -> None:
    for name in ("racebound-scheduler", "racebound-worker", "racebound-gateway"):
        pod = _one("Deployment", name)["spec"]["template"]["spec"]
        # numeric: the kubelet cannot check runAsNonRoot against the image's named USER
        assert pod["securityContext"] == {"runAsNonRoot": True, "runAsUser": 10001,
                                          "runAsGroup": 10001}


def test_workers_are_one_slot_each_with_a_cpu_and_a_memory_limit() -> None:
    worker = _container("racebound-worker")
    command = worker["command"]
    scheduler = _one("Service", "scheduler")["spec"]["ports"][0]["port"]
    assert command[:3] == ["dask", "worker", f"tcp://scheduler:{scheduler}"]
    assert command[command.index("--nthreads") + 1] == "1"
    assert worker["resources"]["requests"]["cpu"] == "1"
    limit = worker["resources"]["limits"]["memory"]
    assert command[command.index("--memory-limit") + 1] == limit + "B"  # 2Gi == 2GiB


def test_docs_name_every_manifest() -> None:
    docs = (ROOT / "docs" / "cluster.md").read_text()
    section = docs[docs.index("## Kubernetes"):]
    for path in sorted(DEPLOY.glob("*.yaml")):
        assert f"`deploy/{path.name}`" in section, path.name
