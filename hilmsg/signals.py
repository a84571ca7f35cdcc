"""Stopping on a signal without deadlocking, and without missing it.

Two CPython (3.11) facts decide how a command's main thread waits for its stop:

1. A Python signal handler runs in the main thread between two bytecodes, possibly
   while that thread holds the internal lock of the very ``threading.Event`` it is
   waiting on (``Event.wait`` takes its condition's lock around the wait).
   ``Event.set()`` from the handler then blocks on that lock forever: the process
   ignores SIGTERM and never logs why (seen as an emulated cell that outlived its
   dead gateway). :func:`set_from_signal` hands the ``set()`` to a short-lived
   thread instead, which takes the lock once the main thread has let it go.
2. The kernel may deliver a process-directed signal to *any* thread: a Zenoh or a
   driver thread as readily as the main one. CPython's C handler then only marks the
   signal pending; the Python handler runs when the main thread next takes the
   interpreter lock. A main thread blocked in ``Event.wait()`` without a timeout never
   does: the signal is never handled. (Seen as a MAVLink and a Stewart driver, started
   with ``--status-every 0``, that outlived their SIGKILLed gateway by minutes, about one
   run in ten; ``tests/hilmsg/test_signals.py`` reproduces it with ``pthread_kill``.)
   :func:`wait` waits in slices of :data:`SLICE_S`, so a signal is handled within one.
"""

from __future__ import annotations

import threading
import time

SLICE_S = 0.1  # the longest a main thread sleeps before it looks for a pending signal


def set_from_signal(event: threading.Event) -> None:
    """``event.set()``, safe to call from a signal handler."""
    threading.Thread(target=event.set, name="signal-stop", daemon=True).start()


def wait(event: threading.Event, timeout: float | None = None) -> bool:
    """``event.wait(timeout)`` for a main thread that must still see its signals.

    Returns True once the event is set, False when ``timeout`` (s; None: no limit)
    passed first.
    """
    if timeout is None:
        while not event.wait(SLICE_S):
            pass
        return True
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return event.is_set()
        if event.wait(min(left, SLICE_S)):
            return True
