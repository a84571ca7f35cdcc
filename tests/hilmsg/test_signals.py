"""A command stops on SIGTERM whichever of its threads the kernel hands the signal to.

The kernel delivers a process-directed signal to any thread that does not block it.
When that is not the main thread, CPython (3.11) runs the Python handler only once the
main thread next takes the interpreter lock: a main thread blocked in ``Event.wait()``
without a timeout never handles it. ``hilmsg.signals.wait`` waits in slices instead.
These tests aim the signal at a non-main thread (``pthread_kill``, ``tgkill``), so they
fail every time on an unbounded wait; the supervisor's SIGKILL chaos test saw it about
one run in ten (a MAVLink or Stewart driver outliving its gateway).
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from hilmsg import signals
from tests.procs import reap

ROOT = Path(__file__).resolve().parents[2]
HANDLED_MAX_S = 3.0  # a signal slice is 0.1 s; the rest is the command's own ordered stop


def test_wait_returns_false_at_its_timeout_and_true_once_set() -> None:
    ev = threading.Event()
    t0 = time.monotonic()
    assert signals.wait(ev, 0.25) is False
    assert 0.25 <= time.monotonic() - t0 < 0.25 + 5 * signals.SLICE_S
    assert signals.wait(ev, 0.0) is False
    threading.Timer(0.2, ev.set).start()
    t0 = time.monotonic()
    assert signals.wait(ev) is True
    assert time.monotonic() - t0 < 2.0
    assert signals.wait(ev, 0.0) is True


_SCRIPT = textwrap.dedent(
    """
    import signal, threading, time
    from hilmsg import signals

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: signals.set_from_signal(stop))
    ready = threading.Event()

    def busy():
        ready.set()
        while not stop.is_set():
            time.sleep(0.001)

    worker = threading.Thread(target=busy, daemon=True)
    worker.start()
    ready.wait()
    threading.Timer(0.2, signal.pthread_kill, (worker.ident, signal.SIGTERM)).start()
    signals.wait(stop)
    print("stopped", flush=True)
    """
)


def test_a_signal_taken_by_another_thread_still_stops_the_main_thread() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=10,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "stopped"


def _tgkill(pid: int, tid: int, sig: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.tgkill(pid, tid, sig) != 0:
        raise OSError(ctypes.get_errno(), f"tgkill({pid}, {tid})")


def _other_threads(pid: int) -> list[int]:
    return sorted(int(t.name) for t in Path(f"/proc/{pid}/task").iterdir() if int(t.name) != pid)


def _udp_sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _started(proc: subprocess.Popen[str], ready: str, timeout_s: float) -> str:
    """The output up to the line containing ``ready`` (fails if the process exits first)."""
    seen: list[str] = []
    done = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            seen.append(line)
            if ready in line:
                done.set()
                return

    threading.Thread(target=read, daemon=True).start()
    assert done.wait(timeout_s), f"no {ready!r} within {timeout_s} s:\n{''.join(seen)}"
    return "".join(seen)


@pytest.mark.integration
@pytest.mark.parametrize("command", ["mavlink", "stewart", "router"])
def test_a_supervised_command_stops_when_sigterm_lands_on_one_of_its_other_threads(
    command: str,
) -> None:
    sink = _udp_sink()  # the Stewart driver streams here; the MAVLink driver binds a free port
    port = sink.getsockname()[1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        free = probe.getsockname()[1]
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        tcp = probe.getsockname()[1]
    argv, ready = {
        # exactly as the supervisor starts them: --status-every 0, nothing to print
        "mavlink": (
            ["driver", "mavlink", "--connection", f"udpin:127.0.0.1:{free}", "--status-every", "0"],
            "mavlink driver on",
        ),
        "stewart": (
            ["driver", "stewart", "--controller", f"127.0.0.1:{port}", "--status-every", "0"],
            "stewart driver:",
        ),
        "router": (["router", "--listen", f"tcp/127.0.0.1:{tcp}"], "hilgw router: listening"),
    }[command]
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},
    )
    try:
        _started(proc, ready, 60.0)
        others = _other_threads(proc.pid)
        assert others, "expected the command's bus and worker threads"
        _tgkill(proc.pid, others[-1], signal.SIGTERM)
        try:
            code = proc.wait(timeout=HANDLED_MAX_S)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # the faulthandler dumps where it is stuck
            out, _ = proc.communicate(timeout=10)
            pytest.fail(f"{command}: still running {HANDLED_MAX_S} s after SIGTERM:\n{out}")
        assert code == 0
    finally:
        reap(proc, timeout_s=10)
        sink.close()
