"""Connection strings and the byte links, on loopback and a pseudo-terminal."""

import os
import select
import socket

import pytest

from drivers.mavlink.transport import (
    Endpoint,
    SerialLink,
    TcpLink,
    UdpLink,
    open_link,
    parse_connection,
)
from hilmsg.errors import ConfigError


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udp:127.0.0.1:0", Endpoint("udpin", "127.0.0.1", 0)),
        ("udpout:localhost:14540", Endpoint("udpout", "localhost", 14540)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("serial:/dev/ttyACM0:57600", Endpoint("serial", path="/dev/ttyACM0", baud=57600)),
        ("/dev/ttyUSB0", Endpoint("serial", path="/dev/ttyUSB0", baud=921600)),
    ],
)
def test_parse_connection(text, expected):
    assert parse_connection(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "14550",
        "ftp:127.0.0.1:1",
        "udpin:14550",
        "udpout:127.0.0.1:0",
        "udpin:127.0.0.1:70000",
        "tcp:127.0.0.1:x",
        "serial:",
        "serial:/dev/ttyS0:12345",
        "serial:/dev/ttyS0:fast",
    ],
)
def test_parse_connection_refuses_nonsense(text):
    with pytest.raises(ConfigError):
        parse_connection(text)


def test_udpin_binds_an_os_chosen_port_and_replies_to_the_last_sender():
    link = UdpLink(parse_connection("udpin:127.0.0.1:0"))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    try:
        host, port = link.local_address
        assert host == "127.0.0.1" and port > 0
        assert link.read() == b""
        assert not link.write(b"nobody yet")
        peer.sendto(b"hello", (host, port))
        select.select([link], [], [], 2.0)
        assert link.read() == b"hello"
        assert link.write(b"reply")
        assert peer.recvfrom(100)[0] == b"reply"
        # No SO_REUSEADDR: a second listener on the same port fails loudly.
        with pytest.raises(OSError):
            UdpLink(parse_connection(f"udpin:127.0.0.1:{port}"))
    finally:
        link.close()
        peer.close()


def test_udpout_sends_to_its_peer_and_hears_replies():
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    link = open_link(parse_connection(f"udpout:127.0.0.1:{server.getsockname()[1]}"))
    try:
        assert link.write(b"ping")
        data, addr = server.recvfrom(100)
        assert data == b"ping" and addr[0] == "127.0.0.1"
        server.sendto(b"pong", addr)
        select.select([link], [], [], 2.0)
        assert link.read() == b"pong"
    finally:
        link.close()
        server.close()


def test_tcp_link_reads_writes_and_sees_the_peer_close():
    server = socket.create_server(("127.0.0.1", 0))
    try:
        link = TcpLink(parse_connection(f"tcp:127.0.0.1:{server.getsockname()[1]}"))
        conn, _ = server.accept()
        with conn:
            assert link.read() == b""
            conn.sendall(b"abc")
            select.select([link], [], [], 2.0)
            assert link.read() == b"abc"
            assert link.write(b"xyz")
            assert conn.recv(10) == b"xyz"
        select.select([link], [], [], 2.0)
        assert link.read() is None
        link.close()
    finally:
        server.close()


def test_serial_link_on_a_pseudo_terminal():
    master, slave = os.openpty()
    try:
        link = SerialLink(parse_connection(f"serial:{os.ttyname(slave)}:57600"))
        try:
            assert link.read() == b""
            os.write(master, b"\xfd\x01\x02")
            select.select([link], [], [], 2.0)
            assert link.read() == b"\xfd\x01\x02"
            assert link.write(b"ok")
            assert os.read(master, 10) == b"ok"
        finally:
            link.close()
    finally:
        os.close(master)
        os.close(slave)
