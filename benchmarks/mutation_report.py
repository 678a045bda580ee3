"""Print the mutation score per module from mutmut's result files (mutants/**/*.py.meta).

Run by ``benchmarks/mutation.sh`` after ``mutmut run``; usable alone to re-print the last scores:

    python benchmarks/mutation_report.py [--survivors]

Score = killed (tests failed, or timed out) / total mutants of the module; "no tests" (no selected
test calls the mutated function) and survivors both count against it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

#: mutmut 3.8 exit codes (mutmut/stats.py status_by_exit_code).
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped",
          36: "timeout", 24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout", 37: "type check",
          None: "not checked"}

#: The four targets (issue 15, item 6), as paths under mutants/.
TARGETS = {
    "vehicle_agent/controllers": ["vehicle_agent/controllers/"],
    "vehicle_agent/modes": ["vehicle_agent/modes/"],
    "cagetrack/messages.py": ["cagetrack/messages.py"],
    "parameter store": ["cagetrack/params.py", "vehicle_agent/params.py"],
}


def load(root: Path) -> dict[str, dict[str, int | None]]:
    """Exit code per mutant name, per source file (relative path) under ``root`` (the mutants/ folder)."""
    out = {}
    for meta in sorted(root.rglob("*.py.meta")):
        data = json.loads(meta.read_text())
        out[str(meta.relative_to(root))[: -len(".meta")]] = data.get("exit_code_by_key", {})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", type=Path, default=Path("mutants"), help="mutmut's mutants/ folder")
    ap.add_argument("--survivors", action="store_true", help="also list every mutant not killed")
    ns = ap.parse_args(argv)
    if not ns.mutants.is_dir():
        print(f"no {ns.mutants}/: run `mutmut run` first (benchmarks/mutation.sh)", file=sys.stderr)
        return 2
    results = load(ns.mutants)
    print(f"{'target':28s} {'killed':>7s} {'total':>6s} {'score':>7s} {'survived':>9s} {'timeout':>8s} "
          f"{'no tests':>9s} {'unchecked':>10s}")
    all_killed = all_total = 0
    for target, prefixes in TARGETS.items():
        counts: Counter[str] = Counter()
        names = []
        for path, codes in results.items():
            if any(path.startswith(p) for p in prefixes):
                for name, code in codes.items():
                    status = STATUS.get(code, "suspicious")
                    counts[status] += 1
                    if status not in ("killed", "timeout"):
                        names.append((status, name))
        total = sum(counts.values()) - counts["skipped"]
        killed = counts["killed"] + counts["timeout"]
        all_killed, all_total = all_killed + killed, all_total + total
        score = f"{100.0 * killed / total:6.1f}%" if total else "    -"
        print(f"{target:28s} {killed:7d} {total:6d} {score:>7s} {counts['survived']:9d} {counts['timeout']:8d} "
              f"{counts['no tests']:9d} {counts['not checked']:10d}")
        if ns.survivors:
            for status, name in sorted(names, key=lambda x: x[1]):
                print(f"    {status:11s} {name}")
    if all_total:
        print(f"{'all four':28s} {all_killed:7d} {all_total:6d} {100.0 * all_killed / all_total:6.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
