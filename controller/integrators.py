"""Fixed-step explicit integrators on tuples of floats (paper §5: 4th-order Runge–Kutta).

``scipy.integrate.solve_ivp`` is kept for offline cross-checks only: it costs
~100 µs a step and steps across the controller's zero-order hold.
"""

from __future__ import annotations

from collections.abc import Callable

State = tuple[float, ...]


def rk4_step(f: Callable[[State], State], x: State, h: float) -> State:
    """One classical RK4 step of ẋ = f(x) with the inputs held over the step (ZOH)."""
    h2 = 0.5 * h
    k1 = f(x)
    k2 = f(tuple([a + h2 * b for a, b in zip(x, k1, strict=True)]))
    k3 = f(tuple([a + h2 * b for a, b in zip(x, k2, strict=True)]))
    k4 = f(tuple([a + h * b for a, b in zip(x, k3, strict=True)]))
    h6 = h / 6.0
    return tuple(
        [
            a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
        ]
    )


def euler_step(f: Callable[[State], State], x: State, h: float) -> State:
    """Explicit Euler, for order-of-accuracy comparisons in tests."""
    return tuple([a + h * b for a, b in zip(x, f(x), strict=True)])
