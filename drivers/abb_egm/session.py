"""EGM sessions and link statistics of one robot controller (the endpoint thread's bookkeeping).

A *session* is one run of the controller's seqno counter (it restarts at 0 per
EGM session). A new session is declared on

* the first datagram;
* a seqno jump back by more than ``reorder_window`` (a reordered datagram is
  never that late);
* a seqno that is a duplicate or late after the robot was silent for
  ``session_gap_s`` (a RAPID restart takes far longer than any reordering);
* seqno 0 again once the counter has passed 16 (a duplicate or a reordering of
  datagram 0 is never 64 ms late; a restarted counter sends exactly that).

A seqno going from 2³² − 1 to 0 is the counter's wrap, not a session. A
*motion start* is the MCI state entering RUNNING (EGMRunJoint started): the
robot's reference restarts there, so the driver holds and ramps in again.

The sensor's own header counter (:meth:`LinkState.next_seqno`) runs from 0 per
session, +1 per message; ``tm`` is milliseconds since the session started.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from drivers.abb_egm.codec import EgmCodec, RobotDatagram
from hilmsg.robot import MciState, MotorState, RapidState
from hilmsg.stats import PeriodStats, SequenceTracker

UINT32 = 2**32
# A seqno 0 behind a counter past this is a restart: a network duplicate or reordering
# of datagram 0 does not arrive 16 cycles (64 ms) late.
RESTART_MIN_SEQNO = 16
# Arrival periods kept for rate and jitter: ~2 s at 250 Hz. Health reads them twice a
# second; a short window keeps that cheap (the reader holds the interpreter lock meanwhile).
PERIOD_WINDOW = 512


@dataclass(frozen=True, slots=True)
class Arrival:
    """How one valid datagram was classified."""

    kind: str  # "new", "session", "dup", "late"
    motion_start: bool = False
    # The robot's cycles since the last fresh datagram (its seqno advance, 1..4; 1 for the
    # first of a session): how many of its cycles the reply's command has to cover.
    cycles: int = 1

    @property
    def fresh(self) -> bool:
        """Worth a reply: newer than anything seen in this session."""
        return self.kind in ("new", "session")


_STALE = {"dup": Arrival("dup"), "late": Arrival("late")}
_NEXT = Arrival("new")  # the steady case, every cycle: one immutable instance


class LinkState:
    """Sessions, robot states and link counters. Written by one thread only."""

    def __init__(self, reorder_window: int = 32, session_gap_s: float = 0.2) -> None:
        self.reorder_window = reorder_window
        self.session_gap_ns = int(session_gap_s * 1e9)
        self.session = 0
        self.session_start_ns = 0
        self.motion = 0
        self.period = PeriodStats(window=PERIOD_WINDOW)
        self._seq = SequenceTracker(reset_window=reorder_window)
        self._closed = Counter[str]()
        self._out_seqno = 0
        self.last_rx_ns: int | None = None
        self._last_fresh_ns: int | None = None
        self._last_fresh_seqno: int | None = None
        self.last_period_ns = 0  # between the last two fresh datagrams of this session
        self.last: RobotDatagram | None = None
        # Robot states from the newest fresh datagram.
        self.motor = MotorState.UNDEFINED
        self.mci = MciState.UNDEFINED
        self.rapid = RapidState.UNDEFINED
        self.convergence_met = False
        self.utilization_pct: float | None = None
        # Counters.
        self.rx_valid = 0
        self.bad = 0
        self.bad_reasons = Counter[str]()
        self.foreign = 0
        self.unknown_field_datagrams = 0
        self.old_force_datagrams = 0
        self.largest_datagram = 0
        self.backlog_max = 0  # most datagrams drained at once

    # --- classification ----------------------------------------------------------------------
    def arrive(self, seqno: int, mci: MciState, rx_ns: int, size: int = 0) -> Arrival:
        """Classify one datagram from its header seqno and MCI state (all a reply needs)."""
        self.rx_valid += 1
        self.largest_datagram = max(self.largest_datagram, size)
        if self.last_rx_ns is None:
            kind = self._new_session(seqno, rx_ns)
        else:
            highest = self._seq.highest or 0
            kind = self._seq.add(seqno)
            gap = rx_ns - self.last_rx_ns
            if kind == "reset":
                kind = self._new_session(seqno, rx_ns)
            elif kind in ("dup", "late") and (
                gap >= self.session_gap_ns or (seqno == 0 and highest >= RESTART_MIN_SEQNO)
            ):
                # Not a duplicate or a reordering after all: take it back from the old session.
                self._seq.received -= 1
                if kind == "dup":
                    self._seq.duplicates -= 1
                else:
                    self._seq.reordered -= 1
                    self._seq.lost += 1
                kind = self._new_session(seqno, rx_ns)
        self.last_rx_ns = rx_ns
        if kind not in ("new", "session"):
            return _STALE[kind]
        if self._last_fresh_ns is not None:
            self.last_period_ns = rx_ns - self._last_fresh_ns
        self._last_fresh_ns = rx_ns
        cycles = 1
        if kind == "new" and self._last_fresh_seqno is not None:
            cycles = min(max((seqno - self._last_fresh_seqno) % 2**32, 1), 4)
        self._last_fresh_seqno = seqno
        self.period.add(rx_ns)
        motion_start = mci is MciState.RUNNING and (
            kind == "session" or self.mci is not MciState.RUNNING
        )
        if motion_start:
            self.motion += 1
        self.mci = mci
        if cycles == 1 and kind == "new" and not motion_start:
            return _NEXT
        return Arrival(kind, motion_start, cycles)

    def steady(self, seqno: int, mci: MciState) -> bool:
        """Whether :meth:`arrive` will classify this datagram as the next of the session
        (``new``, one cycle on, no motion start): known from the header alone."""
        if self.last_rx_ns is None:
            return False
        highest = self._seq.highest
        return (
            highest is not None
            and self._last_fresh_seqno == highest
            and seqno == (highest + 1) % UINT32
            and not (mci is MciState.RUNNING and self.mci is not MciState.RUNNING)
        )

    def sensor_header(self, rx_ns: int) -> bytes:
        """The header of the reply to the datagram that arrived at ``rx_ns`` (takes a seqno)."""
        return EgmCodec.sensor_header(self.next_seqno(), self.tm_ms(rx_ns))

    def complete(self, dg: RobotDatagram) -> None:
        """The replied-to datagram, validated completely: its states and counters."""
        self.last = dg
        self.motor = dg.motor
        self.rapid = dg.rapid
        self.convergence_met = bool(dg.convergence_met)
        self.utilization_pct = dg.utilization_pct
        if dg.unknown_fields:
            self.unknown_field_datagrams += 1
        if dg.old_force_schema:
            self.old_force_datagrams += 1

    def _new_session(self, seqno: int, rx_ns: int) -> str:
        if self.session:
            for name in ("received", "lost", "duplicates", "reordered"):
                self._closed[name] += getattr(self._seq, name)
        self.session += 1
        self.session_start_ns = rx_ns
        self._out_seqno = 0
        self._seq = SequenceTracker(reset_window=self.reorder_window)
        self._seq.add(seqno)
        self.period.reset()
        self._last_fresh_ns = None
        self._last_fresh_seqno = None
        self.last_period_ns = 0
        self.mci = MciState.UNDEFINED
        return "session"

    def refuse(self, reason: str) -> None:
        self.bad += 1
        self.bad_reasons[reason] += 1

    # --- the sensor's header -----------------------------------------------------------------
    def next_seqno(self) -> int:
        s = self._out_seqno
        self._out_seqno = (s + 1) % UINT32
        return s

    def tm_ms(self, now_ns: int) -> int:
        return ((now_ns - self.session_start_ns) // 1_000_000) % UINT32

    # --- totals over every session -----------------------------------------------------------
    def total(self, name: str) -> int:
        """``received``, ``lost``, ``duplicates`` or ``reordered`` over all sessions."""
        return self._closed[name] + int(getattr(self._seq, name))

    @property
    def loss_ratio(self) -> float:
        received = self.total("received") - self.total("duplicates")
        lost = self.total("lost")
        return lost / (received + lost) if received + lost > 0 else 0.0
