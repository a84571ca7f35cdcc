"""Stopping on a signal without deadlocking.

A Python signal handler runs in the main thread between two bytecodes, possibly
while that thread holds the internal lock of the very ``threading.Event`` it is
waiting on (``Event.wait`` takes its condition's lock around the wait).
``Event.set()`` from the handler then blocks on that lock forever: the process
ignores SIGTERM and never logs why (seen as an emulated cell that outlived its
dead gateway). :func:`set_from_signal` hands the ``set()`` to a short-lived
thread instead, which takes the lock once the main thread has let it go.
"""

from __future__ import annotations

import threading


def set_from_signal(event: threading.Event) -> None:
    """``event.set()``, safe to call from a signal handler."""
    threading.Thread(target=event.set, name="signal-stop", daemon=True).start()
