"""Standard Denavit–Hartenberg forward kinematics of the IRB 7600: a cross-check only.

Parameters from ``docs/kinematics.md`` (section 2): ``d = [c1, 0, 0, c3, 0, c4]``,
``a = [a1, c2, −a2, 0, 0, 0]``, ``α = [−90, 0, −90, 90, −90, 0]°``, θ offset
``[0, −90, 0, 0, 0, 180]°``, with ``T_i = Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)``.

With these offsets the DH joint directions and the DH end frame coincide with
the URDF/OPW convention (joint signs +1, frame 6 = tool0): the tests assert
it to 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.robot.params import OpwGeometry

FloatArray = NDArray[np.float64]

DH_ALPHA = tuple(math.radians(v) for v in (-90.0, 0.0, -90.0, 90.0, -90.0, 0.0))
DH_THETA_OFFSET = tuple(math.radians(v) for v in (0.0, -90.0, 0.0, 0.0, 0.0, 180.0))


def dh_table(geom: OpwGeometry) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(d, a)`` of the standard DH table (m) for an OPW geometry."""
    d = (geom.c1, 0.0, 0.0, geom.c3, 0.0, geom.c4)
    a = (geom.a1, geom.c2, -geom.a2, 0.0, 0.0, 0.0)
    return d, a


def dh_fk(geom: OpwGeometry, q: ArrayLike) -> FloatArray:
    """Flange pose ``X_RF`` from the DH chain, in the project's joint convention."""
    qa = np.asarray(q, dtype=np.float64)
    d, a = dh_table(geom)
    X = np.eye(4)
    for i in range(6):
        th = qa[i] + DH_THETA_OFFSET[i]
        ct, st = math.cos(th), math.sin(th)
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        T = np.array(
            [
                [ct, -st * ca, st * sa, a[i] * ct],
                [st, ct * ca, -ct * sa, a[i] * st],
                [0.0, sa, ca, d[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        X = X @ T
    return X
