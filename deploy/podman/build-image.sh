#!/bin/sh
# The project's image with podman, without a registry: the base from Debian's packages
# (base-image.sh), pip's local wheels and indexes mounted read-only into the build (torch's CPU
# wheel; without them pip fetches the default CUDA build, gigabytes).  Usage, from the repository:
#
#   deploy/podman/build-image.sh [TAG]        # default localhost/beamlock:latest
#
# PIP_FIND_LINKS and PIP_EXTRA_INDEX_URL (or pip's own configuration's find-links and
# extra-index-url) name the local folders; each local folder named is mounted at the same path.
set -eu
TAG=${1:-localhost/beamlock:latest}
HERE=$(dirname "$0")
export CONTAINERS_CONF=${CONTAINERS_CONF:-$HERE/containers.conf}
BASE=${BEAMLOCK_BASE_IMAGE:-localhost/beamlock-base:bookworm}
"$HERE/base-image.sh" "$BASE"
PY=${PYTHON:-python3}
links=${PIP_FIND_LINKS:-$($PY -m pip config get global.find-links 2>/dev/null || true)}
extra=${PIP_EXTRA_INDEX_URL:-$($PY -m pip config get global.extra-index-url 2>/dev/null || true)}
mounts=""
for item in $links $extra; do
    dir=${item#file://}
    dir=${dir%/simple}
    case "$dir" in /*) [ -d "$dir" ] && mounts="$mounts -v $dir:$dir:ro" ;; esac
done
# shellcheck disable=SC2086
podman build --pull=never --network host $mounts --build-arg "BASE_IMAGE=$BASE" \
    --build-arg "PIP_FIND_LINKS=$links" --build-arg "PIP_EXTRA_INDEX_URL=$extra" -t "$TAG" .
