"""One thread for the emulated cell's three controllers: each keeps its clock, socket and
protocol; they share the wake-ups.

Every emulated device has its own thread when it runs alone (``hilgw emulate robot``...).
Each also exposes the parts of that thread's loop (:class:`Hostable`): what is due at a
given moment (``run_due``: the controller's cycle, its queued sends; returns when it next
has something to do), which sockets its input arrives on (``watched``) and what to do
when one is readable (``on_readable``). Its own thread is that loop with a ``select``
between iterations; :class:`DeviceHost` runs the same loop for several devices: it sleeps
until the earliest of their next events or input, and runs every device that is due, in
the order given (the robot first: its datagram's timing is the one measured).

Why: on the 2-core VM a thread waking from sleep costs ~70 µs of CPU before it does
anything, and the first datagram it sends as much again; the three controllers each woke
250 times a second for a few tens of µs of work. Started on one cycle origin (their 4 ms
clocks in phase, as arbitrary a phase as any other), they now wake together: one wake-up
a cycle for the three, and none of them waits for the interpreter lock behind another.
Measured on the skeleton of that work (sleep, read, send, 250 Hz): 0.10 core as three
threads, 0.043 as one.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol


class Hostable(Protocol):
    """What a device offers a host (see the module doc)."""

    name: str

    def clock_start(self) -> None:
        """Set the controller's clock up (its first cycle) before the first ``run_due``."""
        ...

    def run_due(self) -> int:
        """Run what is due now; the monotonic time (ns) of the next thing to do."""
        ...

    def watched(self) -> Sequence[socket.socket]:
        """Sockets whose input must be taken at once (not at the controller's cycle)."""
        ...

    def on_readable(self) -> None:
        """A watched socket is readable: take the input."""
        ...

    def fail(self, exc: BaseException) -> None:
        """The device's loop raised: record it as its own thread would, and stop."""
        ...


class DeviceHost:
    """Runs several :class:`Hostable` devices on one thread (see the module doc)."""

    MAX_SLEEP_S = 0.05  # wake at least this often (a stop is seen within it)

    def __init__(
        self, devices: Sequence[Hostable], clock: Callable[[], int] = time.monotonic_ns
    ) -> None:
        self._devices = list(devices)
        self._clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._busy = threading.Lock()  # held while a device runs: detach waits for it

    def start(self, name: str = "cell-devices") -> None:
        for d in self._devices:
            d.clock_start()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def detach(self, device: Hostable) -> None:
        """Stop running ``device`` (after its current step, if one runs). Idempotent."""
        if self._thread is threading.current_thread():
            self._remove(device)
            return
        with self._busy:
            self._remove(device)

    def _remove(self, device: Hostable) -> None:
        if device in self._devices:
            self._devices.remove(device)

    def stop(self, timeout_s: float = 2.0) -> None:
        """End the thread (idempotent, never raises)."""
        self._stop.set()
        t, self._thread = self._thread, None
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)

    @property
    def running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()

    def _run(self) -> None:
        due: dict[int, int] = {}
        while not self._stop.is_set():
            with self._busy:
                devices = self._devices
                now = self._clock()
                wake = now + int(self.MAX_SLEEP_S * 1e9)
                for d in list(devices):
                    key = id(d)
                    t = due.get(key, 0)
                    if t <= now:
                        try:
                            t = due[key] = d.run_due()
                        except BaseException as exc:  # that device stops, as its thread would
                            d.fail(exc)
                            self._remove(d)
                            continue
                    wake = min(wake, t)
                watch: dict[int, Hostable] = {}
                for d in devices:
                    for s in d.watched():
                        watch[s.fileno()] = d
            timeout = max(0.0, (wake - self._clock()) * 1e-9)
            readable, _, _ = select.select(list(watch), [], [], timeout)
            if readable:
                with self._busy:
                    for fd in readable:
                        d = watch[fd]
                        if d not in self._devices:
                            continue
                        try:
                            d.on_readable()
                        except BaseException as exc:
                            d.fail(exc)
                            self._remove(d)
