"""``hilgw emulate netfault``: a UDP fault-injecting proxy between a device and its driver.

Examples (loopback; the proxy listens on --listen, forwards to --target)::

    # EGM: the robot sends to the proxy on 6511, the proxy forwards to the driver on 6510
    hilgw emulate netfault --listen-port 6511 --target 127.0.0.1:6510 \\
        --up loss=0.05,jitter_s=0.005 --down loss=0.05,reorder=0.02 --seed 3
    hilgw emulate robot --sensor-port 6511
    hilgw driver egm --port 6510 --controller-port <the proxy's relay port, printed>

    # HSP: the driver sends to the proxy, which forwards to the platform on 7410
    hilgw emulate netfault --listen-port 7411 --target 127.0.0.1:7410 \\
        --up burst_prob=0.01,burst_len=10

``--up`` faults the client → target direction, ``--down`` the way back; each is
a comma-separated list of ``NAME=VALUE`` (``loss``, ``burst_prob``,
``burst_len``, ``delay_s``, ``jitter_s``, ``duplicate``, ``reorder``,
``reorder_hold_s``). Prints both addresses at start and the counters every
``--status-s``; stops on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import threading
from dataclasses import fields
from types import FrameType
from typing import TYPE_CHECKING

from hilmsg.signals import set_from_signal, wait

if TYPE_CHECKING:
    from sim_backends.netfault.proxy import LinkFaults


def register_emulator(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "netfault",
        help="UDP proxy injecting loss, bursts, delay, jitter, duplicates, reordering",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--target", required=True, metavar="HOST:PORT", help="where to forward")
    p.add_argument("--listen-host", default="127.0.0.1")
    p.add_argument("--listen-port", type=int, default=0, help="0: the OS picks (printed)")
    p.add_argument("--relay-port", type=int, default=0, help="source port towards the target")
    p.add_argument("--up", default="", metavar="FAULTS", help="client → target faults")
    p.add_argument("--down", default="", metavar="FAULTS", help="target → client faults")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--status-s", type=float, default=2.0, help="print counters every N s (0: off)")
    p.set_defaults(func=run)


def parse_faults(text: str) -> LinkFaults:
    """``loss=0.1,jitter_s=0.005`` → :class:`~sim_backends.netfault.proxy.LinkFaults`."""
    from hilmsg.errors import ConfigError
    from sim_backends.netfault.proxy import LinkFaults

    known = {f.name: f for f in fields(LinkFaults)}
    kwargs: dict[str, float | int] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, raw = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in known:
            raise ConfigError(f"fault {item!r}: expected NAME=VALUE, NAME one of {sorted(known)}")
        try:
            kwargs[name] = int(raw) if name == "burst_len" else float(raw)
        except ValueError as exc:
            raise ConfigError(f"fault {item!r}: {exc}") from exc
    return LinkFaults(**kwargs)  # type: ignore[arg-type]


def parse_address(text: str) -> tuple[str, int]:
    from hilmsg.errors import ConfigError

    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"{text!r}: expected HOST:PORT")
    return (host, int(port))


def run(args: argparse.Namespace) -> int:
    from hilmsg.errors import ConfigError
    from sim_backends.netfault.proxy import NetFaultProxy, ProxyConfig

    try:
        up, down = parse_faults(args.up), parse_faults(args.down)
        cfg = ProxyConfig(
            target=parse_address(args.target),
            listen=(args.listen_host, args.listen_port),
            relay=(args.listen_host, args.relay_port),
            upstream=up,
            downstream=down,
            seed=args.seed,
        )
        proxy = NetFaultProxy(cfg)
        proxy.start()
    except ConfigError as exc:
        print(f"hilgw emulate netfault: {exc}")
        return 2
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)  # not stop.set(): see hilmsg.signals

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    lh, lp = proxy.address
    rh, rp = proxy.relay_address
    th, tp = cfg.target
    print(f"netfault: clients send to {lh}:{lp}; forwarding from {rh}:{rp} to {th}:{tp}")
    print(f"netfault: up {up}; down {down}; seed {args.seed}", flush=True)
    try:
        deadline = None if args.duration is None else threading.Timer(args.duration, stop.set)
        if deadline is not None:
            deadline.daemon = True
            deadline.start()
        while not wait(stop, args.status_s if args.status_s > 0 else None):
            s = proxy.stats()
            for name, d in (("up", s.upstream), ("down", s.downstream)):
                print(
                    f"netfault {name}: rx {d.received} fwd {d.forwarded} lost {d.lost}"
                    f"+{d.burst_lost} dup {d.duplicated} reord {d.reordered}",
                    flush=True,
                )
        if proxy.error is not None:
            print(f"netfault: proxy thread died: {proxy.error!r}")
            return 1
    finally:
        proxy.close()
    return 0
