"""Ahead-of-use compilation of the hot numeric kernels with numba (typed for mypy).

Why numba: the closed-loop simulation must run ≥ 200× real time and Monte
Carlo studies thousands of runs; the vehicle model's RK4 step costs ~40 µs in
CPython against ~1 µs compiled. Kernels are written in plain-float style, so
``NUMBA_DISABLE_JIT=1`` runs the very same code as Python (for debugging).
Compiled code is cached next to the sources (``cache=True``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def jit(func: F) -> F:
    """``numba.njit(cache=True)`` keeping the function's static type."""
    return cast(F, numba.njit(cache=True, fastmath=False, nogil=True)(func))
