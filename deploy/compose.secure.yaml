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
#   BEAMLOCK_PASSWORDS      the router's user:password dictionary     ./deploy/passwords.example
#   BEAMLOCK_CERTS          directory of ca.pem, router.pem, router-key.pem (router) and, for
#                           mutual TLS, client.pem, client-key.pem (services)     ./deploy/certs
#   BEAMLOCK_SERVICES_USER / BEAMLOCK_SERVICES_PASSWORD_FILE
#                           the login of sim, mount, sdr, ephemeris, trainer, worker, study
#                           services / ./deploy/secrets/services.password.example
#   BEAMLOCK_AGENT_USER / BEAMLOCK_AGENT_PASSWORD_FILE
#                           the agent's     agent / ./deploy/secrets/agent.password.example
#   BEAMLOCK_VIEWER_USER / BEAMLOCK_VIEWER_PASSWORD_FILE
#                           the viewer's    services / ./deploy/secrets/services.password.example
#                           (the services role cannot command: the page's buttons get no answer.
#                           Give it an operator's login to make them work; the page itself has no
#                           login, so whoever reaches it is then an operator)
#
# THE SHIPPED PASSWORDS ARE EXAMPLES THAT EVERYBODY KNOWS.  A deployment makes
# its own dictionary and password files (readable by the container's user,
# uid 10001, in a directory nobody else can read) and points the variables at them.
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

x-services-login: &services_login
  environment:
    BEAMLOCK_USER: ${BEAMLOCK_SERVICES_USER:-services}
  secrets:
    - source: beamlock_services_password
      target: beamlock_password          # /run/secrets/beamlock_password: compose.yaml's BEAMLOCK_PASSWORD_FILE
  volumes:
    - ${BEAMLOCK_CERTS:-./deploy/certs}:/etc/beamlock/certs:ro

services:
  router:
    volumes:
      # The same target as compose.yaml's ./deploy/router.json5: this one replaces it.
      - ${BEAMLOCK_ROUTER_CONFIG:-./deploy/router-secure.json5}:/etc/zenoh/router.json5:ro
      - ${BEAMLOCK_PASSWORDS:-./deploy/passwords.example}:/etc/zenoh/beamlock/passwords:ro
      - ${BEAMLOCK_CERTS:-./deploy/certs}:/etc/zenoh/beamlock/certs:ro

  sim: *services_login
  mount: *services_login
  sdr: *services_login
  ephemeris: *services_login
  trainer: *services_login

  worker: *services_login

  study: *services_login

  agent:
    environment:
      BEAMLOCK_USER: ${BEAMLOCK_AGENT_USER:-agent}
    secrets:
      - source: beamlock_agent_password
        target: beamlock_password
    volumes:
      - ${BEAMLOCK_CERTS:-./deploy/certs}:/etc/beamlock/certs:ro

  viewer:
    environment:
      BEAMLOCK_USER: ${BEAMLOCK_VIEWER_USER:-services}
    secrets:
      - source: beamlock_viewer_password
        target: beamlock_password
    volumes:
      - ${BEAMLOCK_CERTS:-./deploy/certs}:/etc/beamlock/certs:ro

secrets:
  beamlock_services_password:
    file: ${BEAMLOCK_SERVICES_PASSWORD_FILE:-./deploy/secrets/services.password.example}
  beamlock_agent_password:
    file: ${BEAMLOCK_AGENT_PASSWORD_FILE:-./deploy/secrets/agent.password.example}
  beamlock_viewer_password:
    file: ${BEAMLOCK_VIEWER_PASSWORD_FILE:-./deploy/secrets/services.password.example}
