#!/usr/bin/env bash
# One entry point for a fresh machine: creates .venv (pinned deps from pyproject.toml) on
# first use or when pyproject.toml changes, then runs what you ask.
#   ./run.sh demo [args]   the main job: the sea-trial mission, printed as a results table
#   ./run.sh test [args]   the test suite (pytest); fails if no test ran
#   ./run.sh lint          static checks: ruff, the import-layer contracts (lint-imports), mypy
#   ./run.sh <cmd> [args]  any `cagetrack` sub-command, e.g. ./run.sh sim fig10
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here"
venv="$here/.venv"
stamp="$venv/.installed-$(sha256sum pyproject.toml | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "[run.sh] setting up $venv (pinned dependencies from pyproject.toml) ..." >&2
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade pip >&2
  "$venv/bin/python" -m pip install -q -e ".[dev]" >&2
  rm -f "$venv"/.installed-*
  touch "$stamp"
fi
export PATH="$venv/bin:$PATH"
cmd="${1:-demo}"
[ $# -gt 0 ] && shift
case "$cmd" in
  test)
    set +e
    "$venv/bin/python" -m pytest "$@"
    rc=$?
    set -e
    if [ "$rc" -eq 5 ]; then
      echo "[run.sh] pytest collected no tests: failing on purpose" >&2
      exit 1
    fi
    exit "$rc"
    ;;
  lint)
    "$venv/bin/ruff" check .
    "$venv/bin/lint-imports"
    "$venv/bin/mypy"
    ;;
  *)
    exec "$venv/bin/cagetrack" "$cmd" "$@"
    ;;
esac
