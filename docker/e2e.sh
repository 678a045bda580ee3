#!/usr/bin/env bash
# The containerized mission, end to end: build the image, bring the compose project up,
# wait (with a time limit), collect results and logs, tear everything down (always), and
# exit with the mission's verdict.
#
#   docker/e2e.sh [--case CASE] [--scenario NAME|FILE.toml] [--results DIR] [--timeout S] [--no-build]
#
#   --case router          (default) router, sim bridge, agent, ground station in four
#                          containers; the ground station reaches the vehicle only through
#                          the Zenoh router; lockstep
#   --case gcs-restart     the same in real time; the ground station's container is stopped
#                          for --gap S (20) seconds mid-mission and started again
#                          (CAGETRACK_RESTART_AFTER_HANDOFF_S=32 s after the hand-off, once
#                          the tracking has settled)
#   --case split-networks  HIL over UDP on the vehicle network only; probes prove neither side
#                          knows the other's containers, only the router
#   --case gcs-disconnect  real time; the ground station's container is disconnected from its
#                          network for --gap S (12) seconds mid-mission (8 s after the hand-off)
#                          and connected again; the scenario's FS_GCS_ENABLE must surface the
#                          vehicle on time (checked by `cagetrack gcs check-failsafe`)
#   --case tls             the router case with the Zenoh router on TLS, mutual authentication
#                          and access control (compose.tls.yaml): certificates made for the run
#                          by `cagetrack certs` in a temporary folder (removed at the end), each
#                          container given its own role's; the router's log must show the three
#                          roles accepted and no ACL denial
#
#   exit 0  the mission met its criteria (and the case's own checks held)
#   exit 1  the mission failed its criteria (or the case's checks: e.g. data lost on restart)
#   exit 2  the mission refused its input (bad scenario or criteria)
#   exit 3  the pipeline itself failed: build, start, health, network probe, time limit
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
case_name=router
gap_s=20
while [ $# -gt 0 ]; do
  case "$1" in
    --case) case_name="$2"; shift 2 ;;
    --gap) gap_s="$2"; shift 2 ;;
    --scenario) scenario="$2"; shift 2 ;;
    --results) results="$2"; shift 2 ;;
    --timeout) timeout_s="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) sed -n '2,36p' "$0"; exit 0 ;;
    *) die "unknown argument $1 (see --help)" ;;
  esac
done

case "$case_name" in
  router) overlay=() ;;
  gcs-restart) overlay=(-f "$here/compose.gcs-restart.yaml") ;;
  split-networks) overlay=(-f "$here/compose.split-networks.yaml") ;;
  gcs-disconnect) overlay=(-f "$here/compose.gcs-disconnect.yaml")
    # the station must outlast the cut, not count the vehicle lost and exit
    export CAGETRACK_GCS_PEER_TIMEOUT="${CAGETRACK_GCS_PEER_TIMEOUT:-60}"
    [ "$gap_s" = 20 ] && gap_s=12 ;;
  tls) overlay=(-f "$here/compose.tls.yaml") ;;
  *) die "unknown --case $case_name (router, gcs-restart, split-networks, gcs-disconnect, tls)" ;;
esac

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
results="${results:-$repo/e2e-results/$label-$case_name}"
rm -rf "$results"
mkdir -p "$results/logs"
results="$(cd "$results" && pwd)"
export CAGETRACK_RESULTS="$results"
CAGETRACK_UID="$(id -u)"
CAGETRACK_GID="$(id -g)"
export CAGETRACK_UID CAGETRACK_GID

export CAGETRACK_MISSION_TIMEOUT="$timeout_s"
compose=("${COMPOSE[@]}" -p "$CAGETRACK_PROJECT" -f "$here/compose.yaml" "${overlay[@]}")
services=(zenoh-router mission-runner agent sim-bridge)
probes=()
[ "$case_name" = split-networks ] && probes=(ground-probe vehicle-probe)
services+=("${probes[@]}")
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

