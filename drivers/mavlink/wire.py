"""The one place pymavlink is imported: MAVLink 2, ``common`` dialect, chosen explicitly.

pymavlink pitfalls (``docs/runtime.md``, "pymavlink 2.4.50"): its default dialect is now ``all``
(10–40 % slower to parse), and MAVLink 2 is selected by the process-global
environment variable ``MAVLINK20``, which ``mavutil`` reads at import time.
This module sets ``MAVLINK20=1`` before anything from pymavlink is imported and
imports the v2 ``common`` dialect module directly, so every process of the
gateway speaks the same protocol whatever imports ``mavutil`` later.

``mavlink`` is the generated dialect module (message classes, enums,
``MAVLink`` parser/packer); :func:`new_mav` builds a packer/decoder.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MAVLinkMessage = Any
"""A decoded pymavlink message (``mavlink.MAVLink_*_message``); pymavlink is untyped."""

UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF


def new_mav(system_id: int, component_id: int) -> Any:
    """A pymavlink ``MAVLink`` object used to pack (and decode) messages; no file attached."""
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


__all__ = ["INT16_MAX", "UINT16_MAX", "MAVLinkMessage", "mavlink", "new_mav"]
