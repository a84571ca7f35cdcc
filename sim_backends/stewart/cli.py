"""``hilgw emulate stewart``: an emulated Stewart platform controller (HSP v1 over UDP).

Examples::

    hilgw emulate stewart                                  # 127.0.0.1:7410, feedback at 250 Hz
    hilgw emulate stewart --port 0 --feedback-rate 100 --watchdog 0.2
    hilgw emulate stewart --command-loss 0.05 --feedback-corrupt 0.01 --delay 0.002
    hilgw emulate stewart --actuator-fault 3 --actuator-fault-after 5   # leg 3 fails at t = 5 s

Stops cleanly on Ctrl-C or SIGTERM and prints its counters.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from types import FrameType

from hilmsg.signals import set_from_signal


def register_emulator(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "stewart",
        help="emulated Stewart platform controller on HSP v1 (UDP)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from drivers.stewart.driver import DEFAULT_CONTROLLER_PORT

    p.add_argument("--host", default="127.0.0.1", help="bind address (default %(default)s)")
    p.add_argument(
        "--port",
        type=int,
        default=DEFAULT_CONTROLLER_PORT,
        help="UDP port (0: OS-chosen; default %(default)s)",
    )
    p.add_argument("--feedback-rate", type=float, default=250.0, help="feedback rate, Hz")
    p.add_argument("--watchdog", type=float, default=0.1, help="command stream watchdog, s")
    p.add_argument("--noise", type=float, default=0.0, help="length measurement noise σ, m")
    p.add_argument(
        "--audit-rate",
        type=float,
        default=None,
        help="audit the received stream's speed/acceleration at this stream rate, Hz",
    )
    g = p.add_argument_group("faults")
    g.add_argument("--command-loss", type=float, default=0.0, help="probability")
    g.add_argument("--feedback-loss", type=float, default=0.0, help="probability")
    g.add_argument("--delay", type=float, default=0.0, help="one-way delay both ways, s")
    g.add_argument("--jitter", type=float, default=0.0, help="extra uniform delay up to, s")
    g.add_argument("--command-corrupt", type=float, default=0.0, help="probability")
    g.add_argument("--feedback-corrupt", type=float, default=0.0, help="probability")
    g.add_argument("--actuator-fault", type=int, default=None, metavar="LEG", help="leg 1..6")
    g.add_argument(
        "--actuator-fault-after", type=float, default=0.0, metavar="S", help="fail at t = S"
    )
    g.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument(
        "--status-every", type=float, default=2.0, help="print the state every N s (0: never)"
    )


def run(args: argparse.Namespace) -> int:
    from hilmsg.errors import ConfigError
    from hilmsg.stewart import StewartFault
    from sim_backends.stewart.controller import ControllerParams
    from sim_backends.stewart.emulator import EmulatorConfig, LinkFaults, StewartEmulator

    try:
        if args.actuator_fault is not None and not 1 <= args.actuator_fault <= 6:
            raise ConfigError(f"--actuator-fault {args.actuator_fault}: legs are 1..6")
        cfg = EmulatorConfig(
            host=args.host,
            port=args.port,
            feedback_rate_hz=args.feedback_rate,
            controller=ControllerParams(
                watchdog_s=args.watchdog,
                noise_m=args.noise,
                audit_period_s=None if args.audit_rate is None else 1.0 / args.audit_rate,
                seed=args.seed,
            ),
            faults=LinkFaults(
                command_loss=args.command_loss,
                feedback_loss=args.feedback_loss,
                command_delay_s=args.delay,
                feedback_delay_s=args.delay,
                jitter_s=args.jitter,
                command_corrupt=args.command_corrupt,
                feedback_corrupt=args.feedback_corrupt,
                seed=args.seed,
            ),
        )
        emu = StewartEmulator(cfg)
        emu.configure()
    except (ConfigError, ValueError) as exc:
        print(f"hilgw emulate stewart: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)  # not stop.set(): see hilmsg.signals

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        host, port = emu.start()
        print(f"stewart emulator on udp {host}:{port}", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        fault_pending = args.actuator_fault is not None
        every = args.status_every if args.status_every > 0 else None
        last_status = t0
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                break
            if fault_pending and now - t0 >= args.actuator_fault_after:
                emu.set_actuator_fault(args.actuator_fault - 1)
                fault_pending = False
                print(f"actuator fault injected on leg {args.actuator_fault}", file=sys.stderr)
            if every is not None and now - last_status >= every:
                last_status = now
                t = emu.truth()
                s = emu.stats()
                z = t.p_PD_m[2]
                print(
                    f"{t.state.name:<8} faults {StewartFault.describe(t.faults):<12} "
                    f"z {z:.4f} m  rx {s.accepted} ({s.arrival_rate_hz:.0f} Hz) bad {s.rx_errors} "
                    f"tx {s.tx_feedback}",
                    file=sys.stderr,
                    flush=True,
                )
            stop.wait(0.05)
        if emu.error is not None:
            print(f"hilgw emulate stewart: server thread failed: {emu.error!r}", file=sys.stderr)
            return 1
        return 0
    finally:
        emu.stop()
        s = emu.stats()
        print(
            f"stewart emulator stopped: accepted {s.accepted}, invalid {s.rx_errors}, "
            f"watchdog trips {s.watchdog_trips}, limit violations {s.limit_violations}",
            file=sys.stderr,
        )
        for sig, handler in previous.items():
            signal.signal(sig, handler)
