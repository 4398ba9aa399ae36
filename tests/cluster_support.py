"""A real Dask cluster for the tests: a ``dask scheduler`` and ``dask worker``
subprocesses (with racebound's preload) on loopback, and what the tests ask of them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

PRELOAD = "racebound.server.runners.dask_preload"


class Cluster:
    """``with Cluster(tmp_path, workers=2) as c: c.address`` — a scheduler and ``workers``
    worker processes (each under its nanny, which restarts it if it dies)."""

    def __init__(self, folder: Path, workers: int = 2, preloads: tuple[str, ...] = (PRELOAD,),
                 env: dict[str, str] | None = None, tls: tuple[str, str, str] | None = None
                 ) -> None:
        """``tls``: (CA file, certificate, key) the scheduler, the workers and the
        tests' own client use (``tls://``); None: ``tcp://``."""
        self.folder, self.count, self.preloads = folder, workers, preloads
        self.env = {**os.environ, **(env or {})}
        self.tls = tls
        self.tls_args = [] if tls is None else [
            "--tls-ca-file", tls[0], "--tls-cert", tls[1], "--tls-key", tls[2]]
        self.scheduler: subprocess.Popen[bytes] | None = None
        self.workers: list[subprocess.Popen[bytes]] = []
        self.address = ""

    def __enter__(self) -> "Cluster":
        self.folder.mkdir(parents=True, exist_ok=True)
        info = self.folder / "scheduler.json"
        info.unlink(missing_ok=True)
        log = open(self.folder / "scheduler.log", "wb")
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--no-dashboard", "--scheduler-file", str(info),
             *([] if self.tls is None else ["--protocol", "tls", *self.tls_args])],
            stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        log.close()
        deadline = time.monotonic() + 60
        while not info.exists() or not info.read_text().strip():
            if self.scheduler.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the scheduler did not start: "
                                   + (self.folder / "scheduler.log").read_text()[-2000:])
            time.sleep(0.05)  # waiting for the scheduler's file, bounded
        self.address = json.loads(info.read_text())["address"]
        if self.count:
            self.add_workers(self.count, self.preloads)
            self.wait_for_workers(self.count)
        return self

    def add_workers(self, n: int, preloads: tuple[str, ...] = (PRELOAD,),
                    env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        log = open(self.folder / f"workers-{len(self.workers)}.log", "wb")
        args = [a for p in preloads for a in ("--preload", p)]
        proc = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", self.address, "--nthreads",
             "1", "--nworkers", str(n), "--no-dashboard", *self.tls_args, *args],
            stdout=log, stderr=subprocess.STDOUT, env={**self.env, **(env or {})},
            start_new_session=True)
        log.close()
        self.workers.append(proc)
        return proc

    def client(self) -> Any:
        from distributed import Client
        from distributed.security import Security

        security = None if self.tls is None else Security(
            tls_ca_file=self.tls[0], tls_client_cert=self.tls[1], tls_client_key=self.tls[2])
        return Client(self.address, timeout=30, set_as_default=False, security=security)

    def wait_for_workers(self, n: int, timeout: float = 120) -> None:
        with self.client() as c:
            c.wait_for_workers(n, timeout=timeout)

    def worker_pids(self) -> list[int]:
        """The pids of the Dask worker processes (not their nannies)."""
        with self.client() as c:
            return sorted(c.run(os.getpid).values())

    def identities(self) -> dict[str, Any]:
        """Each worker's racebound identity (``dask_preload.identity``), by address."""
        from racebound.server.runners.dask_preload import identity

        with self.client() as c:
            return dict(c.run(identity))

    def race_pids(self) -> dict[str, list[int]]:
        """The pids of each worker's race processes, by worker address."""
        return {a: i["race_pids"] for a, i in self.identities().items()}

    def stop_scheduler(self) -> None:
        assert self.scheduler is not None
        os.killpg(self.scheduler.pid, signal.SIGKILL)
        self.scheduler.wait(30)

    def __exit__(self, *exc: object) -> None:
        for proc in [*self.workers, self.scheduler]:
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in [*self.workers, self.scheduler]:
            if proc is None:
                continue
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
