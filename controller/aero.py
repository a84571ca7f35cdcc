"""Aerodynamic force and moment of the hybrid's wing and body (see :class:`WingParams`).

Computed in the body frame B (FLU) from the air-relative velocity and body
rates; internally in the aeronautical FRD convention of the cited source, then
converted back. The coefficients travel in a flat float array (``pack_wing``)
so the kernel compiles; ``aero_body`` is callable from Python as well.
"""

from __future__ import annotations

import math

import numpy as np

from controller._jit import jit
from controller.params import WingParams

# Indices into the packed wing array.
W_ENABLED, W_S, W_C, W_B, W_CL0, W_CLA, W_CD0, W_K = 0, 1, 2, 3, 4, 5, 6, 7
W_CM0, W_CMA, W_CMQ, W_CYB = 8, 9, 10, 11
W_CLB, W_CLP, W_CLR, W_CNB, W_CNP, W_CNR = 12, 13, 14, 15, 16, 17
W_A0, W_M, W_AX, W_AY, W_AZ, W_VMIN, W_RHO = 18, 19, 20, 21, 22, 23, 24
WING_SIZE = 25
BETA_LINEAR_RAD = 0.35  # 20°: sideslip beyond which the lateral derivatives plateau


def pack_wing(w: WingParams, rho: float) -> np.ndarray:
    """The wing and body coefficients as a float64 array for :func:`aero_body`."""
    a = np.zeros(WING_SIZE)
    a[W_ENABLED] = 1.0 if w.enabled else 0.0
    a[W_S], a[W_C], a[W_B] = w.area_m2, w.chord_m, w.span_m
    a[W_CL0], a[W_CLA], a[W_CD0] = w.cl0, w.cl_alpha, w.cd0
    a[W_K] = 1.0 / (math.pi * w.oswald * w.aspect_ratio)
    a[W_CM0], a[W_CMA], a[W_CMQ], a[W_CYB] = w.cm0, w.cm_alpha, w.cm_q, w.cy_beta
    a[W_CLB], a[W_CLP], a[W_CLR] = w.cl_beta, w.cl_p, w.cl_r
    a[W_CNB], a[W_CNP], a[W_CNR] = w.cn_beta, w.cn_p, w.cn_r
    a[W_A0], a[W_M] = w.stall_alpha_rad, w.stall_sharpness
    a[W_AX], a[W_AY], a[W_AZ] = w.body_drag_area_m2
    a[W_VMIN] = w.min_airspeed_mps
    a[W_RHO] = rho
    return a


@jit
def lift_drag_coefficients(wa: np.ndarray, alpha: float) -> tuple[float, float]:
    """CL, CD at angle of attack α (rad), blended to a flat plate beyond stall.

    Beard & McLain (2012) eq. 4.9: σ(α) blends the linear lift curve into the
    flat-plate 2·sign(α)·sin²α·cosα; the drag polar blends into 2·sin²α.
    """
    m, a0 = wa[W_M], wa[W_A0]
    # Exponents clipped: beyond ±50 the sigmoid is already 0 or 1.
    e1 = math.exp(min(50.0, max(-50.0, -m * (alpha - a0))))
    e2 = math.exp(min(50.0, max(-50.0, m * (alpha + a0))))
    sigma = (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2))
    sa, ca = math.sin(alpha), math.cos(alpha)
    cl_lin = wa[W_CL0] + wa[W_CLA] * alpha
    sign = 1.0 if alpha >= 0.0 else -1.0
    cl = (1.0 - sigma) * cl_lin + sigma * 2.0 * sign * sa * sa * ca
    cd_lin = wa[W_CD0] + cl_lin * cl_lin * wa[W_K]
    cd = (1.0 - sigma) * cd_lin + sigma * (wa[W_CD0] + 2.0 * sa * sa)
    return cl, cd


@jit
def aero_body(
    wa: np.ndarray, u: float, v: float, w: float, p: float, q: float, r: float
) -> tuple[float, float, float, float, float, float]:
    """(Fx, Fy, Fz, Mx, My, Mz) in body axes B (FLU), N and N·m.

    (u, v, w) is the vehicle's velocity relative to the air mass in B (m/s),
    (p, q, r) the body rates (rad/s).
    """
    k = -0.5 * wa[W_RHO]
    fx = k * wa[W_AX] * abs(u) * u
    fy = k * wa[W_AY] * abs(v) * v
    fz = k * wa[W_AZ] * abs(w) * w
    airspeed = math.sqrt(u * u + v * v + w * w)
    if wa[W_ENABLED] == 0.0 or airspeed < 1e-6:
        return fx, fy, fz, 0.0, 0.0, 0.0
    # FLU → FRD (x forward, y right, z down).
    vf, wf = -v, -w
    qf, rf = -q, -r
    alpha = math.atan2(wf, u)
    beta = math.asin(max(-1.0, min(1.0, vf / airspeed)))
    # The linear moment and side-force derivatives hold near the wing's design point;
    # beyond it they plateau (flying sideways or vertically is handled by the bluff body).
    a_lim = wa[W_A0]
    alpha_m = max(-a_lim, min(a_lim, alpha))
    beta_l = max(-BETA_LINEAR_RAD, min(BETA_LINEAR_RAD, beta))
    # The linear wing model means nothing near zero airspeed: fade it in.
    vmin = wa[W_VMIN]
    fade = min(1.0, airspeed / vmin) if vmin > 0.0 else 1.0
    s, c, b = wa[W_S], wa[W_C], wa[W_B]
    qbar_s = 0.5 * wa[W_RHO] * airspeed * airspeed * s * fade
    cl, cd = lift_drag_coefficients(wa, alpha)
    lift, drag = qbar_s * cl, qbar_s * cd
    sa, ca = math.sin(alpha), math.cos(alpha)
    xf = -drag * ca + lift * sa
    zf = -drag * sa - lift * ca
    b2v = b / (2.0 * airspeed)
    c2v = c / (2.0 * airspeed)
    yf = qbar_s * wa[W_CYB] * beta_l
    lf = qbar_s * b * (wa[W_CLB] * beta_l + (wa[W_CLP] * p + wa[W_CLR] * rf) * b2v)
    mf = qbar_s * c * (wa[W_CM0] + wa[W_CMA] * alpha_m + wa[W_CMQ] * qf * c2v)
    nf = qbar_s * b * (wa[W_CNB] * beta_l + (wa[W_CNP] * p + wa[W_CNR] * rf) * b2v)
    # FRD → FLU.
    return fx + xf, fy - yf, fz - zf, lf, -mf, -nf
