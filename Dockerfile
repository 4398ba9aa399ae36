# The racebound application image: validation server, explorer, campaign and report.
# Used by docker-compose.yml for the `server` replicas and the `campaign` job.

# Stage 1: the project's wheel. Its kernels are C (sim/_kernels.c, planners/_kernels.c),
# compiled here against the image's Python, so the runtime image carries no compiler.
# (They are optional: without gcc the wheel would run on their pure-Python references,
# slower; the smoke check below insists on the C.)
FROM python:3.11-slim AS wheel
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update -qq \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      gcc libc6-dev >/dev/null \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb
WORKDIR /src
COPY pyproject.toml README.md ./
COPY planners planners
COPY sim sim
COPY server server
COPY sembas_client sembas_client
COPY analysis analysis
RUN pip wheel -q --no-deps --wheel-dir /wheels .

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    HOME=/home/racebound

WORKDIR /opt/racebound/src
# Dependencies first, so code edits do not re-install them: the project's requirements
# read from pyproject.toml and installed on their own. (Installing the project with
# empty package stubs here left a setuptools build/ directory that the real install
# below reused: every installed __init__.py was empty.)
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt
# Install the project from its wheel: what runs is what was installed.
COPY --from=wheel /wheels /tmp/wheels
RUN pip install --no-deps /tmp/wheels/*.whl \
 && rm -rf /tmp/wheels && cd / && rm -rf /opt/racebound/src
WORKDIR /
# Smoke check of the INSTALLED package, from outside any source tree: every package
# comes from site-packages, a race runs on the compiled kernels, the CLI starts.
RUN python -c "import planners, sembas_client, server, sim, analysis; from planners import COST_STRUCTURES; from analysis.farm.topology import Farm; bad = [m.__name__ for m in (planners, sembas_client, server, sim, analysis) if '/site-packages/' not in (m.__file__ or '')]; assert not bad, f'not installed: {bad}'; sim.run_race('inside_edge', 'scalar', (1.0, 0.25, 0.25), 'radial'); import sim.kernels; assert sim.kernels.in_use() == {'planners': 'c', 'sim': 'c'}, sim.kernels.in_use()" \
 && racebound --version \
 && racebound serve --schema > /dev/null \
 && racebound farm check --help > /dev/null

# An unprivileged user; compose may also run the image as the host's uid (see docs/farm.md).
RUN useradd --create-home --home-dir /home/racebound --uid 10001 --user-group racebound \
 && mkdir -p /home/racebound/data /results \
 && chown racebound:racebound /home/racebound/data /results \
 && chmod a+rwx /home/racebound /home/racebound/data
USER racebound
WORKDIR /home/racebound

# `racebound serve` reads these (docs/farm.md); the store defaults to SQLite in the data dir.
# Listening on 0.0.0.0, the server wants a handshake token: run the image with
# RACEBOUND_TOKEN set (docker-compose.yml gives servers and campaign the same one).
ENV RACEBOUND_HOST=0.0.0.0 \
    RACEBOUND_PORT=8765 \
    RACEBOUND_DATA_DIR=/home/racebound/data
EXPOSE 8765
# slim has no curl: the health check is Python's urllib (503 while starting or stopping).
HEALTHCHECK --interval=10s --timeout=5s --start-period=120s --retries=3 \
  CMD ["python", "-c", "import os, sys, urllib.request as u; sys.exit(u.urlopen(f\"http://127.0.0.1:{os.environ.get('RACEBOUND_PORT', '8765')}/healthz\", timeout=4).status != 200)"]
STOPSIGNAL SIGTERM
CMD ["racebound", "serve"]
