# compose.yaml with the router run from the project's own image (`python -m services.router`), where
# the eclipse/zenoh image cannot be pulled (no registry: podman on these machines, docs/OPERATIONS.md
# "Compose with podman").  An override file, after compose.yaml (and after deploy/compose.secure.yaml
# when both are used: the router reads whichever configuration is mounted at /etc/zenoh/router.json5):
#
#   podman-compose -f compose.yaml -f deploy/compose.local-router.yaml --profile all up -d
#
# The same zenoh 1.10 (eclipse-zenoh's router), the same configuration file and the same port.
services:
  router:
    image: ${BEAMLOCK_IMAGE:-beamlock:latest}
    command: ["python", "-m", "services.router", "--zenoh-config", "/etc/zenoh/router.json5",
              "--listen", "tcp/0.0.0.0:7447"]
