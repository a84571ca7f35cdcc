"""Byte transports for MAVLink: UDP (in/out), TCP client, serial. Standard library only.

Connection strings follow ``mavutil``'s spelling so a lab's habits carry over:

=================================  ====================================================
``udpin:HOST:PORT``                bind HOST:PORT and listen (port 0: the OS chooses);
                                   replies go to the address the last datagram came from
``udp:HOST:PORT``                  same as ``udpin``
``udpout:HOST:PORT``               send to HOST:PORT from an ephemeral port, and listen there
``tcp:HOST:PORT``                  connect (SITL: PX4 4560 is the simulator port, not this;
                                   ArduPilot SITL serves MAVLink on tcp:127.0.0.1:5760)
``serial:/dev/ttyACM0[:BAUD]``     a serial port (raw, 8N1, no flow control) at BAUD or
``/dev/ttyACM0``                   the configured baud rate
=================================  ====================================================

Unlike ``mavutil.mavudp`` the UDP listener is bound without ``SO_REUSEADDR``,
so a second driver on the same port fails loudly instead of silently sharing
(and stealing) datagrams. Serial uses ``termios`` directly (no pyserial).
Every link is non-blocking; the driver waits on :meth:`Link.fileno` with
``select``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
from dataclasses import dataclass
from typing import Literal, Protocol

from hilmsg.errors import ConfigError

Kind = Literal["udpin", "udpout", "tcp", "serial"]
_UDP_RCVBUF = 4 * 1024 * 1024  # bursts of a 1 kHz IMU plus everything else survive a stall
_MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class Endpoint:
    kind: Kind
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.path}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str, baud: int = 921_600) -> Endpoint:
    """Parse a connection string (table in the module docstring); raises ConfigError."""
    s = text.strip()
    if s.startswith("/dev/") or s.startswith("serial:"):
        rest = s.removeprefix("serial:")
        path, _, b = rest.partition(":")
        if not path:
            raise ConfigError(f"connection {text!r}: serial needs a device path")
        rate = baud
        if b:
            try:
                rate = int(b)
            except ValueError:
                raise ConfigError(f"connection {text!r}: baud {b!r} is not a number") from None
        if rate not in _BAUDS:
            raise ConfigError(f"connection {text!r}: baud {rate} unsupported; use one of {_BAUDS}")
        return Endpoint("serial", path=path, baud=rate)
    scheme, sep, rest = s.partition(":")
    if not sep:
        raise ConfigError(
            f"connection {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
            "or serial:/dev/PATH[:BAUD]"
        )
    kinds: dict[str, Kind] = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp"}
    kind = kinds.get(scheme)
    if kind is None:
        raise ConfigError(f"connection {text!r}: unknown scheme {scheme!r}")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise ConfigError(f"connection {text!r}: expected {scheme}:HOST:PORT")
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"connection {text!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535 or (port == 0 and kind != "udpin"):
        raise ConfigError(f"connection {text!r}: port {port} out of range")
    return Endpoint(kind, host=host, port=port)


class Link(Protocol):
    """A non-blocking byte link."""

    datagram: bool  # True: every read is one datagram (frames never span reads)
    description: str

    def fileno(self) -> int: ...
    def read(self) -> bytes | None:
        """Bytes available now; ``b""`` when none; ``None`` when the peer closed."""
        ...

    def write(self, data: bytes) -> bool:
        """Send; False when there is nobody to send to yet or the OS refused."""
        ...

    def close(self) -> None: ...


class UdpLink:
    """UDP in or out (see the module docstring)."""

    datagram = True

    def __init__(self, ep: Endpoint) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RCVBUF)
            if ep.kind == "udpin":
                self._sock.bind((ep.host, ep.port))
                self.peer: tuple[str, int] | None = None
            else:
                # Bind on the interface that reaches the peer (loopback stays loopback).
                local = "127.0.0.1" if ep.host.startswith("127.") or ep.host == "localhost" else ""
                self._sock.bind((local, 0))
                self.peer = (socket.gethostbyname(ep.host), ep.port)
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self._fixed_peer = ep.kind == "udpout"
        host, port = self._sock.getsockname()[:2]
        self.local_address: tuple[str, int] = (host, port)
        self.description = f"{ep.kind}:{host}:{port}" + (
            f" -> {self.peer[0]}:{self.peer[1]}" if self.peer else ""
        )

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> bytes | None:
        try:
            data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionRefusedError:  # ICMP port unreachable from an earlier send
            return b""
        if not self._fixed_peer:
            self.peer = addr
        return data

    def write(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self._sock.sendto(data, self.peer)
        except OSError:
            return False
        return True

    def close(self) -> None:
        self._sock.close()


class TcpLink:
    datagram = False

    def __init__(self, ep: Endpoint, timeout_s: float = 2.0) -> None:
        self._sock = socket.create_connection((ep.host, ep.port), timeout=timeout_s)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.setblocking(False)
        self.description = f"tcp:{ep.host}:{ep.port}"

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> bytes | None:
        try:
            data = self._sock.recv(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return b""
        return data if data else None

    def write(self, data: bytes) -> bool:
        try:
            self._sock.sendall(data)
        except OSError:
            return False
        return True

    def close(self) -> None:
        self._sock.close()


_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000)


class SerialLink:
    """A raw serial port via termios (8N1, no flow control, non-blocking)."""

    datagram = False

    def __init__(self, ep: Endpoint) -> None:
        import termios
        import tty

        speed = getattr(termios, f"B{ep.baud}", None)
        if speed is None:
            raise ConfigError(f"baud {ep.baud} is not supported by this system's termios")
        fd = os.open(ep.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            attrs[2] &= ~(termios.CSTOPB | termios.PARENB | getattr(termios, "CRTSCTS", 0))
            attrs[2] |= termios.CLOCAL | termios.CREAD | termios.CS8
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            termios.tcflush(fd, termios.TCIOFLUSH)
        except (OSError, termios.error):
            os.close(fd)
            raise
        self._fd = fd
        self.description = str(ep)

    def fileno(self) -> int:
        return self._fd

    def read(self) -> bytes | None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EINTR):
                return b""
            raise
        return data if data else None

    def write(self, data: bytes) -> bool:
        try:
            os.write(self._fd, data)
        except OSError:
            return False
        return True

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._fd)


def open_link(ep: Endpoint) -> UdpLink | TcpLink | SerialLink:
    """Open the link an endpoint describes; raises OSError (or ConfigError) with the reason."""
    if ep.kind in ("udpin", "udpout"):
        return UdpLink(ep)
    if ep.kind == "tcp":
        return TcpLink(ep)
    return SerialLink(ep)
