"""A RAPID module (ABB's robot language) of joint targets, for offline runs in RobotStudio.

Pure text generation (no I/O): :func:`rapid_module` returns the module's
source. What it writes, per ABB's RAPID reference (data types ``tooldata``,
``jointtarget``, ``robtarget``, ``confdata``, ``speeddata``; instruction
``MoveAbsJ``):

* ``PERS tooldata`` for the sensor head: the tool frame from ``X_FH`` (mm,
  quaternion), a placeholder load (to be replaced by ``LoadIdentify``).
* one ``CONST jointtarget`` per point: axes in degrees, the track as
  ``eax_a`` in mm, unused external axes ``9E+09``;
* the same point as a ``CONST robtarget`` (head in ``wobj0`` = frame R, mm,
  quaternion, ``confdata [cf1, cf4, cf6, cfx]``, ``eax_a`` = track), for
  inspection or ``MoveL``;
* ``PROC main()``: ``MoveAbsJ`` to the first point at a slow speed and
  ``fine``, then every point with ``\\T`` (the segment's duration, so the
  run keeps the planned timing), zones ``z50``, the last ``fine``;
* ``PROC main_linear()``: the same points by ``MoveL`` on the robtargets.

``confdata``: ``cf1``/``cf4``/``cf6`` are the quadrants (``floor(angle/90°)``)
of A1/A4/A6; ``cfx`` (0..7) is the arm configuration, which for this
project's OPW branch numbering equals the branch index (wrist centre in
front of/behind A1, forward/backward of the lower arm, A5 positive/negative).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from controller.robot.se3 import quat_from_rotation
from hilmsg.errors import ConfigError

__all__ = ["RapidPoint", "confdata", "rapid_module"]

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,31}$")
_UNUSED = "9E+09"


class RapidPoint:
    """One point of the export: joints, track, the head pose in R, segment time."""

    __slots__ = ("X_RH", "branch", "q_arm_rad", "segment_s", "track_m")

    def __init__(
        self,
        q_arm_rad: ArrayLike,
        track_m: float,
        X_RH: ArrayLike,
        branch: int,
        segment_s: float,
    ) -> None:
        self.q_arm_rad = np.asarray(q_arm_rad, dtype=np.float64)
        self.track_m = float(track_m)
        self.X_RH = np.asarray(X_RH, dtype=np.float64)
        self.branch = int(branch)
        self.segment_s = float(segment_s)
        if self.q_arm_rad.shape != (6,) or not np.all(np.isfinite(self.q_arm_rad)):
            raise ConfigError(f"RAPID point: six finite joint values needed, got {q_arm_rad!r}")
        if not 0 <= self.branch <= 7:
            raise ConfigError(f"RAPID point: branch must be 0..7, got {branch}")


def _num(v: float, decimals: int = 4) -> str:
    s = f"{v:.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def confdata(q_arm_rad: ArrayLike, branch: int) -> tuple[int, int, int, int]:
    """``[cf1, cf4, cf6, cfx]`` of a joint vector (see the module docstring)."""
    q = np.degrees(np.asarray(q_arm_rad, dtype=np.float64))
    return (
        math.floor(q[0] / 90.0),
        math.floor(q[3] / 90.0),
        math.floor(q[5] / 90.0),
        int(branch),
    )


def _pose_text(X: np.ndarray) -> str:
    p = X[:3, 3] * 1000.0
    w, x, y, z = quat_from_rotation(X[:3, :3])
    return (
        f"[{_num(p[0], 2)},{_num(p[1], 2)},{_num(p[2], 2)}],"
        f"[{_num(w, 8)},{_num(x, 8)},{_num(y, 8)},{_num(z, 8)}]"
    )


def rapid_module(
    name: str,
    points: Sequence[RapidPoint],
    X_FH: ArrayLike,
    header: Sequence[str] = (),
    tool_mass_kg: float = 5.0,
    approach_speed: str = "v200",
    tcp_speed_mm_s: float = 1000.0,
    track_speed_mm_s: float = 1000.0,
    with_track: bool = True,
) -> str:
    """The RAPID module text for ``points`` (see the module docstring).

    ``header`` lines become comments at the top. ``tcp_speed_mm_s`` and
    ``track_speed_mm_s`` make the ``speeddata`` used with ``\\T`` (an upper
    bound the controller may lower; ``\\T`` sets each segment's time).
    """
    if not _IDENT.match(name):
        raise ConfigError(f"RAPID module name {name!r} must be a letter then ≤ 31 of [A-Za-z0-9_]")
    if len(points) < 2:
        raise ConfigError("a RAPID export needs at least 2 points")
    if not (tool_mass_kg > 0 and math.isfinite(tool_mass_kg)):
        raise ConfigError(
            f"tool mass must be > 0 kg (RAPID rejects a zero load), got {tool_mass_kg}"
        )
    X_tool = np.asarray(X_FH, dtype=np.float64)
    width = max(2, len(str(len(points))))
    lines: list[str] = [f"MODULE {name}"]
    lines += [f"    ! {h}" if h else "    !" for h in header]
    lines += [
        "    !",
        "    ! Sensor head tool: frame from the flange (tool0), mm and quaternion [q1..q4].",
        "    ! The load is a placeholder: identify it (LoadIdentify) before running.",
        f"    PERS tooldata tHead := [TRUE,[{_pose_text(X_tool)}],"
        f"[{_num(tool_mass_kg, 3)},[0,0,{_num(X_tool[2, 3] * 500.0, 1)}],[1,0,0,0],0,0,0]];",
        "    ! Upper bound for the timed moves:",
        "    ! [v_tcp mm/s, v_ori deg/s, v_leax mm/s (the track), v_reax deg/s].",
        f"    CONST speeddata vRun := [{_num(tcp_speed_mm_s, 1)},100,"
        f"{_num(track_speed_mm_s, 1)},100];",
        "    !",
        "    ! Joint targets: axes 1-6 in degrees; external axis A (eax_a) = track in mm.",
    ]
    jt_names, rt_names = [], []
    for i, pt in enumerate(points, start=1):
        jt, rt = f"jp{i:0{width}d}", f"rp{i:0{width}d}"
        jt_names.append(jt)
        rt_names.append(rt)
        deg = np.degrees(pt.q_arm_rad)
        ax = ",".join(_num(v, 4) for v in deg)
        eax = _num(pt.track_m * 1000.0, 2) if with_track else _UNUSED
        ext = ",".join([eax] + [_UNUSED] * 5)
        lines.append(f"    CONST jointtarget {jt} := [[{ax}],[{ext}]];")
    lines += [
        "    !",
        "    ! The same points as robtargets: head (tHead) in wobj0, mm, quaternion,",
        "    ! confdata [cf1,cf4,cf6,cfx], external axis A = track in mm.",
    ]
    for pt, rt in zip(points, rt_names, strict=True):
        # From the values as written, so that the module is consistent with itself.
        written = np.radians(np.round(np.degrees(pt.q_arm_rad), 4))
        cf = ",".join(str(c) for c in confdata(written, pt.branch))
        eax = _num(pt.track_m * 1000.0, 2) if with_track else _UNUSED
        ext = ",".join([eax] + [_UNUSED] * 5)
        lines.append(f"    CONST robtarget {rt} := [{_pose_text(pt.X_RH)},[{cf}],[{ext}]];")
    lines += [
        "    !",
        "    ! Joint-space run with the planned timing (\\T = segment time in s).",
        "    PROC main()",
        f"        MoveAbsJ {jt_names[0]}, {approach_speed}, fine, tHead;",
    ]
    last = len(points) - 1
    for i in range(1, len(points)):
        zone = "fine" if i == last else "z50"
        seg = max(points[i].segment_s, 0.01)
        lines.append(f"        MoveAbsJ {jt_names[i]}, vRun\\T:={_num(seg, 3)}, {zone}, tHead;")
    lines += [
        "    ENDPROC",
        "    !",
        "    ! The same points by linear moves on the robtargets. The arm keeps configuration",
        "    ! cfx throughout; quadrant numbers may flip where an axis sits on a boundary",
        "    ! (e.g. A1 = 90 deg, A4 = 0), hence configuration monitoring off for this path.",
        "    PROC main_linear()",
        "        ConfL \\Off;",
        f"        MoveJ {rt_names[0]}, {approach_speed}, fine, tHead;",
    ]
    for i in range(1, len(points)):
        zone = "fine" if i == last else "z50"
        seg = max(points[i].segment_s, 0.01)
        lines.append(f"        MoveL {rt_names[i]}, vRun\\T:={_num(seg, 3)}, {zone}, tHead;")
    lines += ["    ENDPROC", "ENDMODULE", ""]
    return "\n".join(lines)
