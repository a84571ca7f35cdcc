"""The controller's side of the EGM sessions, written from the cell file: one RAPID module per
motion task (docs/egm/README.md, section 3).

A real IRC5 guides one mechanical unit per motion task, so a robot on a track is two EGM
sessions: ROB_1 in ``T_ROB1`` (:func:`robot_module`) and the track's unit in its own
MultiMove task (:func:`track_module`), each with its own UdpUc device and port. Both
modules take every number that must agree with the gateway from one :class:`EgmRapidCell`,
built from the cell file by :func:`from_cell` (the start pose, the ports' devices, the
sample rate, the speed bounds): ``hilgw export-rapid --egm DIR --config CELL`` writes them,
and ``tests/drivers/abb_egm/test_rapid.py`` holds ``docs/egm/`` to the shipped real cell.

What each module does, in order: move to the start at a fine point and nudge one axis by
a hair (EGM starts from a unit that RAPID has moved), meet the other task (``WaitSyncTask``),
set up and start the EGM joint motion (``EGMGetId``, ``EGMSetupUC``, ``EGMActJoint``,
``EGMRunJoint \\NoWaitCond``), supervise it with ``EGMGetState`` until the shared stop flag
is set or the session leaves RUNNING (either task's stop stops both), end it with
``EGMStop``, meet the other task again and ``EXIT`` (no restart in continuous run mode).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hilmsg.errors import ConfigError

if TYPE_CHECKING:
    from gateway.config import CellConfig

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,31}$")


@dataclass(frozen=True)
class EgmRapidCell:
    """Everything the two EGM modules say that the gateway must agree with."""

    cell: str
    variant: str  # IRB 7600 variant, e.g. "500/2.55"
    start_deg: tuple[float, float, float, float, float, float]  # A1..A6 at the start
    start_track_mm: float
    track_travel_mm: tuple[float, float]
    robot_port: int  # the robot's UdpUc device: RemotePort (= hilgw driver egm --port)
    track_port: int  # the track's UdpUc device: RemotePort (= --track-port)
    gateway_address: str  # both devices' RemoteAddress
    max_speed_deviation_deg_s: float  # above the fastest joint the loop commands
    max_speed_deviation_track_mm_s: float
    sample_rate_ms: int = 4
    comm_timeout_s: float = 1.0
    robot_task: str = "T_ROB1"
    track_task: str = "T_TRACK"
    track_unit: str = "TRACK_1"  # the track's mechanical unit, as in the Motion configuration
    robot_device: str = "HilEgmRob"
    track_device: str = "HilEgmTrack"
    egm_config: str = "default"  # External Motion Interface Data (Motion topic)
    source: str = ""  # the cell file it was written from

    def __post_init__(self) -> None:
        for name in ("robot_task", "track_task", "track_unit", "robot_device", "track_device"):
            if not _IDENT.match(getattr(self, name)):
                raise ConfigError(
                    f"RAPID name {name} = {getattr(self, name)!r} is not an identifier"
                )
        if self.sample_rate_ms % 4 or not 4 <= self.sample_rate_ms <= 400:
            raise ConfigError(f"\\SampleRate {self.sample_rate_ms} ms: a multiple of 4, 4..400")
        lo, hi = self.track_travel_mm
        if not lo <= self.start_track_mm <= hi:
            raise ConfigError(
                f"start track {self.start_track_mm:g} mm is outside the travel {lo:g}..{hi:g} mm"
            )
        if self.robot_port == self.track_port:
            raise ConfigError(f"both EGM sessions on port {self.robot_port}: each needs its own")


def from_cell(cfg: CellConfig, source: str = "") -> EgmRapidCell:
    """The EGM modules' numbers from a cell file (the track in its own task)."""
    from controller.robot.params import variant

    r = cfg.robot
    if r.track_session != "separate_task":
        raise ConfigError(
            f"robot.track = {r.track!r}: these modules guide the track in its own task "
            '(track = "separate_task")'
        )
    v = variant(r.variant)
    lo, hi = r.track_travel_m
    fastest = max(math.degrees(s) for s in v.speed_max_rad_s)
    return EgmRapidCell(
        cell=cfg.cell.name,
        variant=v.name,
        start_deg=tuple(float(a) for a in r.home_deg),  # type: ignore[arg-type]
        start_track_mm=r.home_track_m * 1e3,
        track_travel_mm=(lo * 1e3, hi * 1e3),
        robot_port=r.egm_port,
        track_port=r.track_egm_port,
        gateway_address=r.egm_bind,
        # 10 % above the datasheet's fastest axis: the loop plans within a fraction of it.
        max_speed_deviation_deg_s=round(1.1 * fastest),
        max_speed_deviation_track_mm_s=round(1.1 * r.track_speed_mps * 1e3),
        sample_rate_ms=4 * round(1e3 / cfg.loop.rate_hz / 4) or 4,
        source=source,
    )


