# compose.yaml with the secured router: user/password login and access control,
# optionally over TLS or mutual TLS (docs/SECURITY.md).  An override file: give
# it after compose.yaml,
#
#   docker compose -f compose.yaml -f deploy/compose.secure.yaml --profile all up -d
#
# or once for all in the `.env` next to compose.yaml:
#
#   COMPOSE_FILE=compose.yaml:deploy/compose.secure.yaml
#
# Paths are relative to the project directory (compose.yaml's, the first -f),
# as compose reads every file given after it.  Variables, with their defaults:
#
#   BEAMLOCK_ROUTER_CONFIG  the router's configuration     ./deploy/router-secure.json5
#                           (./deploy/router-tls.json5, ./deploy/router-mtls.json5 for TLS, mutual TLS)
#   BEAMLOCK_SECRETS        the logins' directory: `passwords` (the router's user:password
#                           dictionary) and one <login>.password per login (each service's
#                           own, handed to it as a secret)     ./deploy/secrets.example
#   BEAMLOCK_CERTS          directory of ca.pem, router.pem, router-key.pem (router) and, for
#                           mutual TLS, client.pem, client-key.pem (services)     ./deploy/certs
#   BEAMLOCK_VIEWER_USER    the viewer's login     viewer
#                           (the viewer's role reads and cannot command: the page's buttons get no
#                           answer.  `operator` makes them work; the page itself has no login, so
#                           whoever reaches it is then an operator)
#
# Every service logs in as itself (the mount as `mount`, the agent as `agent`, ...): the
# router lets each serve, publish and declare only its own keys, and send only the requests
# services/router_acl.py ASKS gives it (docs/SECURITY.md section 2).
#
# THE SHIPPED PASSWORDS ARE EXAMPLES THAT EVERYBODY KNOWS.  A deployment makes
# its own (`python -m beamlock.passwords --out secrets`, in a directory nobody else
# can read; the files must be readable by the container's user, uid 10001) and sets
# BEAMLOCK_SECRETS=./secrets.
#
# TLS: make the certificates (`python -m beamlock.certs --out certs --dns router
# --ip <the control host's address>`; keep ca-key.pem elsewhere), then in .env:
#
#   BEAMLOCK_ROUTER_CONFIG=./deploy/router-tls.json5
#   BEAMLOCK_CERTS=./certs
#   BEAMLOCK_ROUTER=tls/router:7447           (tls/<control-host>:7447 on other hosts)
#   BEAMLOCK_TLS_ROOT_CA=/etc/beamlock/certs/ca.pem
#
# and for mutual TLS also ./deploy/router-mtls.json5 and
#   BEAMLOCK_TLS_CERT=/etc/beamlock/certs/client.pem
#   BEAMLOCK_TLS_KEY=/etc/beamlock/certs/client-key.pem

x-certs: &certs
  - ${BEAMLOCK_CERTS:-./deploy/certs}:/etc/beamlock/certs:ro

services:
  router:
    volumes:
      # The same target as compose.yaml's ./deploy/router.json5: this one replaces it.
      - ${BEAMLOCK_ROUTER_CONFIG:-./deploy/router-secure.json5}:/etc/zenoh/router.json5:ro
      - ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/passwords:/etc/zenoh/beamlock/passwords:ro
      - ${BEAMLOCK_CERTS:-./deploy/certs}:/etc/zenoh/beamlock/certs:ro

  sim:
    environment:
      BEAMLOCK_USER: sim
    secrets:
      - source: beamlock_sim_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  mount:
    environment:
      BEAMLOCK_USER: mount
    secrets:
      - source: beamlock_mount_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  sdr:
    environment:
      BEAMLOCK_USER: sdr
    secrets:
      - source: beamlock_sdr_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  ephemeris:
    environment:
      BEAMLOCK_USER: ephemeris
    secrets:
      - source: beamlock_ephemeris_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  agent:
    environment:
      BEAMLOCK_USER: agent
    secrets:
      - source: beamlock_agent_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  trainer:
    environment:
      BEAMLOCK_USER: trainer
    secrets:
      - source: beamlock_trainer_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  worker:
    environment:
      BEAMLOCK_USER: worker
    secrets:
      - source: beamlock_worker_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  study:
    environment:
      BEAMLOCK_USER: study
    secrets:
      - source: beamlock_study_password
        target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
    volumes: *certs

  viewer:
    environment:
      BEAMLOCK_USER: ${BEAMLOCK_VIEWER_USER:-viewer}
    secrets:
      - source: beamlock_viewer_password
        target: beamlock_password
    volumes: *certs

secrets:
  beamlock_sim_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/sim.password
  beamlock_mount_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/mount.password
  beamlock_sdr_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/sdr.password
  beamlock_ephemeris_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/ephemeris.password
  beamlock_agent_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/agent.password
  beamlock_trainer_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/trainer.password
  beamlock_worker_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/worker.password
  beamlock_study_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/study.password
  beamlock_viewer_password:
    file: ${BEAMLOCK_SECRETS:-./deploy/secrets.example}/${BEAMLOCK_VIEWER_USER:-viewer}.password
