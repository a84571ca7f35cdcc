"""Cleaning up a command started by a test, whatever state the test left it in."""

from __future__ import annotations

import subprocess
from typing import Any


def reap(proc: subprocess.Popen[Any], timeout_s: float = 5.0) -> None:
    """Kill ``proc`` if it still runs, wait for it, and close the pipes the test opened."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=timeout_s)
    for pipe in (proc.stdin, proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()
