"""MAVLink 2 frames of the emulator's frequent messages, written without pymavlink's churn.

:func:`pack` gives the bytes :func:`drivers.mavlink.framing.pack` gives (pymavlink's
``MAVLink_message.pack``: the payload in wire order, trailing zero bytes cut, the v2
header, CRC-16/MCRF4XX over header, payload and the message's CRC extra) and advances the
sequence number the same way; it builds no header object and no intermediate bytearrays,
about a third of pymavlink's cost at 250 HIGHRES_IMU a second. A message it does not know
how to lay out (character arrays), a signing link, a MAVLink 1 link, or no ``fastcrc``
(pymavlink's own CRC) goes to the framing module's :func:`pack`.
Tested byte for byte against it (``tests/sim_backends/flight_controller/test_fastpack.py``).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from typing import Any

from drivers.mavlink import framing
from drivers.mavlink.wire import MAVLinkMessage, mavlink

_crc: Callable[[bytes, int], int] | None
try:
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:  # pragma: no cover - pymavlink's own dependency
    _crc = None

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_V2 = float(mavlink.WIRE_PROTOCOL_VERSION) == 2.0

# Per message class: (its fields' values in wire order, a flat tuple or with arrays nested
# where the class has arrays), whether it has arrays, packer, crc extra, message id.
_Layout = tuple[Callable[[Any], Any], bool, Callable[..., bytes], int, int]
_LAYOUTS: dict[type, _Layout | None] = {}


def _layout(cls: type) -> _Layout | None:
    got = _LAYOUTS.get(cls, False)
    if got is not False:
        return got  # type: ignore[return-value]
    layout: _Layout | None = None
    unpacker = getattr(cls, "unpacker", None)
    names = getattr(cls, "ordered_fieldnames", None)
    arrays = getattr(cls, "array_lengths", None)
    if (
        isinstance(unpacker, struct.Struct)
        and names is not None
        and arrays is not None
        and not set(unpacker.format) & {"s", "c", "p"}  # characters: pymavlink's own way
    ):
        getter = operator.attrgetter(*names)
        one = len(names) == 1
        layout = (
            (lambda m: (getter(m),)) if one else getter,
            any(arrays),
            unpacker.pack,
            int(cls.crc_extra),  # type: ignore[attr-defined]
            int(cls.id),  # type: ignore[attr-defined]
        )
    _LAYOUTS[cls] = layout
    return layout


def pack(mav: Any, msg: MAVLinkMessage) -> bytes:
    """``framing.pack(mav, msg)``, the same bytes and sequence number (see the module doc)."""
    layout = _layout(type(msg))
    if layout is None or _crc is None or not _V2 or mav.signing.sign_outgoing:
        return framing.pack(mav, msg)
    get, has_arrays, packer, crc_extra, msg_id = layout
    values = get(msg)  # one C call for every field
    if has_arrays:
        values = [x for v in values for x in (v if isinstance(v, list | tuple) else (v,))]
    payload = packer(*values)
    payload = payload.rstrip(b"\x00") or payload[:1]
    header = _HEADER.pack(
        253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF,
        msg_id >> 16,
    )  # fmt: skip
    body = header[1:] + payload
    crc = _crc(body + bytes((crc_extra,)), 0xFFFF)
    mav.seq = (mav.seq + 1) % 256
    return header[:1] + body + _CRC.pack(crc)
