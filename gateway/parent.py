"""A supervised child stops when its supervisor dies: the parent-death signal.

``hilgw run`` starts every child with ``HILGW_PARENT_PID`` set to its own pid.
:func:`follow_parent`, called first thing by each child (``gateway.cli``),
asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) to send the child SIGTERM
the moment its parent dies, even by SIGKILL. SIGTERM is every command's
ordered stop: the loop aborts (robot hold, platform park) and exits, the EGM
driver ramps to a hold and exits, the Stewart driver stops and holds, the
MAVLink driver exits, the emulated cell lets its devices come to rest first
(``sim_backends/cell/cli.py``). Without this, a killed gateway left the loop
flying the mission and the drivers streaming it with nobody watching.

Where ``prctl`` is not available, a daemon thread polls ``getppid()`` every
0.1 s instead. A parent that died before the child could ask is caught by
comparing ``getppid()`` with ``HILGW_PARENT_PID``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import threading
import time

ENV = "HILGW_PARENT_PID"
_PR_SET_PDEATHSIG = 1


_expected: list[int] = []  # set by follow_parent(parent_pid=...) for a process not started so


def expected_parent() -> int | None:
    """The supervisor's pid this process was started by (None: not supervised)."""
    if _expected:
        return _expected[0]
    raw = os.environ.get(ENV, "")
    return int(raw) if raw.isdigit() else None


def parent_died(wait_s: float = 0.0) -> bool:
    """True when this process was supervised and its supervisor is gone (re-parented).

    ``wait_s``: keep looking that long. The parent-death signal fires when the *thread*
    that started this process exits, and a SIGKILLed supervisor's threads exit one by one:
    the signal can arrive while ``getppid()`` still names the dying supervisor.
    """
    pid = expected_parent()
    if pid is None:
        return False
    deadline = time.monotonic() + wait_s
    while os.getppid() == pid:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return True


def _prctl_pdeathsig(sig: int) -> bool:
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _poll_parent(sig: int, period_s: float) -> None:
    stop = threading.Event()
    while not stop.wait(period_s):
        if parent_died():
            os.kill(os.getpid(), sig)
            return


def follow_parent(
    sig: int = signal.SIGTERM, period_s: float = 0.1, parent_pid: int | None = None
) -> bool:
    """Have ``sig`` delivered when the supervisor dies; False when not supervised.

    ``parent_pid``: follow this parent instead of ``HILGW_PARENT_PID`` (e.g. a worker
    process of a child, which inherits the variable but not the parent it names).
    """
    if parent_pid is not None:
        _expected[:] = [parent_pid]
    if expected_parent() is None:
        return False
    if not _prctl_pdeathsig(sig):
        threading.Thread(
            target=_poll_parent, args=(sig, period_s), name="parent-watch", daemon=True
        ).start()
    if parent_died():  # it died before we asked: the signal would never come
        with contextlib.suppress(ProcessLookupError):
            os.kill(os.getpid(), sig)
    return True