# ---- tls: the deployment's certificates, made by the image, never kept ------------------
certs_tmp=""
if [ "$case_name" = tls ]; then
  certs_tmp="$(mktemp -d "${TMPDIR:-/tmp}/cagetrack-certs.XXXXXX")"
  export CAGETRACK_CERTS="$certs_tmp/pki"
  if ! "$ENGINE" run --rm --network none --user "$CAGETRACK_UID:$CAGETRACK_GID" -v "$certs_tmp:/certs" "$IMAGE" \
      certs /certs/pki --names router,vehicle,gcs,sim,injector --host zenoh-router >"$results/logs/certs.log" 2>&1; then
    cat "$results/logs/certs.log" >&2
    rm -rf "$certs_tmp"
    log "making the certificates failed"
    exit 3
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
  for n in vehicle ground; do  # compose down may leave them (podman-compose 1.0.3)
    "$ENGINE" network rm "${CAGETRACK_PROJECT}_${n}" >/dev/null 2>&1
  done
  [ "$ENGINE" = podman ] && podman pod rm -f "pod_${CAGETRACK_PROJECT}" >/dev/null 2>&1
  [ -n "$certs_tmp" ] && rm -rf "$certs_tmp"
  return 0
}
trap teardown EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

tr=$(date +%s.%N)
log "starting $CAGETRACK_PROJECT ($case_name): mission $CAGETRACK_SCENARIO, results in $results"
# Created together, started in order (router, ground station, agent, sim bridge), each once
# the one before is healthy: podman-compose 1.0.3 ignores depends_on conditions.
if ! "${compose[@]}" up --no-start >"$results/logs/compose-up.log" 2>&1; then
  tail -30 "$results/logs/compose-up.log" >&2
  log "compose up failed"
  exit 3
fi
deadline=$(( $(date +%s) + timeout_s ))
# Health: Docker runs the compose healthcheck itself; Podman 4.3 schedules it with systemd
# timers, absent here, so it is run by hand (same command, from the compose file).
healthy() {
  if [ "$ENGINE" = podman ]; then
    podman healthcheck run "$(cname "$1")" >/dev/null 2>&1
  else
    [ "$(state "$1" Health.Status)" = healthy ]
  fi
}
# Docker: through compose, because docker-compose v1 attaches a container's second network
# (the router's) only when compose itself starts it; podman-compose attaches them at creation.
start_svc() {
  if [ "$ENGINE" = docker ]; then
    "${compose[@]}" up -d --no-deps "$1" >>"$results/logs/compose-up.log" 2>&1
  else
    "$ENGINE" start "$(cname "$1")" >>"$results/logs/compose-up.log" 2>&1
  fi
}
start_healthy() {  # start a service and wait until it is healthy; fails if it exits first
  start_svc "$1" || return 1
  while [ "$(date +%s)" -lt "$deadline" ]; do
    healthy "$1" && return 0
    [ "$(state "$1" Status)" = running ] || return 1
    sleep 0.5
  done
  return 1
}
health_s="{"
started=1
for s in zenoh-router mission-runner agent sim-bridge; do
  if ! start_healthy "$s"; then
    log "$s never became healthy ($(state "$s" Status))"
    started=0
    break
  fi
  log "$s healthy after $(elapsed "$tr") s"
  health_s+="\"$s\": $(elapsed "$tr"), "
done
health_s="${health_s%, }}"
[ "$health_s" = "}" ] && health_s="{}"
for p in "${probes[@]}"; do start_svc "$p"; done

# Wait (within the deadline, while the ground station runs) for the ground station's handoff
# event; true once it came.
wait_handoff() {
  local ev="$results/mission/events-01.jsonl"
  while [ "$(date +%s)" -lt "$deadline" ] && ! grep -q '"text": "handoff' "$ev" 2>/dev/null; do
    [ "$(state mission-runner Status)" = running ] || break
    sleep 0.5
  done
  grep -q '"text": "handoff' "$ev" 2>/dev/null
}

# gcs-restart: once the vehicle has handed off to cage tracking and settled (the handoff
# event + --settle S of wall time; real time, so wall = mission time), stop the ground
# station's container for $gap_s s, then start the same container again.
restart_json=null
if [ "$started" -eq 1 ] && [ "$case_name" = gcs-restart ]; then
  settle_wait="${CAGETRACK_RESTART_AFTER_HANDOFF_S:-32}"
  if wait_handoff; then
    sleep "$settle_wait"
    ts=$(date +%s.%N)
    log "stopping the ground station (mission-runner) for ${gap_s} s"
    "$ENGINE" stop -t 10 "$(cname mission-runner)" >>"$results/logs/restart.log" 2>&1
    first_rc=$(state mission-runner ExitCode)
    "$ENGINE" logs "$(cname mission-runner)" >"$results/logs/mission-runner-before-stop.log" 2>&1
    sleep "$gap_s"
    log "starting the ground station again (stopped $(elapsed "$ts") s; first run exited $first_rc)"
    "$ENGINE" start "$(cname mission-runner)" >>"$results/logs/restart.log" 2>&1
    restart_json="{\"stopped_s\": $(elapsed "$ts"), \"first_run_exit\": $first_rc, \"after_handoff_s\": $settle_wait}"
  else
    log "no handoff event from the ground station: cannot stage the restart"
    started=0
  fi
