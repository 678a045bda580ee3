#!/usr/bin/env bash
# Build the base image cagetrack-base:local from Debian's own packages, for machines that
# reach Debian's mirror and PyPI but no container registry (this project's CI).
#
#   docker/build-base.sh            # skip if the image exists
#   docker/build-base.sh --force    # rebuild
#
# What it does: debootstrap a minimal bookworm (python3, venv, pip, ca-certificates) from the
# mirror apt is configured with; copy this host's CA bundle into it so that pip inside image
# builds trusts what the host trusts (CI-only: the Dockerfile itself stays clean); import the
# folder as an image. Prints the time it took.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=lib.sh
. "$here/lib.sh"

IMAGE="${CAGETRACK_BASE_IMAGE:-cagetrack-base:local}"
SUITE=bookworm
force=0
[ "${1:-}" = --force ] && force=1

select_engine
if [ "$force" -eq 0 ] && image_exists "$IMAGE"; then
  log "$IMAGE exists (cached); --force rebuilds it"
  exit 0
fi

ensure_debs debootstrap
MIRROR="${CAGETRACK_DEBIAN_MIRROR:-$(apt_mirror /etc/apt "$SUITE")}"
ROOTFS="$(mktemp -d "${TMPDIR:-/tmp}/cagetrack-rootfs.XXXXXX")"
trap 'rm -rf "$ROOTFS" "$ROOTFS.log"' EXIT
start=$(date +%s)
log "debootstrap $SUITE from $MIRROR into $ROOTFS"
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
  "$SUITE" "$ROOTFS" "$MIRROR" >"$ROOTFS.log" 2>&1 || { tail -20 "$ROOTFS.log" >&2; die "debootstrap failed"; }
rm -f "$ROOTFS.log"
host_ca=/etc/ssl/certs/ca-certificates.crt
if [ -f "$host_ca" ]; then
  cp "$host_ca" "$ROOTFS/etc/ssl/certs/ca-certificates.crt"
else
  log "warning: no $host_ca on this host; pip inside builds uses Debian's own CA list"
fi
# Smaller image: no package cache, no apt lists (the image is rebuilt, never upgraded).
rm -rf "$ROOTFS"/var/cache/apt/archives/*.deb "$ROOTFS"/var/lib/apt/lists/*
size_mb=$(du -sm "$ROOTFS" | cut -f1)
log "importing ${size_mb} MB as $IMAGE"
# pip otherwise trusts only its own vendored CA list: point it (and Python) at the copied bundle.
tar -C "$ROOTFS" -c . | "$ENGINE" import \
  --change 'ENV LANG=C.UTF-8' \
  --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
  --change 'ENV SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt' \
  --change 'CMD ["/bin/bash"]' \
  - "$IMAGE" >"$ROOTFS.log" 2>&1 || { tail -20 "$ROOTFS.log" >&2; die "$ENGINE import failed"; }
rm -f "$ROOTFS.log"
rm -rf "$ROOTFS"
log "built $IMAGE in $(( $(date +%s) - start )) s (${size_mb} MB rootfs, removed again)"
