"""Child process of the recorder crash test: records a steady stream until it is killed.

Usage: python -m tests.gateway.recorder_child DIR FLUSH_PERIOD_S
Prints ``ready <mcap path>`` then ``pub <seq> <monotonic_ns>`` after every 10th message.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from gateway.recorder import Recorder
from hilmsg.bus import InMemoryBus
from hilmsg.keys import Keys
from tests.gateway.fake_cell import loop_state


def main() -> None:
    directory, period = Path(sys.argv[1]), float(sys.argv[2])
    keys = Keys("lab")
    bus = InMemoryBus()
    rec = Recorder(bus, keys, directory, flush_period_s=period)
    run_dir = rec.start("crash")
    print(f"ready {run_dir / 'recording.mcap'}", flush=True)
    pub = bus.publisher(keys.loop_state, type(loop_state(0)))
    seq = 0
    next_t = time.monotonic()
    while True:  # 1 kHz until SIGKILL
        pub.put(loop_state(seq, t=seq * 1e-3))
        if seq % 10 == 0:
            print(f"pub {seq} {time.monotonic_ns()}", flush=True)
        seq += 1
        next_t += 1e-3
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


if __name__ == "__main__":
    main()
