# beamlock on Docker Compose: a Zenoh router and every service, all from one image.
#
# The services never use multicast scouting (it does not cross container
# networks or hosts): each one is a Zenoh client that connects to the
# router's endpoint given explicitly with --connect.  Everything a deployment
# changes comes from environment variables (put them in a `.env` file next
# to this one):
#
#   BEAMLOCK_ROUTER       router endpoint the services connect to  (default tcp/router:7447)
#   BEAMLOCK_SITE         site name scoping every key               (default kmitl)
#   BEAMLOCK_ROUTER_PORT  host port the router is published on      (default 7447)
#   BEAMLOCK_IMAGE        the image, e.g. from your registry        (default beamlock:latest)
#   BEAMLOCK_LOG          log level of the services                 (default INFO)
#   BEAMLOCK_VIEWER_PORT  port of the viewer's page, published too   (default 8080)
#   BEAMLOCK_VIEWER_HOST  address the page binds in its container    (default 0.0.0.0)
#   BEAMLOCK_STUDY_PORT   port of the study server, published too   (default 13000)
#   BEAMLOCK_STUDY_HOST, BEAMLOCK_STUDY_DB  the address it binds, its sqlite file (0.0.0.0, /app/runs/tune/studies.db)
#   BEAMLOCK_WORKER_DEVICE  cpu or cuda, for the trainer profile's worker   (default cpu)
#   BEAMLOCK_USER, BEAMLOCK_PASSWORD_FILE, BEAMLOCK_TLS_ROOT_CA, BEAMLOCK_TLS_CERT, BEAMLOCK_TLS_KEY
#                         the services' login and TLS files, for a secured router (below)
#
# Profiles are the host roles of DESIGN.md section 7; every service is also
# in `all`:
#
#   control   router, agent, ephemeris, trainer, study, viewer   (the router lives with the control
#             role; the trainer is the model registry and the training workers' job board, the study
#             the Optuna study server they tune through, on port 13000)
#   dish      mount                        (next to the mount's hardware)
#   receiver  sdr                          (next to the SDR)
#   sim       sim                          (the simulated hardware and sky, instead of dish hardware)
#   router    router alone                 (a dedicated router host)
#   trainer   worker                       (a training worker: takes jobs from the trainer's board,
#                                           `beamlock train --remote`, `beamlock tune --remote`)
#
# One machine, simulated end to end:
#
#   docker compose build
#   docker compose --profile all up -d
#       (the same as --profile control --profile dish --profile receiver --profile sim --profile trainer)
#   docker compose ps                      # every service turns "healthy"
#   docker compose exec agent beamlock status
#   docker compose exec agent beamlock track --scenario scenarios/paper-m33.toml --policy fit
#       (the shipped scenarios are for site kmitl)
#   beamlock status --connect tcp/127.0.0.1:7447    # from the host, with beamlock installed
#   docker compose --profile all down
#
# Across machines (one role per host, the same compose.yaml and image on each;
# build the image on every host, or push it to a registry and set
# BEAMLOCK_IMAGE there and run `docker compose pull`):
#
#   control host (runs the router; inbound TCP 7447 must be open to the others):
#       docker compose --profile control up -d
#   dish host:
#       BEAMLOCK_ROUTER=tcp/<control-host>:7447 docker compose --profile dish up -d
#   receiver host:
#       BEAMLOCK_ROUTER=tcp/<control-host>:7447 docker compose --profile receiver up -d
#   simulation instead of hardware (on any host):
#       BEAMLOCK_ROUTER=tcp/<control-host>:7447 docker compose --profile sim up -d
#   training boxes, one or many (optional: tracking does not need them):
#       BEAMLOCK_ROUTER=tcp/<control-host>:7447 docker compose --profile trainer up -d
#     with a GPU (the NVIDIA container toolkit on the host): BEAMLOCK_WORKER_DEVICE=cuda, and give
#     the container the GPU in a compose.override.yaml on that host:
#       services:
#         worker:
#           deploy: {resources: {reservations: {devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]}}}
#     The worker refuses to start with --device cuda where torch sees no GPU.  Its jobs' runs and
#     checkpoints stay in the `runs` volume; the models go to the trainer's registry.
#
#   With podman-compose (1.6), add --no-deps to `up` on every host without the router: it does not
#   honour `required: false` below (docs/OPERATIONS.md "Compose with podman").
#
#   Use the same BEAMLOCK_SITE everywhere.  The services only make outgoing
#   connections, so only the router host needs an open port.  On hosts without
#   the router, the `depends_on: router` below is skipped (`required: false`,
#   Docker Compose 2.26 or later); a service started before its router waits
#   for it, and reconnects by itself after a network cut.
#
# A site configuration (TOML: site, mount, receiver, sim sections) is given to a
# service with a compose.override.yaml on that host, e.g.
#       services:
#         mount:
#           environment: {BEAMLOCK_CONFIG: /etc/beamlock/site.toml}
#           volumes: ["./site.toml:/etc/beamlock/site.toml:ro"]
#
# This router configuration (deploy/router.json5) is plain TCP without
# authentication: for a closed network only.  For logins, access control and
# TLS (docs/SECURITY.md), add deploy/compose.secure.yaml, which swaps the
# router's configuration for $BEAMLOCK_ROUTER_CONFIG (default
# ./deploy/router-secure.json5; or ./deploy/router-tls.json5,
# ./deploy/router-mtls.json5) and logs each service in:
#
#   docker compose -f compose.yaml -f deploy/compose.secure.yaml --profile all up -d
#       (or COMPOSE_FILE=compose.yaml:deploy/compose.secure.yaml in .env)
#
# The services read their login from the environment below: BEAMLOCK_USER
# (default empty: no login, and the password file is not read; deploy/router.json5
# refuses a session that offers one) and
# BEAMLOCK_PASSWORD_FILE (default /run/secrets/beamlock_password, where
# deploy/compose.secure.yaml mounts each one's docker secret); for a tls/
# $BEAMLOCK_ROUTER, BEAMLOCK_TLS_ROOT_CA (and BEAMLOCK_TLS_CERT /
# BEAMLOCK_TLS_KEY for mutual TLS), default empty.  The same variables give
# `docker compose exec <service> beamlock ...` that service's login.
#
# Health checks: each service's check opens a Zenoh session to the router and
# looks for that service's liveliness token on the site (the token goes within
# ~2 s of the process hanging, dying or losing the router).  tests/test_compose.py
# runs every command and health check of this file against a real router.

