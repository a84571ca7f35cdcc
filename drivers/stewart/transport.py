"""Datagram transport of the Stewart driver, apart from the codec and the safety logic.

:class:`Transport` is what the driver needs: send one datagram to the
controller, receive pending datagrams (non-blocking) *from the controller only*,
and a file descriptor to wait on. :class:`UdpTransport` is the real one; a
datagram from any other address is dropped and counted (``rx_foreign``).
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable
from typing import Protocol

from hilmsg.errors import ConfigError

Address = tuple[str, int]


class Transport(Protocol):
    @property
    def rx_foreign(self) -> int:
        """Datagrams dropped because they came from another address."""
        ...

    @property
    def tx_errors(self) -> int: ...

    def fileno(self) -> int: ...
    def send(self, data: bytes) -> None: ...
    def receive(self) -> tuple[bytes, int] | None:
        """One pending datagram from the controller and its arrival time (ns), or None."""
        ...

    def close(self) -> None: ...


class UdpTransport:
    """UDP socket bound to ``local``, talking to ``controller``.

    ``accept_from`` is the only source whose datagrams are accepted (default:
    the controller address itself; some controllers reply from another port).
    """

    def __init__(
        self,
        controller: Address,
        local: Address = ("127.0.0.1", 0),
        accept_from: Address | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.controller = _resolve(controller)
        self.accept_from = _resolve(accept_from) if accept_from else self.controller
        self._clock = clock
        self.rx_foreign = 0
        self.tx_errors = 0
        self.last_foreign: Address | None = None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(local)
        except OSError as exc:
            sock.close()
            raise ConfigError(f"cannot bind {local[0]}:{local[1]}: {exc}") from exc
        sock.setblocking(False)
        self._sock: socket.socket | None = sock

    @property
    def local_address(self) -> Address:
        if self._sock is None:
            raise ConfigError("transport closed")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        return -1 if self._sock is None else self._sock.fileno()

    def send(self, data: bytes) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendto(data, self.controller)
        except OSError:
            self.tx_errors += 1  # e.g. no route yet; the next period tries again

    def receive(self) -> tuple[bytes, int] | None:
        sock = self._sock
        while sock is not None:
            try:
                data, src = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                # ICMP port unreachable (the controller is not up yet) surfaces here.
                continue
            rx_ns = self._clock()
            if (str(src[0]), int(src[1])) != self.accept_from:
                self.rx_foreign += 1
                self.last_foreign = (str(src[0]), int(src[1]))
                continue
            return data, rx_ns
        return None

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None


def _resolve(addr: Address) -> Address:
    host, port = addr
    if not 0 < int(port) <= 65535:
        raise ConfigError(f"{host}:{port} is not a UDP address")
    try:
        return socket.gethostbyname(host), int(port)
    except OSError as exc:
        raise ConfigError(f"cannot resolve {host!r}: {exc}") from exc
