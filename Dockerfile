# syntax=docker/dockerfile:1
#
# One image for every beamlock service (compose.yaml picks the service with its
# `command:`), and for the CLI:
#
#   docker build -t beamlock .
#   docker run --rm beamlock beamlock up --once      # the whole stack, simulated, in one container
#   docker run --rm beamlock python -m mount_svc --connect tcp/ROUTER:7447 --site kmitl
#
# Nothing here needs the network at run time: the dependencies are installed
# at build time and astropy uses the IERS tables bundled with astropy-iers-data
# (shared/physics/astro.py turns downloads off).
#
# There is deliberately no ENTRYPOINT: compose.yaml's commands start with
# "python", which an ENTRYPOINT would prefix.

# The base: Python 3.11 with pip.  Where no registry answers, build one from Debian's packages
# (deploy/podman/base-image.sh) and name it: --build-arg BASE_IMAGE=localhost/beamlock-base:bookworm.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# Where pip finds packages besides its index: a local wheels folder and local indexes (torch's CPU
# wheel here; mount them read-only into the build: deploy/podman/build-image.sh).  Empty: the index.
ARG PIP_FIND_LINKS=""
ARG PIP_EXTRA_INDEX_URL=""

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# 1) The dependencies alone (numpy, astropy, zenoh: the slow layer), cached
#    until pyproject.toml changes.  With no package sources copied yet the
#    project builds as an empty distribution that only pulls them in.  (torch
#    comes as the registry's default build; point pip at a CPU-only index with
#    PIP_EXTRA_INDEX_URL for a smaller image.)
COPY pyproject.toml README.md ./
RUN pip install . && pip uninstall -y beamlock && rm -rf build beamlock.egg-info

# 2) The source tree.  Installed editable on purpose: shared/paths.py finds
#    scenarios/ and sessions/ next to the source, so the code must stay in
#    /app rather than move to site-packages.  The tree is copied piece by
#    piece (no .dockerignore is needed to keep .git, virtualenvs, logs and
#    recorded sessions out of the image).
COPY shared/ shared/
COPY services/ services/
COPY beamlock/ beamlock/
COPY mount_svc/ mount_svc/
COPY sdr_svc/ sdr_svc/
COPY ephemeris_svc/ ephemeris_svc/
COPY agent_svc/ agent_svc/
COPY sim_svc/ sim_svc/
COPY trainer_svc/ trainer_svc/
COPY viewer_svc/ viewer_svc/
COPY models/ models/
COPY scenarios/ scenarios/
COPY targets/ targets/
RUN pip install --no-deps -e . \
    && python -c "import zenoh, numpy, astropy, sgp4, msgpack; import beamlock.cli, mount_svc.service, sdr_svc.service, ephemeris_svc.service, agent_svc.service, sim_svc.service" \
    && python -m compileall -q shared services beamlock mount_svc sdr_svc ephemeris_svc agent_svc sim_svc trainer_svc viewer_svc

# A non-root user.  The code stays root-owned (read-only to the services);
# only what the services write is theirs: sessions/ (the agent's recordings;
# compose mounts a volume there), registry/ (the models the trainer registers;
# a volume too), .beamlock/ (logs of `beamlock up`) and $HOME
# (astropy's cache and configuration directories).
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/beamlock beamlock \
    && mkdir -p /app/sessions /app/.beamlock /app/registry \
    && chown beamlock:beamlock /app/sessions /app/.beamlock /app/registry
USER beamlock

# The router the services connect to when neither --connect nor
# $BEAMLOCK_CONNECT says otherwise is tcp/127.0.0.1:7447 (see
# services/zenoh_conf.py); compose.yaml always passes --connect.
EXPOSE 7447/tcp

CMD ["beamlock", "--help"]
