#!/usr/bin/env bash
# The containerized mission, end to end: build the image, bring the compose project up,
# wait (with a time limit), collect results and logs, tear everything down (always), and
# exit with the mission's verdict.
#
#   docker/e2e.sh [--scenario NAME|FILE.toml] [--results DIR] [--timeout S] [--no-build]
#
#   exit 0  the mission met its criteria (and the Zenoh router routed)
#   exit 1  the mission failed its criteria
#   exit 2  the mission refused its input (bad scenario or criteria)
#   exit 3  the pipeline itself failed: build, start, router health, routing probe, time limit
#
# Engine: CAGETRACK_ENGINE=docker|podman (default: a Docker daemon that answers, else Podman,
# via podman-compose). Base image: CAGETRACK_BASE=official|local|auto (default auto: the
# official Python image, or, if it cannot be had, one built from Debian packages by
# docker/build-base.sh); BASE_IMAGE=... overrides both. CAGETRACK_BUILD_NETWORK=host builds
# on the host's network (where the engine's bridge has no route out).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
# shellcheck source=lib.sh
. "$here/lib.sh"

scenario=sea-trial
results=""
timeout_s=600
build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --scenario) scenario="$2"; shift 2 ;;
    --results) results="$2"; shift 2 ;;
    --timeout) timeout_s="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) die "unknown argument $1 (see --help)" ;;
  esac
done

t0=$(date +%s.%N)
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }

select_engine
IMAGE="${CAGETRACK_IMAGE:-cagetrack:local}"
export CAGETRACK_IMAGE="$IMAGE"
export CAGETRACK_PROJECT="${CAGETRACK_PROJECT:-cagetrack-e2e-$$}"

# The mission: a bundled scenario name, or a file mounted read-only at /missions.
if [ -f "$scenario" ]; then
  scenario_file="$(cd "$(dirname "$scenario")" && pwd)/$(basename "$scenario")"
  CAGETRACK_MISSIONS="$(dirname "$scenario_file")"
  CAGETRACK_SCENARIO="/missions/$(basename "$scenario_file")"
  export CAGETRACK_MISSIONS CAGETRACK_SCENARIO
  label="$(basename "$scenario_file" .toml)"
else
  export CAGETRACK_MISSIONS="$here/scenarios"
  export CAGETRACK_SCENARIO="$scenario"
  label="$scenario"
fi
results="${results:-$repo/e2e-results/$label}"
rm -rf "$results"
mkdir -p "$results/logs"
results="$(cd "$results" && pwd)"
export CAGETRACK_RESULTS="$results"
CAGETRACK_UID="$(id -u)"
CAGETRACK_GID="$(id -g)"
export CAGETRACK_UID CAGETRACK_GID

compose=("${COMPOSE[@]}" -p "$CAGETRACK_PROJECT" -f "$here/compose.yaml")
services=(zenoh-router zenoh-probe-vehicle zenoh-probe-ground mission-runner)
cname() { echo "${CAGETRACK_PROJECT}-$1"; }

# ---- build -------------------------------------------------------------------------
build_s=0
base_s=0
if [ "$build" -eq 1 ]; then
  tb=$(date +%s.%N)
  if [ -n "${BASE_IMAGE:-}" ]; then
    base="$BASE_IMAGE"
  else
    official=python:3.11-slim
    [ "$ENGINE" = podman ] && official=docker.io/library/python:3.11-slim
    case "${CAGETRACK_BASE:-auto}" in
      official) base="$official" ;;
      local) "$here/build-base.sh"; base=cagetrack-base:local ;;
      auto)
        if image_exists "$official" || timeout 60 "$ENGINE" pull -q "$official" >/dev/null 2>&1; then
          base="$official"
        else
          log "no registry: building the base image from Debian packages"
          "$here/build-base.sh"; base=cagetrack-base:local
        fi ;;
      *) die "CAGETRACK_BASE must be official, local or auto" ;;
    esac
  fi
  base_s=$(elapsed "$tb")
  tb=$(date +%s.%N)
  old_id="$("$ENGINE" image inspect -f '{{.Id}}' "$IMAGE" 2>/dev/null || true)"
  log "building $IMAGE on $base ($ENGINE)"
  netopt=()
  # e.g. host, where the engine's bridge has no route out (dockerd --iptables=false)
  [ -n "${CAGETRACK_BUILD_NETWORK:-}" ] && netopt=(--network "$CAGETRACK_BUILD_NETWORK")
  if ! "$ENGINE" build -q "${netopt[@]}" -f "$here/Dockerfile" --build-arg "BASE_IMAGE=$base" -t "$IMAGE" "$repo" \
      >"$results/logs/build.log" 2>&1; then
    tail -30 "$results/logs/build.log" >&2
    log "image build failed (log: $results/logs/build.log)"
    exit 3
  fi
  build_s=$(elapsed "$tb")
  log "image built in ${build_s} s"
  # The image it replaced (only that one) would otherwise pile up untagged run after run.
  new_id="$("$ENGINE" image inspect -f '{{.Id}}' "$IMAGE" 2>/dev/null || true)"
  if [ -n "$old_id" ] && [ "$old_id" != "$new_id" ]; then
    "$ENGINE" rmi "$old_id" >/dev/null 2>&1 || true
  fi