name: beamlock

x-alive-check: &alive_check |
  import sys
  from beamlock.client import ClientError, connect, live_services
  endpoint, site, service = sys.argv[1:4]
  try:
      session = connect(endpoint)
  except ClientError as exc:
      sys.exit(f"unhealthy: {exc}")
  with session:
      alive = live_services(session, site, wait_s=2.0, need=(service,)).get(service)
  sys.exit(0 if alive else f"unhealthy: no {service} liveliness token on site {site}")

x-healthcheck-timing: &healthcheck_timing
  interval: 15s
  timeout: 10s
  retries: 3
  start_period: 30s

x-beamlock: &beamlock
  image: ${BEAMLOCK_IMAGE:-beamlock:latest}
  build:
    context: .
    dockerfile: Dockerfile
  init: true
  restart: unless-stopped
  depends_on:
    router:
      condition: service_started
      required: false
  environment:
    # For `docker compose exec <service> beamlock ...` (status, echo, track):
    # the CLI's defaults are the deployment's.  The services get both as flags.
    BEAMLOCK_CONNECT: ${BEAMLOCK_ROUTER:-tcp/router:7447}
    BEAMLOCK_SITE: ${BEAMLOCK_SITE:-kmitl}
    BEAMLOCK_LOG: ${BEAMLOCK_LOG:-INFO}
    # The login for a router with access control (services/zenoh_conf.py reads these; see above).
    BEAMLOCK_USER: ${BEAMLOCK_USER:-}
    BEAMLOCK_PASSWORD_FILE: ${BEAMLOCK_PASSWORD_FILE:-/run/secrets/beamlock_password}
    BEAMLOCK_TLS_ROOT_CA: ${BEAMLOCK_TLS_ROOT_CA:-}
    BEAMLOCK_TLS_CERT: ${BEAMLOCK_TLS_CERT:-}
    BEAMLOCK_TLS_KEY: ${BEAMLOCK_TLS_KEY:-}

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    profiles: [router, control, all]
    restart: unless-stopped
    init: true
    ports:
      - "${BEAMLOCK_ROUTER_PORT:-7447}:7447/tcp"
    volumes:
      - ./deploy/router.json5:/etc/zenoh/router.json5:ro
    environment:
      RUST_LOG: ${BEAMLOCK_ROUTER_LOG:-info}

  sim:
    <<: *beamlock
    profiles: [sim, all]
    command: ["python", "-m", "sim_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "sim"]

  mount:
    <<: *beamlock
    profiles: [dish, all]
    command: ["python", "-m", "mount_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "mount"]

  sdr:
    <<: *beamlock
    profiles: [receiver, all]
    command: ["python", "-m", "sdr_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "sdr"]

  ephemeris:
    <<: *beamlock
    profiles: [control, all]
    command: ["python", "-m", "ephemeris_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "ephemeris"]

  agent:
    <<: *beamlock
    profiles: [control, all]
    command: ["python", "-m", "agent_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "agent"]
    volumes:
      - sessions:/app/sessions    # the agent's session recordings (shared/paths.py sessions_dir())

  trainer:
    # The model registry and the training workers' job board.
    <<: *beamlock
    profiles: [control, all]
    command: ["python", "-m", "trainer_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}",
              "--models", "/app/registry"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "trainer"]
    volumes:
      - models:/app/registry      # the models jobs register (the image's shipped /app/models are served beside them)

  study:
    # The Optuna study server (gRPC storage proxy) that `beamlock tune --remote --storage
    # grpc://<control-host>:13000` runs its study through; its studies stay in the `runs` volume.
    <<: *beamlock
    profiles: [control, all]
    command: ["python", "-m", "trainer_svc.study", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}",
              "--host", "${BEAMLOCK_STUDY_HOST:-0.0.0.0}", "--port", "${BEAMLOCK_STUDY_PORT:-13000}",
              "--db", "${BEAMLOCK_STUDY_DB:-/app/runs/tune/studies.db}"]
    ports:
      - "${BEAMLOCK_STUDY_PORT:-13000}:${BEAMLOCK_STUDY_PORT:-13000}/tcp"
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "study"]
    volumes:
      - runs:/app/runs

  worker:
    # A training worker (one per training box; CPU unless BEAMLOCK_WORKER_DEVICE=cuda, above).
    <<: *beamlock
    profiles: [trainer, all]
    command: ["python", "-m", "trainer_svc.worker", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}",
              "--device", "${BEAMLOCK_WORKER_DEVICE:-cpu}", "--runs", "/app/runs"]
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "worker"]
    volumes:
      - runs:/app/runs            # its jobs' runs: TensorBoard logs, checkpoints

  viewer:
    # The operator's 3D page; open http://<control-host>:8080/ (a closed network only: no login).
    <<: *beamlock
    profiles: [control, all]
    command: ["python", "-m", "viewer_svc", "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}", "--site", "${BEAMLOCK_SITE:-kmitl}",
              "--host", "${BEAMLOCK_VIEWER_HOST:-0.0.0.0}", "--http-port", "${BEAMLOCK_VIEWER_PORT:-8080}"]
    ports:
      - "${BEAMLOCK_VIEWER_PORT:-8080}:${BEAMLOCK_VIEWER_PORT:-8080}/tcp"
    healthcheck:
      <<: *healthcheck_timing
      test: ["CMD", "python", "-c", *alive_check, "${BEAMLOCK_ROUTER:-tcp/router:7447}", "${BEAMLOCK_SITE:-kmitl}", "viewer"]

volumes:
  models:
  runs:
  sessions:
