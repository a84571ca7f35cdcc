"""A late cycle costs no more than a normal one: the loop recovers from a slow stretch.

The loop's own scheduler (:class:`gateway.rt.Periodic`) runs on simulated time: sleeping
advances the clock, and each cycle advances it by what its work costs on a host whose
speed the test sets (a cost per call of the expensive parts: the IK, the flight stage, the
deck allocation, plus a fixed part). So a stall of the host and a host at a third of its
speed are reproduced exactly, on any machine.
"""

from __future__ import annotations

import pytest

from bench._perfect_cell import PerfectCell
from gateway.loop import Mode
from gateway.rt import Periodic
from hilmsg.command import CommandKind
from hilmsg.loop import LOOP_STAGES, LoopStatus
from hilmsg.mission import Phase

# Cost of one call on this simulated host at full speed, ns: a cycle of ~1.2 ms.
COST_NS = {"ik": 400_000, "flight": 300_000, "allocation": 100_000}
BASE_NS = 400_000


class SimulatedHost:
    """Simulated time for a cycle: ``slowdown(t_s)`` scales its cost; ``stall(t_s)`` adds a
    one-off stall (ns) at the first cycle after ``t_s`` seconds of host time."""

    def __init__(self, slowdown=lambda _t: 1.0, stalls=()) -> None:
        self.now_ns = 0
        self.slowdown = slowdown
        self.stalls = sorted(stalls)
        self.calls = dict.fromkeys(COST_NS, 0)

    def clock(self) -> int:
        return self.now_ns

    def sleep(self, s: float) -> None:
        self.now_ns += max(0, round(s * 1e9))

    def charge(self) -> dict[str, int]:
        """Advance the clock by the cycle's cost; returns its calls."""
        cost = BASE_NS + sum(COST_NS[k] * n for k, n in self.calls.items())
        self.now_ns += round(cost * self.slowdown(self.now_ns / 1e9))
        if self.stalls and self.now_ns / 1e9 >= self.stalls[0][0]:
            self.now_ns += int(self.stalls.pop(0)[1])
        calls, self.calls = self.calls, dict.fromkeys(COST_NS, 0)
        return calls


def _counted(host: SimulatedHost, name: str, fn):
    def wrapper(*args, **kwargs):
        host.calls[name] += 1
        return fn(*args, **kwargs)

    return wrapper


def fly(host: SimulatedHost, limit_s: float = 60.0):
    """Fly paper on the simulated host; returns (cell, periodic, per-cycle (slots, calls))."""
    cell = PerfectCell(clock=host.clock)
    assert cell.select("paper") == ""
    loop = cell.loop
    loop.ik.step = _counted(host, "ik", loop.ik.step)
    loop.allocator = _counted(host, "allocation", loop.allocator)
    periodic = Periodic(250.0, spin_us=0.0, gc_off=False, clock_ns=host.clock, sleep=host.sleep)
    loop.stats = periodic.stats
    cycles: list[tuple[int, dict[str, int]]] = []
    last = [None]
    armed = [False]

    def step(slot: int, deadline_ns: int) -> None:
        cell.now_ns = deadline_ns
        cell.feedback()
        if not armed[0]:
            cell.command(CommandKind.ARM, "paper")
            armed[0] = True
        flight = loop.flight
        if flight is not None and not hasattr(flight, "_counted"):
            flight.step = _counted(host, "flight", flight.step)
            flight._counted = True
        loop.cycle(slot, deadline_ns)
        slots = 1 if last[0] is None else slot - last[0]
        last[0] = slot
        cycles.append((slots, host.charge()))

    periodic.run(
        step,
        should_stop=lambda: loop.mode in (Mode.DONE, Mode.ABORTED) or host.now_ns > limit_s * 1e9,
    )
    return cell, periodic, cycles


def _landed(cell: PerfectCell) -> bool:
    return any(e.to_phase == Phase.TOUCHDOWN for e in cell.events)


def test_after_skipped_periods_the_costly_parts_run_once_and_the_loop_recovers():
    # A 30 ms stall of the host 5 s in, while the host runs at a third of its speed from
    # 5 s to 8 s: a cycle then costs 3.6 ms of the 4 ms period.
    host = SimulatedHost(slowdown=lambda t: 3.0 if 5.0 <= t < 8.0 else 1.0, stalls=[(5.0, 30e6)])
    cell, periodic, cycles = fly(host)
    # The stall and its cycle (33.6 ms) skipped 8 periods; the next cycle integrated
    # all of them...
    assert max(slots for slots, _ in cycles) == 9
    # ... at the cost of one cycle: one IK step, one flight step, one allocation, always.
    flying = [calls for slots, calls in cycles if calls["flight"]]
    assert flying and all(c == {"ik": 1, "flight": 1, "allocation": 1} for c in flying)
    # It recovered at once: the stall is the longest run of misses; the flight landed.
    assert periodic.stats.max_consecutive_misses == 8
    assert cell.loop.mode == Mode.DONE, cell.loop.detail
    assert _landed(cell)
    assert cell.loop.t_s == pytest.approx(20.0, abs=0.01)  # no time lost: all integrated


def test_a_loop_frozen_longer_than_overrun_abort_ms_aborts_and_says_so():
    host = SimulatedHost(stalls=[(6.0, 250e6)])  # 250 ms without a cycle, in flight
    cell, _periodic, _cycles = fly(host)
    assert cell.loop.mode == Mode.ABORTED
    assert "no cycle on time for 248 ms" in cell.loop.detail
    assert "loop.overrun_abort_ms = 200" in cell.loop.detail


def test_a_stall_shorter_than_overrun_abort_ms_is_ridden_out():
    host = SimulatedHost(stalls=[(6.0, 150e6)])
    cell, periodic, cycles = fly(host, limit_s=7.0)
    assert periodic.stats.max_consecutive_misses == 37
    assert cell.loop.mode == Mode.FLYING, cell.loop.detail
    assert all(slots == 1 for slots, _ in cycles[-200:])  # back on every period


def test_the_status_names_the_stage_a_long_cycle_was_spent_in():
    cell = PerfectCell()
    assert cell.select("paper") == ""
    loop = cell.loop
    timer = [0]

    def read() -> int:
        timer[0] += 1_000  # every reading 1 µs later
        return timer[0]

    loop.timer_ns = read
    real_ik = loop.ik.step
    slow = [False]

    def ik_step(*args, **kwargs):
        if slow[0]:
            timer[0] += 3_000_000  # 3 ms spent in the IK
        return real_ik(*args, **kwargs)

    loop.ik.step = ik_step
    statuses: list[LoopStatus] = []
    cell.bus.subscribe(cell.keys.loop_status, LoopStatus, lambda m, _t: statuses.append(m))
    cell.command(CommandKind.ARM, "paper")
    slot = 0
    while loop.mode != Mode.FLYING:
        cell.step(slot)
        slot += 1
    slow[0] = True
    for _ in range(60):  # more than one status period (0.2 s)
        cell.step(slot)
        slot += 1
    last = statuses[-1]
    ik = LOOP_STAGES.index("ik")
    assert 3000.0 <= last.stage_us_max[ik] < 3100.0
    assert last.stage_us_mean[ik] >= 3000.0
    assert max(last.stage_us_max) == last.stage_us_max[ik]
    assert last.compute_us_max >= 3000.0