fi

# ---- run, always torn down -----------------------------------------------------------
state() { "$ENGINE" inspect -f "{{.State.$2}}" "$(cname "$1")" 2>/dev/null || echo missing; }
teardown() {
  set +e
  for s in "${services[@]}"; do
    "$ENGINE" logs "$(cname "$s")" >"$results/logs/$s.log" 2>&1
  done
  "${compose[@]}" down >"$results/logs/compose-down.log" 2>&1
  for s in "${services[@]}"; do "$ENGINE" rm -f "$(cname "$s")" >/dev/null 2>&1; done
  for n in vehicle ground; do
    "$ENGINE" network rm "${CAGETRACK_PROJECT}_${n}" >/dev/null 2>&1
  done
  [ "$ENGINE" = podman ] && podman pod rm -f "pod_${CAGETRACK_PROJECT}" >/dev/null 2>&1
  return 0
}
trap teardown EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

tr=$(date +%s.%N)
log "starting $CAGETRACK_PROJECT: mission $CAGETRACK_SCENARIO, results in $results"
if ! "${compose[@]}" up -d >"$results/logs/compose-up.log" 2>&1; then
  tail -30 "$results/logs/compose-up.log" >&2
  log "compose up failed"
  exit 3
fi

deadline=$(( $(date +%s) + timeout_s ))
router_healthy=0
router_s=""
# Health: Docker runs the compose healthcheck itself; Podman 4.3 schedules it with systemd
# timers, absent here, so it is run by hand (same command, from the compose file).
while [ "$(date +%s)" -lt "$deadline" ]; do
  if [ "$ENGINE" = podman ]; then
    podman healthcheck run "$(cname zenoh-router)" >/dev/null 2>&1 && router_healthy=1
  else
    [ "$(state zenoh-router Health.Status)" = healthy ] && router_healthy=1
  fi
  [ "$router_healthy" -eq 1 ] && { router_s=$(elapsed "$tr"); break; }
  [ "$(state zenoh-router Status)" = running ] || break
  sleep 1
done
if [ "$router_healthy" -eq 1 ]; then
  log "zenoh router healthy after ${router_s} s"
else
  log "zenoh router never became healthy"
fi

waited=(mission-runner zenoh-probe-ground zenoh-probe-vehicle)
timed_out=0
for s in "${waited[@]}"; do
  while [ "$(state "$s" Status)" != exited ]; do
    if [ "$(state "$s" Status)" = missing ]; then break; fi
    if [ "$(date +%s)" -ge "$deadline" ]; then timed_out=1; break 2; fi
    sleep 1
  done
done
run_s=$(elapsed "$tr")
# Exit code of a finished container; null for one still running (or never created).
code() { if [ "$(state "$1" Status)" = exited ]; then state "$1" ExitCode; else echo null; fi; }
mission_rc=$(code mission-runner)
probe_rc=$(code zenoh-probe-ground)
serve_rc=$(code zenoh-probe-vehicle)
[ "$timed_out" -eq 1 ] && log "time limit of ${timeout_s} s reached"

verdict=$mission_rc
pipeline_ok=1
if [ "$timed_out" -eq 1 ] || [ "$router_healthy" -ne 1 ] || [ "$probe_rc" != 0 ] || [ "$serve_rc" != 0 ]; then
  pipeline_ok=0
fi
case "$mission_rc" in 0|1|2) ;; *) pipeline_ok=0 ;; esac
[ "$pipeline_ok" -eq 1 ] || verdict=3

cat >"$results/e2e.json" <<JSON
{
  "engine": "$ENGINE",
  "compose": "${COMPOSE[*]}",
  "image": "$IMAGE",
  "scenario": "$CAGETRACK_SCENARIO",
  "base_s": $base_s,
  "build_s": $build_s,
  "router_healthy": $([ "$router_healthy" -eq 1 ] && echo true || echo false),
  "router_healthy_after_s": ${router_s:-null},
  "run_s": $run_s,
  "timed_out": $([ "$timed_out" -eq 1 ] && echo true || echo false),
  "exit_codes": {"mission-runner": $mission_rc, "zenoh-probe-ground": $probe_rc, "zenoh-probe-vehicle": $serve_rc},
  "verdict": $verdict,
  "total_s": $(elapsed "$t0")
}
JSON
teardown
trap - EXIT
log "routing probe: ground->router->vehicle exit $probe_rc, vehicle side exit $serve_rc"
if [ "$mission_rc" = null ]; then
  log "mission-runner had not finished; run ${run_s} s, total $(elapsed "$t0") s"
else
  log "mission-runner exit $mission_rc; run ${run_s} s, total $(elapsed "$t0") s"
fi
if [ -f "$results/mission/report.md" ]; then
  grep -E '^- ' "$results/mission/report.md" | sed 's/^- /  criterion: /' >&2 || true
fi
case "$verdict" in
  0) log "PASS: mission $label met its criteria (results: $results)" ;;
  1) log "FAIL: mission $label failed its criteria (report: $results/mission/report.md)" ;;
  2) log "FAIL: mission $label refused its input (log: $results/logs/mission-runner.log)" ;;
  *) log "ERROR: the containerized pipeline failed (logs: $results/logs/)" ;;
esac
exit "$verdict"
