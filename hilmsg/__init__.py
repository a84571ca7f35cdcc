"""Shared vocabulary of every hil-gateway layer: message types, frames, errors, the bus.

Conventions (every field name carries them):

* SI units inside the gateway: m, s, rad, N, N·m, Pa, kg. Wire units (mm, deg,
  1e-7 deg, cm/s...) exist only inside a driver's codec and carry a suffix.
* Time: ``stamp_ns`` is the gateway's clock, ``CLOCK_MONOTONIC`` in integer
  nanoseconds (``time.monotonic_ns()``), system-wide on one host. Simulated time
  is ``t_s`` (float seconds since the scenario started).
* Frames, monogram notation: ``p_WB`` is the position of body B in frame W,
  ``R_WB`` / ``q_WB`` its rotation (quaternion ``(w, x, y, z)``), ``X_WB`` a pose.
  Frame letters are listed in :mod:`hilmsg.frames`.
* "Not set" is ``None`` (or a ``valid`` flag on the wire), never ``NaN``.

Layering: this package imports only the standard library, numpy-free. The Zenoh
transport lives in :mod:`hilmsg.bus`, imported only by processes that need it.
"""

from hilmsg.errors import (
    ConfigError,
    DecodeError,
    HilError,
    LimitViolation,
    NotReady,
    SafetyError,
)

__all__ = [
    "ConfigError",
    "DecodeError",
    "HilError",
    "LimitViolation",
    "NotReady",
    "SafetyError",
]
