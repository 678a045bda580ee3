#!/usr/bin/env bash
# CI's containerized missions (for .ci/run, after the unit tests). Each is docker/e2e.sh
# with its expected verdict:
#   sea-trial        --case router          must PASS (0): four containers, lockstep, the
#                                           ground station reaches the vehicle only through
#                                           the Zenoh router and judges its own .tlog
#   must-fail        --case router          must FAIL (1): cage period 8 s, controller
#                                           designed for 20 s, zero-error criterion - proves
#                                           a failed mission is reported as one
#   split-networks   --case split-networks  must PASS (0): HIL over UDP on the vehicle network
#                                           only; probes prove each side knows only the router
#   gcs-disconnect   --case gcs-disconnect  must PASS (0): real time (80 s); the ground
#                                           station's network cut 12 s mid-mission: the
#                                           vehicle's FS_GCS failsafe surfaces it on time
#   at-sea           --case router          must PASS (0): the product's controller through the
#                                           router at sea: a 26 s cage against a 20 s design, a
#                                           24.5 N buoyancy error, 0.7 s setpoint latency, 30 % loss
#   tls              --case tls             must PASS (0): the router on TLS with mutual
#                                           authentication and its access-control list; each
#                                           container holds only its own role's certificate
#   gcs-restart      --case gcs-restart     must PASS (0): real time (150 s); the ground
#                                           station stopped 20 s mid-mission and restarted
# Exits 0 only if every verdict is the expected one. Prints the timings (base image, image,
# each run) and writes them to e2e-results/ci-e2e.json.
#
#   docker/ci-e2e.sh [--quick]     --quick leaves out gcs-restart (the 150 s real-time run)
#
# On CI (CI=true) no registry is reachable: the base image is built from Debian packages
# (docker/build-base.sh, cached in the engine's store) and the engine is Podman.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
# shellcheck source=lib.sh
. "$here/lib.sh"

quick=0
case "${1:-}" in
  --quick) quick=1 ;;
  "") ;;
  -h|--help) sed -n '2,28p' "$0"; exit 0 ;;
  *) die "unknown argument $1 (see --help)" ;;
esac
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

# name | expected exit | e2e.sh arguments
runs=(
  "sea-trial|0|--case router --scenario sea-trial --timeout 300"
  "must-fail|1|--no-build --case router --scenario $here/scenarios/must-fail-cage-period.toml --timeout 300"
  "split-networks|0|--no-build --case split-networks --scenario sea-trial --timeout 300"
  "gcs-disconnect|0|--no-build --case gcs-disconnect --scenario $here/scenarios/ground-loss.toml --timeout 300"
  "at-sea|0|--no-build --case router --scenario $here/scenarios/at-sea.toml --timeout 300"
  "tls|0|--no-build --case tls --scenario sea-trial --timeout 300"
)
[ "$quick" -eq 1 ] || runs+=("gcs-restart|0|--no-build --case gcs-restart --scenario $here/scenarios/gcs-restart.toml --timeout 420")

fail=0
json_runs=""
table=""
for r in "${runs[@]}"; do
  IFS='|' read -r name want args <<<"$r"
  tr=$(now)
  set +e
  # shellcheck disable=SC2086  # args are words on purpose
  "$here/e2e.sh" $args --results "$out/$name"
  rc=$?
  set -e
  s=$(since "$tr")
  ok=true
  if [ "$rc" -ne "$want" ]; then
    ok=false
    fail=1
    log "UNEXPECTED: $name must exit $want, e2e.sh exited $rc (logs: $out/$name/logs/)"
  fi
  json_runs+="{\"name\": \"$name\", \"expected\": $want, \"exit\": $rc, \"seconds\": $s, \"ok\": $ok}, "
  table+="$(printf '  %-15s expected %s  got %s  %7s s  %s' "$name" "$want" "$rc" "$s" "$([ "$ok" = true ] && echo ok || echo UNEXPECTED)")"$'\n'
done

build_s=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('build_s', 0))" \
  "$out/sea-trial/e2e.json" 2>/dev/null || echo null)
cat >"$out/ci-e2e.json" <<JSON
{"base_image_s": $base_s, "image_build_s": $build_s, "runs": [${json_runs%, }],
 "total_s": $(since "$t0"), "ok": $([ $fail -eq 0 ] && echo true || echo false)}
JSON
log "timings: base image ${base_s} s, image build ${build_s} s (inside sea-trial's run), total $(since "$t0") s"
printf '%s' "$table" >&2
if [ "$fail" -eq 0 ]; then
  echo "containerized missions OK: every verdict as expected (sea-trial passed; must-fail failed, as it must)"
else
  echo "containerized missions: FAILED (see above; logs in $out/)"
fi
exit "$fail"
