# The cluster topology of the racebound farm: docker-compose.yml with this file on top.
# The races run on a Dask cluster (a scheduler and N single-threaded workers); one
# `server` replica is the gateway the campaign talks to: it keeps frames, checks, cache,
# fairness and the PostgreSQL sample log, and hands its races to the scheduler.
#
#   mkdir -p results
#   docker compose -f docker-compose.yml -f docker-compose.cluster.yml up --build
#   docker compose -f docker-compose.yml -f docker-compose.cluster.yml up --build --scale worker=8
#   podman-compose -f docker-compose.yml -f docker-compose.cluster.yml up --build
#   # or once for the shell: export COMPOSE_FILE=docker-compose.yml:docker-compose.cluster.yml
#
# Plain `docker compose up` still runs today's farm (4 servers with their own pools).
# This file overrides `server` (one replica, `--cluster`) and the campaign's expected
# server count, and adds `scheduler` and `worker`; `store` and `campaign` are as there.
# The scheduler speaks plain tcp:// on the compose network only (no published port), so
# the gateway says --insecure; see docs/cluster.md ("Containers") for TLS.

name: racebound

services:
  scheduler:
    image: racebound:latest
    # The dashboard needs bokeh, which the image does not carry: none is started.
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    expose:
      - "8786"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), timeout=4).close()"]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 30s
    restart: unless-stopped

  worker:
    image: racebound:latest
    # One race slot per container (--nthreads 1); the preload warms the worker (kernels
    # loaded) and checks its racebound version and model fingerprint against the
    # gateway's. Its nanny is PID 1: `kill -9` of it ends the container, and the
    # gateway's lost races run again on the other workers. --death-timeout: a worker
    # that cannot reach its scheduler for that long exits (and is restarted).
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1",
              "--preload", "racebound.server.runners.dask_preload", "--no-dashboard",
              "--death-timeout", "120"]
    depends_on:
      scheduler:
        condition: service_healthy
    deploy:
      mode: replicated
      replicas: 2
    stop_grace_period: 30s
    restart: unless-stopped

  server:
    # The gateway: one replica, its races on the scheduler's workers.
    command: ["racebound", "serve", "--host", "0.0.0.0", "--port", "8765",
              "--cluster", "tcp://scheduler:8786", "--insecure"]
    depends_on:
      scheduler:
        condition: service_healthy
    deploy:
      replicas: 1

  campaign:
    environment:
      RACEBOUND_EXPECT_SERVERS: ${RACEBOUND_EXPECT_SERVERS:-1}
