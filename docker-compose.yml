# The racebound test farm: one PostgreSQL sample store, several validation servers, and
# a campaign job that runs the paper's explorations over every server replica and
# writes the report into ./results.
#
#   mkdir -p results && docker compose up --build            # 4 servers (the default)
#   docker compose up --build --scale server=8               # any number of replicas
#   podman-compose up --build                                # the same with podman
#   podman-compose up --build --scale server=8
#
# Both honour `deploy: {mode: replicated, replicas: 4}` (podman-compose only reads
# `replicas` when `mode: replicated` is written out) and `--scale`. podman before 4.6
# ignores `condition: service_healthy`: the campaign waits for the replicas itself
# (RACEBOUND_EXPECT_SERVERS) and servers that start before the store are restarted.
# Configuration is by environment variable (or a .env file); see docs/farm.md.
# `racebound farm up --servers N` runs the same topology as local processes;
# `.ci/farm` runs this file in CI and checks the results.

name: racebound

x-store-dsn: &store-dsn
  RACEBOUND_STORE: postgresql://${POSTGRES_USER:-racebound}:${POSTGRES_PASSWORD:-racebound}@store:5432/${POSTGRES_DB:-racebound}

services:
  store:
    image: postgres:15
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-racebound}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-racebound}
      POSTGRES_DB: ${POSTGRES_DB:-racebound}
    volumes:
      - store-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U \"$${POSTGRES_USER}\" -d \"$${POSTGRES_DB}\""]
      interval: 5s
      timeout: 5s
      retries: 30
      start_period: 10s
    restart: unless-stopped

  server:
    build: .
    image: racebound:latest
    # No host port: replicas are reached on the compose network by service-name DNS,
    # so `--scale server=N` never collides on a published port.
    command: ["racebound", "serve", "--host", "0.0.0.0", "--port", "8765"]
    environment:
      <<: *store-dsn
      RACEBOUND_WORKERS: ${RACEBOUND_WORKERS_PER_SERVER:-2}
      # Servers on 0.0.0.0 require a token; the campaign sends the same one. Set your own
      # if the network is shared (the replicas publish no host port).
      RACEBOUND_TOKEN: ${RACEBOUND_TOKEN:-racebound-farm}
    expose:
      - "8765"
    depends_on:
      store:
        condition: service_healthy
    deploy:
      mode: replicated
      replicas: 4
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8765/healthz', timeout=4).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 120s
    # SIGTERM drains in-flight races (racebound serve --shutdown-timeout, 30 s default).
    stop_grace_period: 60s
    restart: unless-stopped

  campaign:
    image: racebound:latest
    depends_on:
      server:
        condition: service_healthy
    # Every replica behind the `server` name, then the campaign, then the report.
    command: ["racebound", "farm", "campaign", "/results/${RACEBOUND_RUN_NAME:-campaign}", "--server-dns", "server:8765"]
    environment:
      RACEBOUND_CAMPAIGN_ARGS: ${RACEBOUND_CAMPAIGN_ARGS:-}
      RACEBOUND_EXPECT_SERVERS: ${RACEBOUND_EXPECT_SERVERS:-4}
      RACEBOUND_SERVER_WAIT: ${RACEBOUND_SERVER_WAIT:-300}
      RACEBOUND_TOKEN: ${RACEBOUND_TOKEN:-racebound-farm}
    # Write ./results as the invoking user (export RACEBOUND_UID=$(id -u) RACEBOUND_GID=$(id -g)).
    user: "${RACEBOUND_UID:-10001}:${RACEBOUND_GID:-10001}"
    volumes:
      - ./results:/results
    restart: "no"

volumes:
  store-data:
