#!/usr/bin/env bash
# Test prerequisites outside PyPI: Debian's chromium for the dashboard's browser test.
# CI runs as root; call this from .ci/run before ./run.sh test (the browser test also calls
# it itself when chromium is missing).
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "[prereq] chromium missing and not root: run 'sudo apt-get install -y chromium'" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq chromium >/dev/null
command -v chromium
