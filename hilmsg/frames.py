"""Named frames and the small fixed-size vector types used in messages.

Frame letters (monogram notation, Drake style):

====  =====================================================================
W     scenario world: ENU-like, x east, y north, z up, origin at the scenario
      origin (the vehicle's start projected to the ground). Control runs here.
B     vehicle body: FLU (x forward, y left, z up), origin at the centre of mass.
C     the lab cell: z up, origin on the floor, the frame the cell file uses.
R     robot base (IRB 7600 base flange on its track carriage at track = 0).
F     robot flange (tool0).
H     sensor head on the flange (IMU, baro, camera): the vehicle's stand-in.
P     Stewart platform base (fixed to the floor).
D     deck: the Stewart platform's moving top, the landing pad's centre.
N     local NED about the configured geodetic origin (MAVLink's frame only;
      converted to W at the driver edge).
====  =====================================================================
"""

from enum import IntEnum

Vec3 = tuple[float, float, float]
"""A 3-vector in SI units; the field name says the frame and unit."""

Quat = tuple[float, float, float, float]
"""A unit quaternion ``(w, x, y, z)``."""

Joints6 = tuple[float, float, float, float, float, float]
"""Six joint values (robot axes A1..A6 or Stewart legs 1..6)."""

Vec4 = tuple[float, float, float, float]


class Frame(IntEnum):
    """Frames a message may be expressed in (see the module docstring)."""

    WORLD = 0
    BODY = 1
    CELL = 2
    ROBOT_BASE = 3
    FLANGE = 4
    SENSOR_HEAD = 5
    PLATFORM_BASE = 6
    DECK = 7
    NED = 8
