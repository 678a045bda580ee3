"""Signing benchmark: lockstep speed of the sea-trial mission with and without MAVLink 2 signing, side by side.

Three real processes on loopback each run (gcs.station.launch.start_system); with signing, every
link signs what it sends (pymavlink) and verifies what it receives (cagetrack.signing, HMAC-SHA256
verify first), with a key made for the run (gcs.station.demo.signing_args, as `cagetrack demo
--signing`). Speed: the 1200 steps divided by the sim bridge's wall time from the first step to
the last (process start-up excluded), median of ``--runs`` runs, the two variants interleaved.
The cost of the check alone (no processes) is printed too, and each run's figure: on a shared
machine the spread between runs is often larger than the cost of signing.

Usage: ``.venv/bin/python benchmarks/bench_signing.py [--runs 3] [--transports udp,zenoh]``
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from cagetrack import signing as sg  # noqa: E402
from gcs.station.demo import signing_args  # noqa: E402
from gcs.station.launch import start_system, transport_string  # noqa: E402

STEPS = 1200  # the 150 s sea-trial at 8 Hz


def steps_per_s(kind: str, out: Path, signed: bool) -> float:
    """Lockstep steps per wall second of one sea-trial run."""
    gcs_a: tuple[str, ...] = ()
    agent_a: tuple[str, ...] = ()
    sim_a: tuple[str, ...] = ()
    if signed:
        gcs_a, agent_a, sim_a, _ = signing_args(out)
    system = start_system(transport_string(kind), out, "sea-trial", gcs_args=gcs_a, agent_args=agent_a,
                          sim_args=sim_a)
    try:
        if system.wait_sim(300.0) != 0:
            raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
    finally:
        system.close()
    m = re.search(r"stepping took ([0-9.]+) s wall", system.log_path("sim").read_text())
    assert m is not None
    return STEPS / float(m.group(1))


def check_cost_us(n: int = 20000) -> float:
    """Microseconds per verify-first check of a signed HIL_SENSOR-sized frame."""
    key = sg.generate_key()
    tx = mavlink.MAVLink(None, 1, 220)
    st = sg.SigningState(key)
    st.configure_tx(tx, 1)
    msg = mavlink.MAVLink_hil_sensor_message(1, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 1013.0, 0, -3.0, 15.0, 0x810, 0)
    frames = [bytes(msg.pack(tx)) for _ in range(n)]
    t0 = time.perf_counter()
    for f in frames:
        st.check(f)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--transports", default="udp,zenoh")
    args = ap.parse_args()
    kinds = [k for k in args.transports.split(",") if k]
    print(f"lockstep, 150 s sea-trial mission ({STEPS} steps), median of {args.runs} runs, steps/s")
    print(f"{'transport':<10} {'unsigned':>10} {'signed':>10} {'signed/unsigned':>16}")
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for kind in kinds:
            res: dict[bool, list[float]] = {False: [], True: []}
            for i in range(args.runs):
                for signed in (False, True):  # interleaved: load drifts affect both alike
                    res[signed].append(steps_per_s(kind, tmp / f"{kind}-{i}-{int(signed)}", signed))
            plain, signed_ = statistics.median(res[False]), statistics.median(res[True])
            print(f"{kind:<10} {plain:>10.1f} {signed_:>10.1f} {signed_ / plain:>16.2f}   runs: unsigned "
                  f"{', '.join(f'{v:.0f}' for v in res[False])}; signed {', '.join(f'{v:.0f}' for v in res[True])}",
                  flush=True)
    print(f"verify-first check alone: {check_cost_us():.1f} us per frame")


if __name__ == "__main__":
    main()
