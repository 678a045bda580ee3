#!/usr/bin/env bash
# CI's containerized missions (for .ci/run, after the unit tests):
#   1. the sea-trial mission must PASS (docker/e2e.sh exit 0);
#   2. a mission that must FAIL (cage period 8 s, controller designed for 20 s, zero-error
#      criterion) must be reported as a failed mission (exit 1, not 0 and not a pipeline
#      error), proving the pipeline's verdict is real.
# Exits 0 only if both hold. Prints the timings (base image, image, each run) and writes
# them to e2e-results/ci-e2e.json.
#
# On CI (CI=true) no registry is reachable: the base image is built from Debian packages
# (docker/build-base.sh, cached in the engine's store) and the engine is Podman.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
# shellcheck source=lib.sh
. "$here/lib.sh"

if [ "${CI:-}" = true ]; then
  export CAGETRACK_ENGINE="${CAGETRACK_ENGINE:-podman}"
  export CAGETRACK_BASE="${CAGETRACK_BASE:-local}"
fi
out="$repo/e2e-results"
mkdir -p "$out"
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

t0=$(now)
base_s=0
if [ -z "${BASE_IMAGE:-}" ] && [ "${CAGETRACK_BASE:-auto}" = local ]; then
  tb=$(now)
  "$here/build-base.sh"
  base_s=$(since "$tb")
fi

fail=0
t1=$(now)
set +e
"$here/e2e.sh" --scenario sea-trial --results "$out/sea-trial"
pass_rc=$?
set -e
pass_s=$(since "$t1")
if [ "$pass_rc" -ne 0 ]; then
  log "FAIL: the sea-trial mission must pass, e2e.sh exited $pass_rc"
  fail=1
fi

t2=$(now)
set +e
"$here/e2e.sh" --no-build --scenario "$here/scenarios/must-fail-cage-period.toml" --results "$out/must-fail"
mf_rc=$?
set -e
mf_s=$(since "$t2")
if [ "$mf_rc" -ne 1 ]; then
  log "FAIL: the must-fail mission must be reported failed (exit 1), e2e.sh exited $mf_rc"
  fail=1
fi

build_s=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('build_s', 0))" \
  "$out/sea-trial/e2e.json" 2>/dev/null || echo null)
cat >"$out/ci-e2e.json" <<JSON
{"base_image_s": $base_s, "image_build_s": $build_s, "sea_trial_e2e_s": $pass_s, "sea_trial_rc": $pass_rc,
 "must_fail_e2e_s": $mf_s, "must_fail_rc": $mf_rc, "total_s": $(since "$t0"), "ok": $([ $fail -eq 0 ] && echo true || echo false)}
JSON
log "timings: base image ${base_s} s, image build ${build_s} s, sea-trial e2e ${pass_s} s (incl. build), must-fail e2e ${mf_s} s, total $(since "$t0") s"
if [ "$fail" -eq 0 ]; then
  echo "containerized missions OK: sea-trial passed its criteria; the must-fail mission failed them, as it must"
else
  echo "containerized missions: FAILED (sea-trial rc $pass_rc, must-fail rc $mf_rc; logs in $out/)"
fi
exit "$fail"