fi

# gcs-disconnect: 8 s after the hand-off (real time), cut the ground station's container off
# its network for $gap_s s, then connect it again; the vehicle side never notices but by the
# missing ground heartbeats.
disconnect_json=null
if [ "$started" -eq 1 ] && [ "$case_name" = gcs-disconnect ]; then
  net="${CAGETRACK_PROJECT}_ground"
  if wait_handoff; then
    sleep "${CAGETRACK_DISCONNECT_AFTER_HANDOFF_S:-8}"
    ts=$(date +%s.%N)
    log "disconnecting the ground station (mission-runner) from $net for ${gap_s} s"
    if "$ENGINE" network disconnect "$net" "$(cname mission-runner)" >>"$results/logs/disconnect.log" 2>&1; then
      sleep "$gap_s"
      log "connecting the ground station again (cut $(elapsed "$ts") s)"
      if ! "$ENGINE" network connect "$net" "$(cname mission-runner)" >>"$results/logs/disconnect.log" 2>&1; then
        log "could not connect the ground station again (log: $results/logs/disconnect.log)"
        started=0
      fi
      disconnect_json="{\"cut_s\": $(elapsed "$ts"), \"network\": \"$net\"}"
    else
      log "could not disconnect the ground station (log: $results/logs/disconnect.log)"
      started=0
    fi
  else
    log "no handoff event from the ground station: cannot stage the cut"
    started=0
  fi
fi

timed_out=0
if [ "$started" -eq 1 ]; then
  for s in mission-runner sim-bridge "${probes[@]}"; do
    while [ "$(state "$s" Status)" != exited ]; do
      if [ "$(state "$s" Status)" = missing ]; then break; fi
      if [ "$(date +%s)" -ge "$deadline" ]; then timed_out=1; break 2; fi
      # a vehicle side that died mid-mission: no need to wait for the ground station's timeouts
      if [ "$(state sim-bridge Status)" = exited ] && [ "$(state sim-bridge ExitCode)" != 0 ]; then break 2; fi
      if [ "$(state agent Status)" = exited ] && [ "$(state sim-bridge Status)" != exited ]; then break 2; fi
      sleep 1
    done
  done
fi
run_s=$(elapsed "$tr")
# Exit code of a finished container; null for one still running (or never created).
code() { if [ "$(state "$1" Status)" = exited ]; then state "$1" ExitCode; else echo null; fi; }
mission_rc=$(code mission-runner)
sim_rc=$(code sim-bridge)
[ "$timed_out" -eq 1 ] && log "time limit of ${timeout_s} s reached"

verdict=$mission_rc
pipeline_ok=1
why=""
[ "$started" -eq 1 ] || { pipeline_ok=0; why+=" start/health"; }
[ "$timed_out" -eq 0 ] || { pipeline_ok=0; why+=" time-limit"; }
[ "$sim_rc" = 0 ] || { pipeline_ok=0; why+=" sim-bridge-exit-$sim_rc"; }
probe_json="{"
for p in "${probes[@]}"; do
  prc=$(code "$p")
  probe_json+="\"$p\": $prc, "
  [ "$prc" = 0 ] || { pipeline_ok=0; why+=" $p-exit-$prc"; }
done
probe_json="${probe_json%, }}"
[ "$probe_json" = "}" ] && probe_json="{}"
case "$mission_rc" in 0|1|2) ;; *) pipeline_ok=0; why+=" mission-runner-exit-$mission_rc" ;; esac
[ "$pipeline_ok" -eq 1 ] || verdict=3

# gcs-restart's own checks, on what the run left (in a throw-away container, no network).
restart_check=null
if [ "$case_name" = gcs-restart ] && [ "$pipeline_ok" -eq 1 ]; then
  set +e
  "$ENGINE" run --rm --network none --user "$CAGETRACK_UID:$CAGETRACK_GID" -v "$results:/results" \
    -v "$CAGETRACK_MISSIONS:/missions:ro" "$IMAGE" gcs check-restart /results/mission \
    --scenario "$CAGETRACK_SCENARIO" --trace /results/vehicle/sim-trace.csv --min-gap "$(( gap_s / 2 ))" \
    >"$results/logs/check-restart.log" 2>&1
  restart_check=$?
  set -e
  cat "$results/logs/check-restart.log" >&2
  if [ "$restart_check" -ne 0 ] && [ "$verdict" -eq 0 ]; then verdict=1; fi
