#!/usr/bin/env bash
# Installed, it runs: a regular (non-editable) install of this repo into a fresh venv, then the
# `cagetrack` command from an empty folder, using the installed package only.
#
#   tests/install_check.sh            # for .ci/run; exit 0 = every check passed
#   PYTHON=python3.12 tests/install_check.sh
#   KEEP=1 tests/install_check.sh     # keep the temp folder (venv, logs, runs/) for a look
#
# Steps: copy the repo's sources (tracked and new files, nothing ignored: no build/ or
# *.egg-info left over from an earlier build can leak into the wheel) to a temp folder; a fresh
# venv (no system site-packages); `pip install` of that copy with its pinned dependencies (pip
# may reuse its cache); then, from an empty folder with PYTHONPATH unset:
#   - cagetrack, vehicle_agent, sim_bridge, gcs and the bundled scenario/mission files are
#     imported/found inside the venv's site-packages, not in the repo;
#   - `cagetrack sim sea-trial` prints the handoff at 40.000 s;
#   - `cagetrack scenarios` lists the bundled scenarios;
#   - `cagetrack gcs mission sea-trial` reads the bundled mission by name;
#   - `cagetrack demo` (three processes over Zenoh on loopback) exits 0 and writes runs/ there.
# Any failure: a message saying which check, the command's output, exit 1.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
t_start=$(date +%s)
tmp="$(mktemp -d "${TMPDIR:-/tmp}/cagetrack-install.XXXXXX")"
cleanup() { if [ "${KEEP:-0}" = 1 ]; then echo "[install-check] kept $tmp"; else rm -rf "$tmp"; fi; }
trap cleanup EXIT

log() { echo "[install-check] $(( $(date +%s) - t_start )) s: $*"; }
die() { echo "[install-check] FAILED: $*" >&2; exit 1; }

# The repo's code must not win over the install (PYTHONPATH, or `-m` with the repo as cwd).
unset PYTHONPATH PYTHONHOME VIRTUAL_ENV

log "copying the sources of $repo to $tmp/src"
mkdir -p "$tmp/src"
if git -C "$repo" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
  # tracked and untracked-but-not-ignored files that exist (a deleted tracked file is skipped)
  (cd "$repo" && git ls-files -z --cached --others --exclude-standard \
    | while IFS= read -r -d '' f; do [ -f "$f" ] && printf '%s\0' "$f"; done \
    | tar --null -T - -cf -) | tar -xf - -C "$tmp/src"
else
  tar -C "$repo" --exclude=.git --exclude=.venv --exclude=build --exclude='*.egg-info' --exclude=runs \
    --exclude=__pycache__ -cf - . | tar -xf - -C "$tmp/src"
fi

venv="$tmp/venv"
log "fresh venv $venv ($("$python" --version 2>&1))"
"$python" -m venv "$venv"
vpy="$venv/bin/python"
log "pip install $tmp/src (non-editable, pinned dependencies from pyproject.toml)"
"$vpy" -m pip install -q "$tmp/src" >"$tmp/pip.log" 2>&1 || { cat "$tmp/pip.log" >&2; die "pip install"; }
log "installed: $("$vpy" -m pip show cagetrack 2>/dev/null | grep -E '^(Name|Version|Location):' | tr '\n' ' ')"
[ -x "$venv/bin/cagetrack" ] || die "no $venv/bin/cagetrack entry point"

work="$tmp/empty"
mkdir -p "$work"
cd "$work"
[ -z "$(ls -A .)" ] || die "$work is not empty"
case "$(pwd -P)/" in "$(cd "$repo" && pwd -P)/"*) die "the working folder $work is inside the repo";; esac
export PATH="$venv/bin:$PATH"
log "working folder $work (empty, outside the repo); cagetrack is $(command -v cagetrack)"

site="$("$vpy" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
log "checking that the installed files are used (site-packages: $site)"
where="$("$vpy" - <<'EOF'
import cagetrack
import gcs
import sim_bridge
import vehicle_agent
from cagetrack.mission import find_mission
from cagetrack.scenario import find_scenario, list_scenarios

for mod in (cagetrack, vehicle_agent, sim_bridge, gcs):
    print(mod.__file__)
print(find_scenario("sea-trial"))
print(find_mission("sea-trial"))
print(len(list_scenarios()))
EOF
)" || die "importing the installed packages"
echo "$where" | sed 's/^/    /'
n_scenarios="$(echo "$where" | tail -n 1)"
while IFS= read -r f; do
  case "$(cd "$(dirname "$f")" && pwd -P)/" in
    "$(cd "$site" && pwd -P)/"*) ;;
    *) die "$f is not inside the venv's site-packages $site" ;;
  esac
  [ -f "$f" ] || die "$f does not exist"
done < <(echo "$where" | head -n -1)
n_repo="$(find "$repo/cagetrack/data/scenarios" -maxdepth 1 -name '*.toml' | wc -l)"
[ "$n_scenarios" -eq "$n_repo" ] || die "the install bundles $n_scenarios scenarios, the repo has $n_repo"

run() {  # run NAME CMD...: the command's output in $tmp/NAME.log; fail on a non-zero exit
  local name="$1"; shift
  local t0=$(date +%s) rc=0
  timeout 600 "$@" >"$tmp/$name.log" 2>&1 || rc=$?
  [ "$rc" -eq 0 ] || { cat "$tmp/$name.log" >&2; die "$* exited $rc"; }
  log "$* ok ($(( $(date +%s) - t0 )) s)"
}

run sim cagetrack sim sea-trial
grep -q "handoff at" "$tmp/sim.log" && grep -q "40.000 s" "$tmp/sim.log" \
  || { cat "$tmp/sim.log" >&2; die "cagetrack sim sea-trial did not print the handoff at 40.000 s"; }

run scenarios cagetrack scenarios
for name in sea-trial fig10 ident-excitation; do
  grep -q -- "$name" "$tmp/scenarios.log" || { cat "$tmp/scenarios.log" >&2; die "cagetrack scenarios lacks $name"; }
done

run mission cagetrack gcs mission sea-trial
grep -q "0: hold_depth duration 40 s depth 3 m" "$tmp/mission.log" \
  || { cat "$tmp/mission.log" >&2; die "cagetrack gcs mission sea-trial did not print its items"; }

run demo cagetrack demo
sed 's/^/    /' "$tmp/demo.log"
trace="$(find "$work/runs" -name trace.csv 2>/dev/null | head -n 1)"
[ -n "$trace" ] || die "cagetrack demo wrote no runs/*/trace.csv in $work"
log "demo wrote $(find "$work/runs" -type f | wc -l) files under $work/runs ($(wc -l <"$trace") lines in ${trace#"$work"/})"

log "PASSED: non-editable install in a fresh venv; sim, scenarios, mission and demo ran from an empty folder"
