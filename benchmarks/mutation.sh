#!/usr/bin/env bash
# Mutation testing of the control core and the message layer (issue 15, item 6); not run in CI.
#
#   bash benchmarks/mutation.sh                # every target, then the scores
#   bash benchmarks/mutation.sh modes messages # some targets (controllers, modes, messages, params)
#   bash benchmarks/mutation.sh --report       # only print the scores of the last run
#   bash benchmarks/mutation.sh --survivors    # the scores and every mutant not killed
#
# mutmut (pinned in pyproject's `mutation` extra) goes into a venv of its own ($MUTMUT_VENV,
# default /tmp/cagetrack-mutvenv) that sees the project's interpreter's packages through a .pth
# file, so nothing is reinstalled. What is mutated and which tests run: pyproject's [tool.mutmut].
# Workers: $JOBS (default 2; the machine is shared). About 0.5 mutants/s with 2 workers on a busy
# 2-core machine: the whole set (about 1800 mutants) takes about an hour.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
VENV=${MUTMUT_VENV:-/tmp/cagetrack-mutvenv}
JOBS=${JOBS:-2}

report_args=()
targets=()
for arg in "$@"; do
    case "$arg" in
        --report) report_only=1 ;;
        --survivors) report_args+=(--survivors); report_only=${report_only:-0} ;;
        controllers|modes|messages|params) targets+=("$arg") ;;
        *) echo "unknown argument: $arg (controllers, modes, messages, params, --report, --survivors)" >&2; exit 2 ;;
    esac
done

if [ "${report_only:-0}" != 1 ]; then
    pin=$("$PYTHON" -c 'import tomllib; print(tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]["mutation"][0])')
    if ! "$VENV/bin/mutmut" --version 2>/dev/null | grep -q "${pin#mutmut==}"; then
        "$PYTHON" -m venv "$VENV"
        # the project's own packages (numpy, pymavlink, pytest ...) without reinstalling them
        "$PYTHON" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])' \
            > "$VENV/lib/python$("$PYTHON" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')/site-packages/_project.pth"
        "$VENV/bin/pip" install -q "$pin"
    fi
    [ ${#targets[@]} -gt 0 ] || targets=(controllers modes messages params)
    for t in "${targets[@]}"; do
        case "$t" in
            controllers) globs=("vehicle_agent.controllers.*") ;;
            modes) globs=("vehicle_agent.modes.*") ;;
            messages) globs=("cagetrack.messages.*") ;;
            params) globs=("cagetrack.params.*" "vehicle_agent.params.*") ;;
        esac
        echo "== mutmut run ${globs[*]}"
        mkdir -p mutants
        # explicit names: mutmut re-tests these mutants even when it holds a result for them
        "$VENV/bin/mutmut" run --max-children "$JOBS" "${globs[@]}" > "mutants/run-$t.log" 2>&1 \
            || { tail -c 2000 "mutants/run-$t.log"; exit 1; }
        grep -a "mutations/second" "mutants/run-$t.log" || true
    done
fi
"$PYTHON" benchmarks/mutation_report.py "${report_args[@]}"