fi

# gcs-disconnect's own checks: the failsafe on time in both recordings, and the truth.
failsafe_check=null
if [ "$case_name" = gcs-disconnect ] && [ "$pipeline_ok" -eq 1 ]; then
  set +e
  "$ENGINE" run --rm --network none --user "$CAGETRACK_UID:$CAGETRACK_GID" -v "$results:/results" \
    -v "$CAGETRACK_MISSIONS:/missions:ro" "$IMAGE" gcs check-failsafe /results/mission \
    --scenario "$CAGETRACK_SCENARIO" --trace /results/vehicle/sim-trace.csv \
    --vehicle-log /results/vehicle/vehicle.csv --min-gap 3 >"$results/logs/check-failsafe.log" 2>&1
  failsafe_check=$?
  set -e
  cat "$results/logs/check-failsafe.log" >&2
  if [ "$failsafe_check" -ne 0 ] && [ "$verdict" -eq 0 ]; then verdict=1; fi
fi

# tls's own checks, in the router's log: each role came in over TLS, nothing of theirs denied.
tls_check=null
if [ "$case_name" = tls ] && [ "$pipeline_ok" -eq 1 ]; then
  "$ENGINE" logs "$(cname zenoh-router)" >"$results/logs/zenoh-router.log" 2>&1 || true
  tls_check=0
  for role in gcs vehicle sim; do
    grep -q "Accepted TLS connection.*Common Name: $role\." "$results/logs/zenoh-router.log" \
      || { log "tls: the router never accepted the $role certificate"; tls_check=1; }
  done
  if grep -q "ACL denied" "$results/logs/zenoh-router.log"; then
    grep "ACL denied" "$results/logs/zenoh-router.log" | head -5 >&2
    log "tls: the router denied the mission's own traffic"; tls_check=1
  fi
  if [ "$tls_check" -ne 0 ] && [ "$verdict" -eq 0 ]; then verdict=1; fi
fi

cat >"$results/e2e.json" <<JSON
{
  "engine": "$ENGINE",
  "compose": "${COMPOSE[*]}",
  "image": "$IMAGE",
  "scenario": "$CAGETRACK_SCENARIO",
  "base_s": $base_s,
  "build_s": $build_s,
  "case": "$case_name",
  "healthy_after_s": $health_s,
  "restart": $restart_json,
  "restart_check": $restart_check,
  "disconnect": $disconnect_json,
  "failsafe_check": $failsafe_check,
  "tls_check": $tls_check,
  "run_s": $run_s,
  "timed_out": $([ "$timed_out" -eq 1 ] && echo true || echo false),
  "exit_codes": {"mission-runner": $mission_rc, "sim-bridge": $sim_rc, "probes": $probe_json},
  "pipeline_problems": "${why# }",
  "verdict": $verdict,
  "total_s": $(elapsed "$t0")
}
JSON
teardown
trap - EXIT
[ -n "$why" ] && log "pipeline problems:$why"
if [ "$mission_rc" = null ]; then
  log "mission-runner had not finished; run ${run_s} s, total $(elapsed "$t0") s"
else
  log "mission-runner exit $mission_rc; run ${run_s} s, total $(elapsed "$t0") s"
fi
if [ -f "$results/mission/report.md" ]; then
  grep -E '^- ' "$results/mission/report.md" | sed 's/^- /  criterion: /' >&2 || true
fi
[ "$restart_check" = null ] || log "restart checks (cagetrack gcs check-restart): exit $restart_check"
[ "$failsafe_check" = null ] || log "failsafe checks (cagetrack gcs check-failsafe): exit $failsafe_check"
[ "$tls_check" = null ] || log "tls checks (router log: roles accepted, no ACL denial): exit $tls_check"
case "$verdict" in
  0) log "PASS: mission $label met its criteria (results: $results)" ;;
  1) log "FAIL: mission $label failed its criteria (report: $results/mission/report.md)" ;;
  2) log "FAIL: mission $label refused its input (log: $results/logs/mission-runner.log)" ;;
  *) log "ERROR: the containerized pipeline failed (logs: $results/logs/)" ;;
esac
exit "$verdict"
