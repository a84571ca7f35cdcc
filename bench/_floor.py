"""The machine's own timing floor: the loop's scheduler with nothing in the cycle.

``python -m bench._floor DURATION_S RATE_HZ [--spin-us US] [--realtime]`` runs
:class:`gateway.rt.Periodic` (the loop's scheduler: sleep, then spin to the
deadline, gc off) with an empty cycle for ``DURATION_S`` and prints its
missed deadlines and lateness as one JSON object. ``hilgw bench loop`` runs it
as a separate process *alongside* each phase, so the loop's figures and the
floor's come from the same minutes of the same machine: a stall of the VM
(this one has 15–30 ms stalls a few times a minute) shows in both, and the
ratio of the two says what the loop adds to it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from gateway.rt import Periodic, try_realtime


def measure(duration_s: float, rate_hz: float, spin_us: float) -> dict[str, float | int]:
    periodic = Periodic(rate_hz, spin_us=spin_us)
    t_end = time.perf_counter() + duration_s
    stats = periodic.run(
        lambda _slot, _deadline: None, should_stop=lambda: time.perf_counter() > t_end
    )
    return {
        "cycles": stats.cycles,
        "missed_deadlines": stats.missed_deadlines,
        "missed_deadline_ratio": round(stats.missed_ratio, 6),
        "lateness_us_p99": round(stats.percentile_us("lateness", 99), 2),
        "lateness_us_max": round(stats.lateness_max_ns / 1e3, 2),
        "max_consecutive_misses": stats.max_consecutive_misses,
    }


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench._floor", description=__doc__)
    parser.add_argument("duration_s", type=float)
    parser.add_argument("rate_hz", type=float)
    parser.add_argument("--spin-us", type=float, default=300.0)
    parser.add_argument("--realtime", action="store_true", help="SCHED_FIFO if permitted")
    args = parser.parse_args(argv)
    sched = try_realtime() if args.realtime else "normal"
    out = {"scheduling": sched, **measure(args.duration_s, args.rate_hz, args.spin_us)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
