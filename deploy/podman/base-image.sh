#!/bin/sh
# A base image for the Dockerfile from Debian's own packages, where no image registry answers:
# Debian bookworm (debootstrap), Python 3.11, pip and venv, the host's CA bundle (the package
# index's TLS is signed by it).  About 50 s.  Usage:
#
#   deploy/podman/base-image.sh [NAME]        # default localhost/beamlock-base:bookworm
#
# Needs root (debootstrap, chroot) and Debian's debootstrap and podman.  Does nothing when the image
# is there already.
set -eu
NAME=${1:-localhost/beamlock-base:bookworm}
export CONTAINERS_CONF=${CONTAINERS_CONF:-$(dirname "$0")/containers.conf}
if podman image exists "$NAME"; then
    echo "$NAME: there already"
    exit 0
fi
ROOTFS=$(mktemp -d /tmp/beamlock-base.XXXXXX)
trap 'rm -rf "$ROOTFS"' EXIT
debootstrap --variant=minbase bookworm "$ROOTFS" >/dev/null
cp /etc/resolv.conf "$ROOTFS/etc/resolv.conf"
chroot "$ROOTFS" /bin/sh -c 'apt-get update -qq \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
       python3 python3-pip python3-venv python-is-python3 ca-certificates >/dev/null \
    && apt-get clean && rm -rf /var/lib/apt/lists/*'
# Debian's pip refuses to install outside a virtualenv without this; the image is one application's.
rm -f "$ROOTFS"/usr/lib/python3*/EXTERNALLY-MANAGED
cp "$(python3 -c 'import ssl; print(ssl.get_default_verify_paths().cafile or "/etc/ssl/certs/ca-certificates.crt")')" \
    "$ROOTFS/etc/ssl/certs/ca-certificates.crt"
: > "$ROOTFS/etc/resolv.conf"
tar -C "$ROOTFS" -c . | podman import - "$NAME" >/dev/null
echo "$NAME: built"