def _n(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") if v != int(v) else str(int(v))


def _banner(c: EgmRapidCell, what: list[str]) -> list[str]:
    src = f" from {c.source}" if c.source else ""
    return [
        "    !" + "*" * 86,
        f"    ! Generated by `hilgw export-rapid --egm`{src} (cell {c.cell!r}).",
        "    ! Edit the cell file and generate again: the gateway reads the same numbers.",
        *("    ! " + line if line else "    !" for line in what),
        "    !" + "*" * 86,
    ]


_SHARED = """\
    ! The stop flag: set it TRUE (FlexPendant, RWS, a signal) to end the stream. A PERS of
    ! the same name is one datum in every task: {other} sees it, and sets it too when its
    ! own session leaves RUNNING, so that both tasks stop together.
    PERS bool hil_egm_stop := FALSE;
    ! The two motion tasks that start and stop together (WaitSyncTask).
    PERS tasks hil_egm_tasks{{2}} := [["{robot_task}"], ["{track_task}"]];
    VAR syncident hil_sync_start;
    VAR syncident hil_sync_stop;
    VAR egmident hil_egm_id;
    VAR egmstate hil_state;
    VAR bool hil_late;
"""

_SUPERVISE = """\
        ! \\NoWaitCond: RAPID goes on while EGM moves; the motion is supervised here. With
        ! \\NoWaitCond a communication timeout (event 41822, ERR_UDPUC_COMM) is always fatal:
        ! no ERROR handler can catch it, so this module has none. Instead the loop below
        ! reads the session's state every 0.1 s and ends the motion when it leaves RUNNING
        ! or when the stop flag is set. EGMWaitCond is not used: it waits for convergence,
        ! which a stream never reaches by design (\\CondTime 3600 s); EGMStop ends it, as in
        ! ABB's own streaming examples.
        WaitUntil EGMGetState(hil_egm_id) = EGM_STATE_RUNNING \\MaxTime:=2 \\TimeFlag:=hil_late;
        hil_state := EGMGetState(hil_egm_id);
        WHILE NOT hil_egm_stop AND hil_state = EGM_STATE_RUNNING DO
            WaitTime 0.1;
            hil_state := EGMGetState(hil_egm_id);
        ENDWHILE
        IF NOT hil_egm_stop THEN
            TPWrite "{module}: EGM left RUNNING; stopping both tasks";
            hil_egm_stop := TRUE;
        ENDIF
        ! EGM_STOP_HOLD: the unit stops where it is (\\RampOutTime has no meaning with it).
        IF hil_state = EGM_STATE_RUNNING EGMStop hil_egm_id, EGM_STOP_HOLD;
        EGMReset hil_egm_id;
"""


def _run_and_exit(module: str, other_task: str) -> list[str]:
    """The end of ``main`` (meet the other task, stream, meet again, EXIT) and the start of
    ``hil_egm_run``: the same in both modules."""
    return [
        f"        ! Both tasks open their sessions together ({other_task} waits here too).",
        "        WaitSyncTask hil_sync_start, hil_egm_tasks;",
        "        hil_egm_run;",
        "        WaitSyncTask hil_sync_stop, hil_egm_tasks;",
        f'        TPWrite "{module}: stream ended";',
        "        ! EXIT ends the cycle in every run mode (continuous too): restart from main.",
        "        EXIT;",
        "    ENDPROC",
        "",
        "    PROC hil_egm_run()",
        "        EGMReset hil_egm_id;",
        "        EGMGetId hil_egm_id;",
    ]


def robot_module(c: EgmRapidCell, name: str = "HilEgmRob") -> str:
    """The module of the robot's task: ROB_1 in EGM joint mode, A1..A6 in degrees."""
    start = ", ".join(_n(a) for a in c.start_deg)
    lines = [
        f"MODULE {name}",
        *_banner(
            c,
            [
                f"Task {c.robot_task}, mechanical unit ROB_1: IRB 7600-{c.variant}, "
                "EGM joint mode,",
                "A1..A6 in degrees. The track is its own mechanical unit, guided by task",
                f"{c.track_task} (HilEgmTrack.mod) over its own UdpUc device: EGM guides one",
                "mechanical unit per motion task.",
                "",
                f"UdpUc device {c.robot_device}: RemoteAddress {c.gateway_address}, "
                f"RemotePort {c.robot_port}",
                f"(= hilgw driver egm --port {c.robot_port}).",
            ],
        ),
        "",
        _SHARED.format(other=c.track_task, robot_task=c.robot_task, track_task=c.track_task),
        f'    CONST string hil_egm_device := "{c.robot_device}";',
        f'    CONST string hil_egm_config := "{c.egm_config}";',
        "    ! Convergence window per joint, degrees. It only ends a motion, which \\CondTime",
        "    ! keeps from happening while streaming.",
        "    CONST egm_minmax hil_conv := [-0.5, 0.5];",
        "    ! The start: the gateway holds here until the loop streams (the cell file's home).",
        f"    CONST jointtarget hil_start := [[{start}], "
        "[9E+09, 9E+09, 9E+09, 9E+09, 9E+09, 9E+09]];",
        "",
        "    PROC main()",
        "        VAR jointtarget hil_nudge;",
        "        hil_egm_stop := FALSE;",
        "        MoveAbsJ hil_start, v200, fine, tool0;",
        "        ! A real move to start from: a zero-length move to a pose already held may not",
        "        ! count as moved; A6 by 0.0001 degree does.",
        "        hil_nudge := hil_start;",
        "        hil_nudge.robax.rax_6 := hil_nudge.robax.rax_6 + 0.0001;",
        "        MoveAbsJ hil_nudge, v10, fine, tool0;",
        *_run_and_exit(name, c.track_task),
        "        ! \\Joint: joint mode. \\CommTimeout: seconds without a sensor datagram before",
        "        ! event 41822 stops the motion (the gateway's watchdog).",
        "        EGMSetupUC ROB_1, hil_egm_id, hil_egm_config, hil_egm_device",
        f"            \\Joint \\CommTimeout:={_n(c.comm_timeout_s)};",
        "        ! \\LpFilter: Hz. \\SampleRate: ms, a multiple of 4 (the gateway's loop period).",
        "        ! \\MaxSpeedDeviation: deg/s, above the fastest joint the loop commands (ABB's",
        "        ! default, 1 deg/s, makes the robot crawl). \\MaxPosDeviation: degrees.",
        "        EGMActJoint hil_egm_id \\Tool:=tool0 \\WObj:=wobj0",
        "            \\J1:=hil_conv \\J2:=hil_conv \\J3:=hil_conv",
        "            \\J4:=hil_conv \\J5:=hil_conv \\J6:=hil_conv",
        f"            \\LpFilter:=20 \\SampleRate:={c.sample_rate_ms} \\MaxPosDeviation:=1000",
        f"            \\MaxSpeedDeviation:={_n(c.max_speed_deviation_deg_s)};",
        "        ! EGM_STOP_HOLD: on a stop the robot holds. \\CondTime: an hour of convergence",
        "        ! before the motion would end by itself. \\RampInTime: s. \\PosCorrGain: 1, full",
        "        ! position correction.",
        "        EGMRunJoint hil_egm_id, EGM_STOP_HOLD \\NoWaitCond",
        "            \\J1 \\J2 \\J3 \\J4 \\J5 \\J6",
        "            \\CondTime:=3600 \\RampInTime:=0.5 \\PosCorrGain:=1;",
        _SUPERVISE.format(module=name).rstrip("\n"),
        "    ENDPROC",
        "ENDMODULE",
        "",
    ]
    return "\n".join(lines)


def track_module(c: EgmRapidCell, name: str = "HilEgmTrack") -> str:
    """The module of the track's task: the track's unit in EGM joint mode, mm."""
    lo, hi = c.track_travel_mm
    lines = [
        f"MODULE {name}",
        *_banner(
            c,
            [
                f"Task {c.track_task}, mechanical unit {c.track_unit}: the IRBT 7004 track, "
                "its own",
                "MultiMove motion task, EGM joint mode, the track in mm "
                f"(travel {_n(lo)}..{_n(hi)} mm",
                "in the gateway's limits). The sensor sees it as the session's externalJoints[0].",
                "",
                f"UdpUc device {c.track_device}: RemoteAddress {c.gateway_address}, "
                f"RemotePort {c.track_port}",
                f"(= hilgw driver egm --track-port {c.track_port}).",
                "",
                f"Set {c.track_unit} to the track's mechanical unit as the Motion configuration",
                "names it. ABB's manual documents EGMActJoint's \\J1..\\J7 for a robot's joints;",
                "that \\J1 names a track unit's one axis here, and that \\MaxSpeedDeviation (a",
                "deg/s argument) reads as mm/s for it, are for RobotStudio to confirm",
                "(docs/egm/README.md, commissioning, step 7).",
            ],
        ),
        "",
        _SHARED.format(other=c.robot_task, robot_task=c.robot_task, track_task=c.track_task),
        f'    CONST string hil_egm_device := "{c.track_device}";',
        f'    CONST string hil_egm_config := "{c.egm_config}";',
        "    ! Convergence window, mm. It only ends a motion (see \\CondTime).",
        "    CONST egm_minmax hil_conv_track := [-1, 1];",
        "    ! The start: the track at the cell file's home, in mm (robax unused: 9E+09).",
        "    CONST jointtarget hil_start := [[9E+09, 9E+09, 9E+09, 9E+09, 9E+09, 9E+09], "
        f"[{_n(c.start_track_mm)}, 9E+09, 9E+09, 9E+09, 9E+09, 9E+09]];",
        "",
        "    PROC main()",
        "        VAR jointtarget hil_nudge;",
        "        ! MoveExtJ: a unit without a TCP.",
        "        MoveExtJ hil_start, v200, fine;",
        "        ! A real move to start from (0.1 mm): a zero-length move may not count.",
        "        hil_nudge := hil_start;",
        "        hil_nudge.extax.eax_a := hil_nudge.extax.eax_a + 0.1;",
        "        MoveExtJ hil_nudge, v10, fine;",
        *_run_and_exit(name, c.robot_task),
        f"        EGMSetupUC {c.track_unit}, hil_egm_id, hil_egm_config, hil_egm_device",
        f"            \\Joint \\CommTimeout:={_n(c.comm_timeout_s)};",
        f"        ! \\MaxSpeedDeviation: above the track speed the loop commands, "
        f"{_n(c.max_speed_deviation_track_mm_s)} mm/s.",
        "        EGMActJoint hil_egm_id",
        "            \\J1:=hil_conv_track",
        f"            \\LpFilter:=20 \\SampleRate:={c.sample_rate_ms} \\MaxPosDeviation:=1000",
        f"            \\MaxSpeedDeviation:={_n(c.max_speed_deviation_track_mm_s)};",
        "        EGMRunJoint hil_egm_id, EGM_STOP_HOLD \\NoWaitCond",
        "            \\J1",
        "            \\CondTime:=3600 \\RampInTime:=0.5 \\PosCorrGain:=1;",
        _SUPERVISE.format(module=name).rstrip("\n"),
        "    ENDPROC",
        "ENDMODULE",
        "",
    ]
    return "\n".join(lines)
