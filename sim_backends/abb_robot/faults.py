"""Fault injection of the emulated robot controller: every fault class an EGM sensor must survive.

A :class:`FaultConfig` is immutable; :meth:`EmulatedRobot.set_faults` swaps it
atomically at run time. Probabilities are per robot datagram (or per cycle
for the extra datagrams: garbage, foreign). The random stream is seeded, so a
run is repeatable up to the OS's timing.

========================  ============================================================
fault class               how
========================  ============================================================
loss, bursts of loss      ``loss``; ``burst_prob`` × ``burst_len``; ``sensor_loss``
duplicates                ``duplicate``
reordering                ``reorder`` (held back, sent after the next one)
0–20 ms jitter each way   ``jitter_out_s`` (robot → sensor), ``jitter_in_s`` (back)
silent sensor             ``sensor_loss = 1`` (or a stopped driver): CommTimeout, 41822
silent robot              :meth:`EmulatedRobot.silence`
RAPID stop/restart        :meth:`~EmulatedRobot.stop_rapid`, :meth:`~EmulatedRobot.start_rapid`
motors off, MCI error     :meth:`~EmulatedRobot.motors_off`, :meth:`~EmulatedRobot.mci_error`
new session               :meth:`~EmulatedRobot.start_rapid` (seqno back to ``seqno_start``)
premature convergence     ``premature_convergence_s``
foreign source address    ``foreign`` (a copy from another socket; another port on loopback)
truncated / random bytes  ``truncate``, ``garbage``
missing required fields   ``missing_required``
datagrams over 1024 B     ``oversize`` (every optional field filled: ~1.1 kB)
old force schema          the RobotWare profile (``6.08`` / ``6.10``)
unknown fields            ``unknown_fields``
NaN/Inf, wrong count      ``nan``, ``wrong_joint_count`` (in feedBack.joints)
quaternion sign flips     ``quat_flip`` (feedBack.cartesian.orient negated: same rotation)
seqno wrap at 2³²         ``seqno_start = 2**32 - n``
========================  ============================================================
"""

from __future__ import annotations

from dataclasses import dataclass

from hilmsg.errors import ConfigError


@dataclass(frozen=True)
class FaultConfig:
    seed: int = 0
    loss: float = 0.0
    burst_prob: float = 0.0
    burst_len: int = 0
    sensor_loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    jitter_out_s: float = 0.0
    jitter_in_s: float = 0.0
    garbage: float = 0.0
    truncate: float = 0.0
    missing_required: float = 0.0
    nan: float = 0.0
    wrong_joint_count: float = 0.0
    quat_flip: float = 0.0
    foreign: float = 0.0
    unknown_fields: bool = False
    oversize: bool = False
    seqno_start: int = 0
    premature_convergence_s: float | None = None

    def __post_init__(self) -> None:
        probs = (
            "loss", "burst_prob", "sensor_loss", "duplicate", "reorder", "garbage", "truncate",
            "missing_required", "nan", "wrong_joint_count", "quat_flip", "foreign",
        )  # fmt: skip
        for name in probs:
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"FaultConfig.{name} = {p}: a probability, 0..1")
        if self.burst_len < 0:
            raise ConfigError("FaultConfig.burst_len must be >= 0")
        if not 0.0 <= self.jitter_out_s <= 1.0 or not 0.0 <= self.jitter_in_s <= 1.0:
            raise ConfigError("FaultConfig jitter: 0..1 s")
        if not 0 <= self.seqno_start < 2**32:
            raise ConfigError("FaultConfig.seqno_start: a uint32")

    @classmethod
    def parse(cls, items: list[str]) -> FaultConfig:
        """From ``name=value`` strings (the CLI's ``--fault``)."""
        kwargs: dict[str, object] = {}
        fields = cls.__dataclass_fields__
        for item in items:
            name, sep, raw = item.partition("=")
            name = name.strip().replace("-", "_")
            if not sep or name not in fields:
                known = ", ".join(sorted(fields))
                raise ConfigError(f"--fault {item!r}: expected NAME=VALUE, NAME one of {known}")
            typ = str(fields[name].type)
            value: object
            try:
                if "bool" in typ:
                    value = raw.strip().lower() in ("1", "true", "yes", "on")
                elif typ == "int":
                    value = int(raw, 0)
                elif raw.strip().lower() == "none":
                    value = None
                else:
                    value = float(raw)
            except ValueError as exc:
                raise ConfigError(f"--fault {item!r}: {exc}") from exc
            kwargs[name] = value
        return cls(**kwargs)  # type: ignore[arg-type]
