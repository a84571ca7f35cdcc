"""The MAVLink driver: a link, a session, and the bus, under the one device lifecycle.

::

    link (UDP/TCP/serial) ──bytes, rx_ns──► MavlinkSession ──samples──► bus
          ▲                                      │
          └──────── TIMESYNC, HEARTBEAT, ◄───────┘
                    SET_MESSAGE_INTERVAL

One reader thread waits on the link with ``poll`` (at most 20 ms, so the
periodic duties keep their rhythm), stamps each read with
``time.monotonic_ns()`` the moment it returns, feeds the session, publishes
the samples and sends what the session wants sent.

Lifecycle (``hilmsg.lifecycle``): ``configure()`` parses the connection and
opens the link (a UDP port is bound here, so :attr:`local_address` is known
before streaming); ``activate()`` starts the thread and the liveliness token;
``deactivate()`` stops it (idempotent, never raises); ``close()`` releases the
link. A stream link (TCP, serial) that fails is reopened every
``reconnect_s``; meanwhile the health is FAULT with the reason.

Outputs before the first valid input: only :class:`~hilmsg.health.DeviceHealth`
(OFFLINE, "no heartbeat ...") every ``health_period_s``. Samples are published
as they arrive; there is no deadline to miss: staleness is reported instead
(stream status and health).

Topics (``hilmsg.keys``): ``sensors/{imu,attitude,gps,baro,global_position,
landing_target}``, ``sensors/<stream>/status`` (SensorStreamStatus),
``mavlink/link`` (MavlinkLinkStatus), ``health/mavlink``, ``alive/mavlink``; with
``set_sim_seed`` it also drains ``mavlink/sim_seed`` (SimSeedRequest, polled by the
reader thread) and passes each seed on as PARAM_SET SIM_SEED (docs/mavlink.md).
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
import time
from collections.abc import Callable
from typing import Any

from drivers.mavlink.config import MavlinkConfig
from drivers.mavlink.session import MavlinkSession
from drivers.mavlink.transport import Endpoint, UdpLink, open_link, parse_connection
from hilmsg.bus import Bus, Poller, Publisher
from hilmsg.errors import NotReady
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.lifecycle import LifecycleState
from hilmsg.sensors import (
    AttitudeSample,
    BaroSample,
    GlobalPositionEstimate,
    GpsFix,
    ImuSample,
    LandingTargetFix,
    MavlinkLinkStatus,
    SensorStreamStatus,
    SimSeedRequest,
)

_STREAM_TYPES: dict[str, type[Any]] = {
    "imu": ImuSample,
    "attitude": AttitudeSample,
    "gps": GpsFix,
    "baro": BaroSample,
    "global_position": GlobalPositionEstimate,
    "landing_target": LandingTargetFix,
}
log = logging.getLogger("hilgw.mavlink")
_SELECT_S = 0.02
_SELECT_MS = round(_SELECT_S * 1e3)
_STATE_CHECK_NS = 20_000_000
DEVICE = "mavlink"


def link_status_key(keys: Keys) -> str:
    return keys.key("mavlink", "link")


def stream_status_key(keys: Keys, stream: str) -> str:
    return keys.key("sensors", stream, "status")


class MavlinkDriver:
    """See the module docstring. ``clock_ns`` must be the gateway clock (monotonic ns)."""

    def __init__(
        self,
        config: MavlinkConfig,
        bus: Bus,
        keys: Keys | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.config = config
        self.keys = keys or Keys()
        self._bus = bus
        self._clock = clock_ns
        self._state = LifecycleState.UNCONFIGURED
        self._endpoint: Endpoint | None = None
        self._link: Any = None
        self._session: MavlinkSession | None = None
        self._pubs: dict[str, Publisher[Any]] = {}
        self._stream_status_pubs: dict[str, Publisher[SensorStreamStatus]] = {}
        self._link_pub: Publisher[MavlinkLinkStatus] | None = None
        self._health_pub: Publisher[DeviceHealth] | None = None
        self._seed_poller: Poller[SimSeedRequest] | None = None
        self._seed_state = ""
        self._thread: threading.Thread | None = None
        self._poller: tuple[Any, select.poll] | None = None  # the link, registered once
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.last_health: DeviceHealth | None = None
        self.last_message_rates: dict[str, float] = {}  # per MAVLink message type, Hz
        self.published = 0
        self.tx_failures = 0
        self.publish_errors = 0
        self.error = ""

    # --- lifecycle -----------------------------------------------------------------------------
    @property
    def state(self) -> LifecycleState:
        return self._state

    @property
    def session(self) -> MavlinkSession:
        if self._session is None:
            raise NotReady(["the MAVLink driver is not configured"])
        return self._session

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound UDP address (host, port), e.g. after ``udpin:127.0.0.1:0``."""
        link = self._link
        return link.local_address if isinstance(link, UdpLink) else None

    def configure(self) -> None:
        if self._state not in (LifecycleState.UNCONFIGURED, LifecycleState.INACTIVE):
            raise NotReady([f"configure() in state {self._state.name}"])
        cfg = self.config
        self._endpoint = ep = parse_connection(cfg.connection, cfg.baud)
        if self._link is None:
            self._link = open_link(ep)
        self._session = MavlinkSession(cfg, datagram=self._link.datagram)
        k = self.keys
        self._pubs = {
            s.name: self._bus.publisher(k.sensor(s.name), _STREAM_TYPES[s.name])
            for s in cfg.streams
        }
        self._stream_status_pubs = {
            s.name: self._bus.publisher(stream_status_key(k, s.name), SensorStreamStatus)
            for s in cfg.streams
        }
        self._link_pub = self._bus.publisher(link_status_key(k), MavlinkLinkStatus)
        self._health_pub = self._bus.publisher(k.health(DEVICE), DeviceHealth)
        if cfg.set_sim_seed and self._seed_poller is None:
            self._seed_poller = self._bus.poller(k.sim_seed, SimSeedRequest, capacity=4)
        self._state = LifecycleState.INACTIVE

    def activate(self) -> None:
        if self._state == LifecycleState.UNCONFIGURED:
            self.configure()
        if self._state == LifecycleState.ACTIVE:
            return
        if self._state != LifecycleState.INACTIVE:
            raise NotReady([f"activate() in state {self._state.name}"])
        self._bus.declare_alive(self.keys.alive(DEVICE))
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavlink-driver", daemon=True)
        self._state = LifecycleState.ACTIVE
        self._thread.start()

    def deactivate(self) -> None:
        """Stop the reader thread; idempotent, never raises."""
        with contextlib.suppress(Exception):
            self._stop.set()
            t = self._thread
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)
            self._thread = None
            if self._state in (LifecycleState.ACTIVE, LifecycleState.ERROR):
                self._state = LifecycleState.INACTIVE
                self._publish_health(self._clock(), final=True)

    def close(self) -> None:
        self.deactivate()
        with contextlib.suppress(Exception):
            if self._seed_poller is not None:
                self._seed_poller.close()
        self._seed_poller = None
        with contextlib.suppress(Exception):
            if self._link is not None:
                self._link.close()
        self._link = None
        self._state = LifecycleState.CLOSED

    def __enter__(self) -> MavlinkDriver:
        self.activate()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- the reader thread ---------------------------------------------------------------------
    def _run(self) -> None:
        session = self.session
        cfg = self.config
        next_status = next_health = next_check = self._clock()
        last_state: HealthState | None = None
        next_reconnect = 0
        try:
            while not self._stop.is_set():
                link = self._link
                if link is None:
                    now = self._clock()
                    if now >= next_reconnect:
                        next_reconnect = now + int(cfg.reconnect_s * 1e9)
                        self._reopen(session)
                    self._stop.wait(_SELECT_S)
                else:
                    self._read_once(link, session)
                now = self._clock()
                if self._seed_poller is not None:
                    self._take_sim_seed(session)
                self._send_all(session.poll(now))
                if session.sim_seed_state != self._seed_state:
                    self._seed_state = session.sim_seed_state
                    self._log_sim_seed(session)
                if now >= next_health:
                    state = self._publish_health(now)
                    next_health = now + int(cfg.health_period_s * 1e9)
                    last_state = state
                elif now >= next_check:
                    # A change of state is published at once, not at the next period.
                    next_check = now + _STATE_CHECK_NS
                    if session.health_state(now, detail=False)[0] != last_state:
                        last_state = self._publish_health(now)
                        next_health = now + int(cfg.health_period_s * 1e9)
                if now >= next_status:
                    self._publish_status(now)
                    next_status = now + int(cfg.status_period_s * 1e9)
        except Exception as exc:  # the thread reports, it never dies silently
            self.error = f"reader thread failed: {exc!r}"
            session.link_error = self.error
            self._state = LifecycleState.ERROR
            with contextlib.suppress(Exception):
                self._publish_health(self._clock())

    def _read_once(self, link: Any, session: MavlinkSession) -> None:
        poller = self._poller
        if poller is None or poller[0] is not link:
            try:
                p = select.poll()
                p.register(link.fileno(), select.POLLIN)
            except (OSError, ValueError) as exc:
                self._link_failed(session, f"link {link.description} failed: {exc}")
                return
            self._poller = poller = (link, p)
        try:
            ready = poller[1].poll(_SELECT_MS)
        except (OSError, ValueError) as exc:
            self._link_failed(session, f"link {link.description} failed: {exc}")
            return
        if not ready:
            return
        if ready[0][1] & select.POLLNVAL:  # closed under us (select() raised here)
            self._link_failed(session, f"link {link.description} failed: not open")
            return
        for _ in range(64):  # drain what is queued, then do the periodic duties
            try:
                data = link.read()
            except OSError as exc:
                self._link_failed(session, f"link {link.description} failed: {exc}")
                return
            if data is None:
                self._link_failed(session, f"link {link.description} closed by the peer")
                return
            if not data:
                return
            rx_ns = self._clock()
            for stream, sample in session.feed(data, rx_ns):
                try:
                    self._pubs[stream].put(sample)
                    self.published += 1
                except Exception:
                    self.publish_errors += 1
            out = session.take_outgoing()
            if out:
                self._send_all(out)
            if not poller[1].poll(0):
                return  # nothing more queued: no read that fails (EAGAIN) to find that out

    def _take_sim_seed(self, session: MavlinkSession) -> None:
        assert self._seed_poller is not None
        for req, _rx in self._seed_poller.drain():
            try:
                session.request_sim_seed(req.seed)
            except ValueError as exc:
                log.warning("MAVLink: SimSeedRequest refused: %s", exc)
                continue

    def _log_sim_seed(self, session: MavlinkSession) -> None:
        state = session.sim_seed_state
        if state == "acknowledged":
            log.info("MAVLink: the flight controller draws its noise from SIM_SEED = %s",
                     session.sim_seed_acked)  # fmt: skip
        elif state == "not acknowledged":
            log.warning(
                "MAVLink: the flight controller did not acknowledge PARAM_SET SIM_SEED "
                "(not an emulated one?): its sensor noise is its own"
            )

    def _link_failed(self, session: MavlinkSession, reason: str) -> None:
        session.link_error = reason
        with contextlib.suppress(Exception):
            self._link.close()
        self._link = None

    def _reopen(self, session: MavlinkSession) -> None:
        assert self._endpoint is not None
        try:
            self._link = open_link(self._endpoint)
        except OSError as exc:
            session.link_error = f"cannot open {self._endpoint}: {exc}"
            return
        session.link_error = ""

    def _send_all(self, frames: list[bytes]) -> None:
        link = self._link
        for f in frames:
            if link is None or not link.write(f):
                self.tx_failures += 1

    def _publish_health(self, now: int, final: bool = False) -> HealthState:
        session = self.session
        h = session.health(now, DEVICE)
        if final:
            h = DeviceHealth(
                h.stamp_ns, h.seq, h.device, HealthState.OFFLINE, "driver stopped",
                0.0, h.period_jitter_us_p99, h.loss_ratio, h.rx_bad, h.tx_count, h.rx_count,
            )  # fmt: skip
        self.last_health = h
        if self._health_pub is not None:
            try:
                self._health_pub.put(h)
            except Exception:
                self.publish_errors += 1
        return h.state

    def _publish_status(self, now: int) -> None:
        session = self.session
        self.last_message_rates = session.message_rates(now)
        try:
            for st in session.stream_statuses(now):
                self._stream_status_pubs[st.stream].put(st)
            if self._link_pub is not None:
                self._link_pub.put(session.link_status(now))
        except Exception:
            self.publish_errors += 1
