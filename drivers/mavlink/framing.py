"""Bytes → MAVLink messages, resynchronising after garbage and counting every refused byte.

pymavlink's own ``parse_buffer`` with ``robust_parsing`` never raises, but a
frame that fails its checksum is dropped *whole*: a stray 0xFD followed by a
plausible length swallows up to 280 following bytes, valid frames included.
This framer instead treats a failed candidate as a false start: it skips the
one magic byte and scans on, so frames after line noise are recovered. Each
candidate is decoded by pymavlink (``MAVLink.decode``: length, CRC with
CRC_EXTRA, payload).

A frame of a message id outside the dialect cannot be checked (its CRC_EXTRA
is unknown). It is accepted as "unknown" only when it ends exactly at the end
of the data or right before another magic byte, as a real frame would;
otherwise its magic byte is line noise. Random bytes pass that test with a
probability of about 2/256 per false start.

Datagram mode (UDP): MAVLink never splits a frame across datagrams, so an
incomplete candidate at the end of a datagram is a false start too and
nothing is carried over. Stream mode (serial, TCP): an incomplete candidate
waits for more bytes (at most one frame, 280 bytes).

Counters (never reset): ``rx_bytes``, ``bad_bytes`` (bytes outside any
accepted frame), ``crc_errors`` (candidates failing the checksum),
``bad_frames`` (candidates failing otherwise), ``unknown`` (accepted frames of
unknown ids), ``frames`` (messages returned). Every byte fed ends up, once, in
an accepted frame, an unknown frame, ``bad_bytes``, or the pending buffer.
"""

from __future__ import annotations

from typing import Any

from drivers.mavlink.wire import MAVLinkMessage, mavlink

_STX_V2 = 0xFD
_STX_V1 = 0xFE
_SIGNED = 0x01
_MAX_FRAME = 280  # v2: 10 header + 255 payload + 2 CRC + 13 signature


class Framer:
    def __init__(self, mav: Any, datagram: bool) -> None:
        self._mav = mav
        self.datagram = datagram
        self._pending = bytearray()
        self.rx_bytes = 0
        self.bad_bytes = 0
        self.crc_errors = 0
        self.bad_frames = 0
        self.unknown = 0
        self.unknown_bytes = 0
        self.frames = 0
        self.frame_bytes = 0
        self.last_error = ""

    @property
    def pending(self) -> int:
        return len(self._pending)

    def feed(self, data: bytes | bytearray) -> list[MAVLinkMessage]:
        """Messages completed by ``data`` (one datagram, or the next chunk of a stream)."""
        self.rx_bytes += len(data)
        if self.datagram:
            buf = data
        else:
            self._pending.extend(data)
            buf = self._pending
        out: list[MAVLinkMessage] = []
        n = len(buf)
        i = 0
        decode = self._mav.decode
        while i < n:
            b = buf[i]
            if b != _STX_V2 and b != _STX_V1:  # noqa: PLR1714 (hot loop: two int compares)
                j = _next_magic(buf, i + 1, n)
                self.bad_bytes += j - i
                i = j
                continue
            if b == _STX_V2:
                if n - i < 3:
                    if self.datagram:
                        self.bad_bytes += 1
                        i += 1
                        continue
                    break
                flags = buf[i + 2]
                if flags & ~_SIGNED:
                    self.bad_bytes += 1  # no valid frame has other incompatibility flags
                    i += 1
                    continue
                flen = 12 + buf[i + 1] + (13 if flags & _SIGNED else 0)
            else:
                if n - i < 2:
                    if self.datagram:
                        self.bad_bytes += 1
                        i += 1
                        continue
                    break
                flen = 8 + buf[i + 1]
            end = i + flen
            if end > n:
                if self.datagram:
                    self.bad_bytes += 1
                    i += 1
                    continue
                break
            try:
                msg = decode(bytearray(buf[i:end]))
            except mavlink.MAVError as exc:
                reason = str(exc.message)
                if "CRC" in reason:
                    self.crc_errors += 1
                else:
                    self.bad_frames += 1
                self.last_error = reason
                self.bad_bytes += 1
                i += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                if end == n or buf[end] == _STX_V2 or buf[end] == _STX_V1:
                    self.unknown += 1
                    self.unknown_bytes += flen
                    i = end
                else:
                    self.bad_bytes += 1
                    i += 1
                continue
            out.append(msg)
            self.frames += 1
            self.frame_bytes += flen
            i = end
        if self.datagram:
            return out
        del self._pending[:i]
        if len(self._pending) > _MAX_FRAME:  # cannot happen; keeps the buffer bounded regardless
            self.bad_bytes += len(self._pending)
            self._pending.clear()
        return out


def _next_magic(buf: bytes | bytearray, start: int, n: int) -> int:
    a = buf.find(_STX_V2, start)
    b = buf.find(_STX_V1, start)
    if a < 0:
        return n if b < 0 else b
    if b < 0:
        return a
    return min(a, b)


def pack(mav: Any, msg: MAVLinkMessage) -> bytes:
    """Pack ``msg`` with ``mav``'s system/component ids and advance its sequence number.

    (pymavlink's ``MAVLink_message.pack`` does not advance the sequence; ``MAVLink.send``
    does, but needs a file.)
    """
    data: bytes = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data
