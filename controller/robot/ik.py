"""Real-time inverse kinematics of the IRB 7600 (+ track) for 250 Hz streaming.

Per cycle (:meth:`RealTimeIk.step`), for a target pose ``X_RH`` of the sensor
head H in R (robot base at track = 0):

1. **Window.** The coordinates ``q = [track?, A1..A6]`` may move this cycle
   only inside a box: the joint limits with margin, the branch bands (|A5|
   kept ≥ ``wrist_min_rad`` on the present wrist side; A3 kept
   ``elbow_min_rad`` away from the stretched arm), and the per-cycle speed
   and acceleration limits (datasheet speeds; braking-aware, see
   :mod:`controller.motion_limits`).
2. **Solve.** Damped least squares, warm-started from the previous command
   extrapolated at its speed and acceleration (``q + q̇·dt + q̈·dt²/2``):
   ``dq = W⁻¹Jᵀ(JW⁻¹Jᵀ + λ²I)⁻¹e + N·z`` with ``e = log6(X_cur⁻¹·X_target)``
   (local frame), ``λ² = λ_max²·(1 − (σ_min/ε)²)`` when the smallest singular
   value σ_min of the weighted Jacobian falls below ε (damping grows near
   singularities, zero elsewhere), ``W`` the redundancy weights (track vs
   axes) and ``N·z`` the null-space posture task that pulls the track towards
   its preferred position (head abeam of the carriage, ``track_offset_m``).
   A coordinate that leaves the box is clipped and locked for the rest of
   the cycle, so the others take up the error.
3. **Re-seed.** If that does not converge (e.g. after sitting at a limit),
   the closed-form OPW solution of the same branch, unwrapped to the in-limit
   A4/A6 values nearest the previous command, is clipped into the box and the
   solve is repeated from it. Never a cold start inside the loop.
4. **Verdict.** REACHABLE: converged inside the window. CLAMPED: the command
   is within every limit and is sent, but short of the target, because the
   target is further than this cycle's speed/acceleration allow (it is
   reachable, the robot is catching up) or because a joint limit holds it
   within ``clamp_tolerance``. UNREACHABLE: no in-limit solution of the present
   branch exists (outside the workspace, beyond a joint limit, or only by a
   branch switch) and the clamped pose is too far off: nothing is sent, the
   robot holds (``IkResult.send`` is False) and the state keeps the previous
   command at rest. Every result carries the distance (position, rotation)
   between its pose and the target, and its reasons.

The state lives outside the solver (:class:`IkState`), so ``step`` is a pure
function of (options, model, state, target) apart from Pinocchio's scratch data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack as _lapack
from scipy.optimize import lsq_linear as _lsq_linear

from controller.motion_limits import braking_speed_bound, step_window
from controller.robot import fast_ik
from controller.robot.model import RobotModel
from controller.robot.opw import branch_of, opw_ik, unwrap_to_limits
from controller.robot.se3 import inverse
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

FloatArray = NDArray[np.float64]

__all__ = ["IkOptions", "IkResult", "IkState", "ReachCheck", "RealTimeIk"]

_LOCAL = pin.ReferenceFrame.LOCAL
_BOXED_BELOW = 1e-4  # m and rad: the bounded least squares finishes only near misses


@dataclass(frozen=True, slots=True)
class IkOptions:
    """Tuning of the real-time IK. Units: s, m, rad; weights per m (track) and per rad (axes)."""

    dt_s: float = 0.004  # one EGM cycle at 250 Hz
    max_iterations: int = 8
    # Iteration stop, near floating-point resolution at a 10 m reach: Newton converges
    # quadratically, so this costs at most ~1 more step than a loose tolerance would.
    tol_position_m: float = 1e-13
    tol_rotation_rad: float = 1e-12
    accept_position_m: float = 1e-6  # REACHABLE when within this (1 µm, 1 µrad)
    accept_rotation_rad: float = 1e-6
    sigma_threshold: float = 0.05  # ε: σ_min of the weighted Jacobian where damping starts
    damping_max: float = 0.05  # λ_max at σ_min = 0
    track_weight: float = 4.0  # W entry of the track: larger = the arm moves rather than the track
    posture_gain: float = 0.2  # null-space pull per iteration towards the preferred track position
    track_offset_m: float = 0.0  # preferred head position along the track, relative to the carriage
    elbow_min_rad: float = math.radians(2.0)  # band around the stretched arm (elbow singularity)
    clamp_tolerance_m: float = 0.005  # a limit-clamped pose this close is still sent (CLAMPED)
    clamp_tolerance_rad: float = math.radians(0.5)
    max_catch_up_rad: float = 0.5  # a goal further than this on an axis is a reconfiguration
    max_catch_up_m: float = 1.0  # same, for the track
    reseed: bool = True
    # The solve of every cycle compiled (controller.robot.fast_ik: the same algorithm on
    # the same chain, ~10x faster); False runs the Pinocchio reference, _solve.
    compiled: bool = True

    def __post_init__(self) -> None:
        problems = []
        for name in (
            "dt_s",
            "tol_position_m",
            "tol_rotation_rad",
            "accept_position_m",
            "accept_rotation_rad",
            "sigma_threshold",
            "track_weight",
            "clamp_tolerance_m",
            "clamp_tolerance_rad",
            "max_catch_up_rad",
            "max_catch_up_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                problems.append(f"{name} must be finite and > 0, got {v!r}")
        for name in ("damping_max", "posture_gain", "elbow_min_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                problems.append(f"{name} must be finite and >= 0, got {v!r}")
        if self.posture_gain > 1.0:
            problems.append(f"posture_gain must be <= 1 (per iteration), got {self.posture_gain}")
        if not 1 <= self.max_iterations <= 100:
            problems.append(f"max_iterations must be in 1..100, got {self.max_iterations}")
        if not (
            self.accept_position_m >= self.tol_position_m
            and self.accept_rotation_rad >= self.tol_rotation_rad
        ):
            problems.append("the acceptance tolerances must not be tighter than the iteration ones")
        if problems:
            raise ConfigError("IkOptions: " + "; ".join(problems))


@dataclass(frozen=True, slots=True, eq=False)
class IkState:
    """What the IK remembers between cycles: the last command, its speed, its branch."""

    q: FloatArray  # (nq,) [track?, A1..A6], m and rad
    qd: FloatArray  # (nq,) m/s and rad/s
    branch: int  # OPW branch 0..7 (= RAPID cfx), kept for the whole motion
    q_goal: FloatArray | None = None  # last closed-form goal while catching up (else None)
    qdd: FloatArray | None = None  # last command's acceleration, for the warm start


@dataclass(frozen=True, slots=True, eq=False)
class IkResult:
    """The outcome of one cycle. ``q``/``qd`` are the command when ``send`` is True.

    When UNREACHABLE, ``q`` is the previous command (hold) and ``qd`` zero;
    ``position_error_m``/``rotation_error_rad`` are then the distance of the
    best in-limit attempt from the target.
    """

    verdict: Verdict
    q: FloatArray
    qd: FloatArray
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    reseeded: bool
    reasons: tuple[str, ...]

    @property
    def q_arm_rad(self) -> FloatArray:
        """A1..A6 (rad)."""
        return self.q[1:] if self.q.size == 7 else self.q

    @property
    def track_m(self) -> float:
        """The track position (m); 0 without a track."""
        return float(self.q[0]) if self.q.size == 7 else 0.0

    @property
    def send(self) -> bool:
        """True when the command may be sent (REACHABLE or CLAMPED)."""
        return self.verdict != Verdict.UNREACHABLE


@dataclass(frozen=True, slots=True, eq=False)
class ReachCheck:
    """Answer of the closed-form reachability oracle for one target."""

    reachable: bool
    q: FloatArray | None  # an in-limit solution of the branch, nearest the reference
    reason: str


def _se3(X: FloatArray) -> pin.SE3:
    return pin.SE3(np.ascontiguousarray(X))  # from the 4×4 homogeneous matrix


class RealTimeIk:
    """The per-cycle IK of one robot (see the module docstring).

    One instance per loop (it owns Pinocchio scratch data); the state is
    passed in and returned, never kept here.
    """

    def __init__(self, robot: RobotModel, options: IkOptions | None = None) -> None:
        self.robot = robot
        self.options = options or IkOptions()
        cfg = robot.config
        self._model = robot.model
        self._data = robot.data
        self._fid = robot.head_id
        self._nq = robot.nq
        self._arm0 = 1 if cfg.track is not None else 0  # index of A1 in q
        self._geom = cfg.variant.geometry
        self._X_HF = inverse(cfg.X_FH)  # head → flange, for the OPW oracle
        self._speed = cfg.speed_max
        self._accel = cfg.accel_max
        self._lower = cfg.lower_margin
        self._upper = cfg.upper_margin
        winv = np.ones(self._nq)
        if cfg.track is not None:
            winv[0] = 1.0 / self.options.track_weight
        self._winv = winv
        self._chain = fast_ik.Chain(self._model, self._fid)
        self._bounds = [self._branch_bounds(k) for k in range(8)]
        self._a2a3 = cfg.a2a3_limits
        dt = self.options.dt_s
        # Distance from a bound beyond which braking never limits the speed
        # (v·dt + v²/(2a) ≤ d at v = v_max): the window's fast path.
        self._far = self._speed * dt + self._speed**2 / (2.0 * self._accel)
        self._dv = self._accel * dt
        g = self._geom
        k = math.hypot(g.a2, g.c3)
        self._reach_sq = ((g.c2 - k) ** 2 * (1 - 1e-9), (g.c2 + k) ** 2 * (1 + 1e-9))
        if cfg.track is not None:
            n = max(2, math.ceil((self._upper[0] - self._lower[0]) / 0.02) + 1)
            self._track_samples = np.linspace(self._lower[0], self._upper[0], n)  # 2 cm grid
            self._track_axis = np.asarray(cfg.track.axis_R, dtype=np.float64)
        else:
            self._track_samples = np.zeros(1)
            self._track_axis = np.zeros(3)

    # ------------------------------------------------------------ configuration

    def _branch_bounds(self, branch: int) -> tuple[FloatArray, FloatArray]:
        """Position bounds with margin, narrowed to keep the elbow and wrist on ``branch``."""
        lo, hi = self._lower.copy(), self._upper.copy()
        i3, i5 = self._arm0 + 2, self._arm0 + 4
        wmin = self.robot.config.wrist_min_rad
        if branch & 1:  # wrist 1: A5 < 0
            hi[i5] = min(hi[i5], -wmin)
        else:
            lo[i5] = max(lo[i5], wmin)
        # Elbow: θ3 + ψ = 0 (mod π) is the stretched arm; A3 = θ3 − π/2 there.
        g = self._geom
        psi = math.atan2(g.a2, g.c3)
        stretched = -psi + g.offsets[2]  # A3 at θ3 + ψ = 0
        emin = self.options.elbow_min_rad
        if branch & 2:  # elbow 1: sin(θ3 + ψ) < 0, i.e. A3 below the stretched angle
            hi[i3] = min(hi[i3], stretched - emin)
        else:
            lo[i3] = max(lo[i3], stretched + emin)
        return lo, hi

    # ------------------------------------------------------------ states

    def initial_state(self, q: ArrayLike) -> IkState:
        """The state at rest at measured coordinates ``q`` (e.g. from the first feedback).

        Raises ConfigError when ``q`` is beyond a hard limit or has the wrong size.
        """
        qa = np.array(q, dtype=np.float64)
        if qa.shape != (self._nq,) or not np.all(np.isfinite(qa)):
            raise ConfigError(f"initial q must be {self._nq} finite values, got {qa!r}")
        cfg = self.robot.config
        if np.any(qa < cfg.lower - 1e-9) or np.any(qa > cfg.upper + 1e-9):
            raise ConfigError(f"initial q {qa!r} is beyond the joint limits")
        branch = branch_of(self._geom, qa[self._arm0 :])
        return IkState(q=qa, qd=np.zeros(self._nq), branch=branch)

    def preferred_track(self, X_RH: FloatArray) -> float:
        """Track position of the redundancy policy: head abeam of the carriage (+ offset)."""
        track = self.robot.config.track
        if track is None:
            return 0.0
        s = float(np.dot(X_RH[:3, 3], track.axis_R)) - self.options.track_offset_m
        return float(min(max(s, self._lower[0]), self._upper[0]))

    # ------------------------------------------------------------ oracle

    def reach(
        self,
        X_RH: ArrayLike,
        branch: int | None = None,
        reference: ArrayLike | None = None,
        track_m: float | None = None,
        exhaustive: bool = True,
    ) -> ReachCheck:
        """Closed-form reachability of ``X_RH`` within the joint limits (with margins).

        With a track, ``track_m`` (e.g. the present one) and the preferred
        track position are tried first (the better solution of the two wins),
        then 7 positions spread over the travel, then (``exhaustive``) every
        reachable 2 cm sample of it. The loop's cycle passes ``exhaustive=False``:
        a truly unreachable pose would cost it the whole sweep every cycle.
        ``branch`` None accepts any branch; ``reference`` (nq,) picks the
        solution nearest to it (default: mid-range).
        """
        X = np.asarray(X_RH, dtype=np.float64)
        X_RF = X @ self._X_HF
        cfg = self.robot.config
        ref = (
            np.asarray(reference, dtype=np.float64)
            if reference is not None
            else 0.5 * (self._lower + self._upper)
        )
        # Groups of track positions, tried in order; the best solution of the first group
        # that has one wins: the present track (continuity) and the preferred one first,
        # each moved to the nearest position where the wrist centre is within the arm's
        # reach; then positions spread over the reachable part of the travel.
        groups: list[list[float]]
        if cfg.track is None:
            groups = [[0.0]]
        else:
            feasible = self._track_in_reach(X_RF)
            if feasible.size == 0:
                return ReachCheck(
                    False, None, "outside the workspace at every track position (beyond reach)"
                )
            wanted = [self.preferred_track(X)]
            if track_m is not None:
                wanted.insert(0, track_m)
            step = float(self._track_samples[1] - self._track_samples[0])
            first = []
            for w in wanted:
                clipped = min(max(w, self._lower[0]), self._upper[0])
                nearest = float(feasible[np.argmin(np.abs(feasible - clipped))])
                first.append(clipped if abs(nearest - clipped) <= step else nearest)
            spread = feasible[np.linspace(0, feasible.size - 1, 7).round().astype(int)]
            # Last, every reachable sample of the travel (2 cm apart): a pose whose joint
            # limits leave it only a narrow stretch of track is found there; only a pose
            # that the first two groups miss pays for it.
            tried = {*first, *(float(v) for v in spread)}
            rest = [float(v) for v in feasible if float(v) not in tried] if exhaustive else []
            groups = [first, [float(v) for v in spread], rest]
        axis = np.asarray(cfg.track.axis_R) if cfg.track is not None else np.zeros(3)
        outside = True
        best: FloatArray | None = None
        best_cost = math.inf
        for group in groups:
            for s in group:
                X_base = X_RF.copy()
                X_base[:3, 3] -= s * axis
                sols = opw_ik(self._geom, X_base)
                for k in range(8):
                    row = sols[k]
                    if math.isnan(row[0]):
                        continue
                    outside = False
                    if branch is not None and k != branch:
                        continue
                    lo, hi = self._bounds[k]
                    q_arm = unwrap_to_limits(
                        row, ref[self._arm0 :], lo[self._arm0 :], hi[self._arm0 :]
                    )
                    if q_arm is None:
                        continue
                    q = np.concatenate([[s], q_arm]) if cfg.track is not None else q_arm
                    if not self._a2a3_ok(q):
                        continue
                    cost = float(np.sum(self._winv_cost() * (q - ref) ** 2))
                    if cost < best_cost:
                        best, best_cost = q, cost
            if best is not None:
                return ReachCheck(True, best, "reachable")
        if outside:
            return ReachCheck(False, None, "outside the workspace (no closed-form solution)")
        if branch is not None:
            return ReachCheck(
                False,
                None,
                f"no solution of branch {branch} within the joint limits (with margins); "
                "reaching it needs a branch switch or a joint beyond its limit",
            )
        return ReachCheck(False, None, "every solution is beyond a joint limit (with margins)")

    def _track_in_reach(self, X_RF: FloatArray) -> FloatArray:
        """Track samples (m) at which the wrist centre is within the arm's reach (either shoulder).

        The OPW arm reaches a wrist centre iff its distance from the A2 axis
        circle, ``√((ρ ∓ a1)² + (z − c1)²)``, lies in ``[|c2 − k|, c2 + k]``
        (``k = √(a2² + c3²)``, ``ρ`` its distance from the A1 axis): a cheap,
        vectorised pre-filter before the closed form.
        """
        g = self._geom
        c = X_RF[:3, 3] - g.c4 * X_RF[:3, 2]
        cs = c[None, :] - self._track_samples[:, None] * self._track_axis[None, :]
        rho = np.sqrt(np.maximum(cs[:, 0] ** 2 + cs[:, 1] ** 2 - g.b * g.b, 0.0))
        dz2 = (cs[:, 2] - g.c1) ** 2
        front = (rho - g.a1) ** 2 + dz2
        back = (rho + g.a1) ** 2 + dz2
        r_lo, r_hi = self._reach_sq
        ok = ((front >= r_lo) & (front <= r_hi)) | ((back >= r_lo) & (back <= r_hi))
        return np.asarray(self._track_samples[ok], dtype=np.float64)

    def _winv_cost(self) -> FloatArray:
        w = np.ones(self._nq)
        if self.robot.config.track is not None:
            w[0] = self.options.track_weight
        return w

    def _a2a3_ok(self, q: FloatArray) -> bool:
        a2, a3 = q[self._arm0 + 1], q[self._arm0 + 2]
        return all(lim.k2 * a2 + lim.k3 * a3 <= lim.bound_rad for lim in self._a2a3)

    def seed(self, X_RH: ArrayLike, reference: ArrayLike, branch: int | None = None) -> IkState:
        """A state at rest on the closed-form solution nearest ``reference`` (before arming).

        Raises ConfigError with the oracle's reason when the target is unreachable.
        """
        ref = np.asarray(reference, dtype=np.float64)
        track_now = float(ref[0]) if self.robot.config.track is not None else None
        check = self.reach(X_RH, branch=branch, reference=ref, track_m=track_now)
        if not check.reachable or check.q is None:
            raise ConfigError(f"cannot seed the IK: {check.reason}")
        q = check.q
        return IkState(q=q, qd=np.zeros(self._nq), branch=branch_of(self._geom, q[self._arm0 :]))

    # ------------------------------------------------------------ per cycle

    def _solve(
        self,
        q: FloatArray,
        target: pin.SE3,
        lo: FloatArray,
        hi: FloatArray,
        s_pref: float,
    ) -> tuple[FloatArray, int, float, float]:
        """Warm-started weighted DLS inside the box ``[lo, hi]``; returns q, iterations, errors."""
        opts = self.options
        model, data, fid = self._model, self._data, self._fid
        winv = self._winv.copy()
        track = self._arm0 == 1
        p_t = target.translation
        lam2 = 1e-12
        ep = er = last_total = math.inf
        newly_locked = released = False
        factor: tuple[FloatArray, FloatArray] | None = None
        it = 0
        for it in range(opts.max_iterations + 1):
            pin.computeJointJacobians(model, data, q)  # forward kinematics included
            M = pin.updateFramePlacement(model, data, fid)
            err = pin.log6(M.actInv(target)).vector
            dp = M.translation - p_t
            ep = math.sqrt(float(dp @ dp))
            er = math.sqrt(float(err[3:] @ err[3:]))
            if ep <= opts.tol_position_m and er <= opts.tol_rotation_rad:
                break
            if it == opts.max_iterations:
                break
            total = ep + er  # m + rad: a progress measure only
            if total > 0.9 * last_total and not newly_locked:
                if released or not np.any(winv < self._winv):
                    break  # stalled (held by the window or a limit): iterating will not help
                # Locking is greedy: release every lock once, so that coordinates whose
                # step now points back inside the window are free again (active-set step).
                winv = self._winv.copy()
                released = True
                factor = None
            last_total = total
            newly_locked = False
            chord = False
            if factor is not None:
                # Chord step: the previous Jacobian and its Cholesky factor (same locks).
                # From a 250 Hz warm start the error is already ~1e-10 here, so the
                # linear rate of the chord method is ample, at a fraction of the cost.
                c, JW = factor
                x1, info = _lapack.dpotrs(c, err)
                chord = info == 0
                if chord:
                    dq = JW.T @ x1
            if not chord:
                J = pin.getFrameJacobian(model, data, fid, _LOCAL)
                JW = J * winv
                A = JW @ J.T
                if it == 0:
                    w, _, _ = _lapack.dsyev(A, compute_v=0)
                    smin2 = float(w[0])
                    eps2 = opts.sigma_threshold**2
                    lam2 = 1e-12
                    if smin2 < eps2:
                        lam2 += opts.damping_max**2 * (1.0 - max(smin2, 0.0) / eps2)
                A.flat[::7] += lam2  # the diagonal
                if track and it == 0 and opts.posture_gain > 0.0 and winv[0] > 0.0:
                    # Posture request kept inside half the track's window, so that it
                    # steers the redundancy without pinning the track at a bound; on
                    # the first step only (later steps are pure Newton on the task).
                    z0 = min(
                        max(opts.posture_gain * (s_pref - q[0]), 0.5 * (lo[0] - q[0])),
                        0.5 * (hi[0] - q[0]),
                    )
                    rhs = np.empty((6, 2))
                    rhs[:, 0] = err
                    rhs[:, 1] = J[:, 0] * z0
                    c, x, info = _lapack.dposv(A, rhs)
                    if info != 0:
                        x = np.linalg.lstsq(A, rhs, rcond=None)[0]
                    dq = JW.T @ (x[:, 0] - x[:, 1])
                    dq[0] += z0
                else:
                    c, x, info = _lapack.dposv(A, err)
                    if info != 0:
                        x = np.linalg.lstsq(A, err, rcond=None)[0]
                    dq = JW.T @ x
                factor = (c, JW) if info == 0 else None
            qn = q + dq
            out = (qn < lo) | (qn > hi)
            if out.any():
                qn = np.minimum(np.maximum(qn, lo), hi)
                newly_locked = bool(np.any(winv[out] > 0.0))
                winv[out] = 0.0  # locked at its bound for the rest of this cycle
                factor = None  # the locks changed: a fresh Jacobian next step
            q = qn
        return q, it, ep, er

    def _solve_fast(
        self, q: FloatArray, X: FloatArray, lo: FloatArray, hi: FloatArray, s_pref: float
    ) -> tuple[FloatArray, int, float, float]:
        """:meth:`_solve` compiled (:func:`controller.robot.fast_ik.solve`)."""
        opts, ch = self.options, self._chain
        out = np.empty(self._nq)
        it, ep, er = fast_ik.solve(
            q, X, lo, hi, s_pref, self._winv, self._arm0 == 1,
            ch.placements, ch.axes, ch.prismatic, ch.frame,
            opts.tol_position_m, opts.tol_rotation_rad, opts.max_iterations,
            opts.sigma_threshold, opts.damping_max, opts.posture_gain, out,
        )  # fmt: skip
        if it < 0:  # the reference's least-squares fallback
            return self._solve(q, _se3(X), lo, hi, s_pref)
        return out, it, ep, er

    def _solve_boxed(
        self, q: FloatArray, target: pin.SE3, lo: FloatArray, hi: FloatArray, iterations: int = 4
    ) -> tuple[FloatArray, int, float, float]:
        """Gauss-Newton with each linear step a bounded least-squares problem (BVLS).

        ``min |J·dq − e|`` subject to ``lo ≤ q + dq ≤ hi``, re-linearised up to
        ``iterations`` times. Slower than :meth:`_solve` (scipy), so only used
        when that one ends close to the target but short of it.
        """
        model, data, fid = self._model, self._data, self._fid
        ep = er = math.inf
        it = 0
        for it in range(iterations + 1):
            pin.computeJointJacobians(model, data, q)
            M = pin.updateFramePlacement(model, data, fid)
            err = pin.log6(M.actInv(target)).vector
            dp = M.translation - target.translation
            ep = math.sqrt(float(dp @ dp))
            er = math.sqrt(float(err[3:] @ err[3:]))
            if ep <= self.options.tol_position_m and er <= self.options.tol_rotation_rad:
                break
            if it == iterations:
                break
            J = pin.getFrameJacobian(model, data, fid, _LOCAL)
            lb = np.minimum(lo - q, 0.0)
            ub = np.maximum(hi - q, 0.0)
            step = _lsq_linear(J, err, bounds=(lb, ub + 1e-300), method="bvls").x
            q = np.minimum(np.maximum(q + step, lo), hi)
        return q, it, ep, er

    def _window(
        self, state: IkState, blo: FloatArray, bhi: FloatArray, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """:func:`step_window` over ``dt``, with a fast path when every axis is far from its
        bounds (the precomputed distances hold for the nominal period; a longer ``dt``
        takes the general path)."""
        q = state.q
        if dt == self.options.dt_s and (np.minimum(q - blo, bhi - q) >= self._far).all():
            low = q + np.maximum(state.qd - self._dv, -self._speed) * dt
            high = q + np.minimum(state.qd + self._dv, self._speed) * dt
            return np.minimum(low, high), high
        return step_window(q, state.qd, dt, blo, bhi, self._speed, self._accel)

    def _reconfiguration(self, q_star: FloatArray, q_now: FloatArray) -> str | None:
        """Why reaching ``q_star`` from ``q_now`` is a reconfiguration, not a catch-up (or None).

        A goal further than ``max_catch_up_rad`` on an axis (or ``max_catch_up_m``
        on the track) means a large swing (e.g. A1 round by 340° because the
        target left A1's range on the other side): never done mid-motion.
        """
        d = np.abs(q_star - q_now)
        names = (["track"] if self._arm0 else []) + [f"A{i}" for i in range(1, 7)]
        for i, name in enumerate(names):
            if self._arm0 and i == 0:
                if d[0] > self.options.max_catch_up_m:
                    return f"reachable only by moving the track {d[0]:.2f} m at once"
            elif d[i] > self.options.max_catch_up_rad:
                return (
                    f"reachable only by a reconfiguration ({name} by {math.degrees(d[i]):.0f}°), "
                    "not done mid-motion"
                )
        return None

    def _catch_up(
        self, state: IkState, q_star: FloatArray, lo: FloatArray, hi: FloatArray, dt: float
    ) -> FloatArray:
        """Per axis, the fastest move towards a (moving) goal ``q_star`` without overshoot.

        A goal inside this cycle's window is taken as it is. Otherwise the
        goal's speed is estimated from the previous cycle's goal; the command
        closes the gap at the speed from which the relative motion can
        still be braked to rest at the goal, ``v = v_goal + sign(d)·v_brake(|d|)``,
        then clipped into the window.
        """
        if np.all(q_star >= lo) and np.all(q_star <= hi):
            return q_star.copy()  # the goal is feasible this very cycle: take it
        v_goal = np.zeros(self._nq)
        if state.q_goal is not None:
            v_goal = np.clip((q_star - state.q_goal) / dt, -self._speed, self._speed)
        d = q_star - (state.q + v_goal * dt)
        v = v_goal + np.sign(d) * braking_speed_bound(np.abs(d), self._accel, dt)
        q = state.q + v * dt
        return np.asarray(np.minimum(np.maximum(q, lo), hi), dtype=np.float64)

    def _pose_error(self, q: FloatArray, target: pin.SE3) -> tuple[float, float]:
        pin.forwardKinematics(self._model, self._data, q)
        M = pin.updateFramePlacement(self._model, self._data, self._fid)
        dp = M.translation - target.translation
        er = pin.log3(M.rotation.T @ target.rotation)
        return math.sqrt(float(dp @ dp)), math.sqrt(float(er @ er))

    def step(
        self, state: IkState, X_RH: ArrayLike, dt_s: float | None = None
    ) -> tuple[IkState, IkResult]:
        """One cycle: the command towards ``X_RH`` (4×4, head in R) and the next state.

        ``dt_s`` is the time since the previous command (default: one period,
        ``options.dt_s``). After skipped periods the loop takes one step over all of
        them: the window (speed and acceleration limits) covers that time, so the
        command is as far as the robot may go in it, and no further.
        """
        opts = self.options
        dt = opts.dt_s if dt_s is None else float(dt_s)
        if not dt > 0.0 or not math.isfinite(dt):
            raise ValueError(f"dt_s {dt_s!r} must be a positive time")
        X = np.asarray(X_RH, dtype=np.float64)
        if X.shape != (4, 4) or not math.isfinite(float(X.sum())):  # NaN/inf anywhere
            return state_hold(state), _unreachable(state, ("target pose is not finite",))
        blo, bhi = self._bounds[state.branch]
        lo, hi = self._window(state, blo, bhi, dt)
        s_pref = self.preferred_track(X)
        # Warm start: the previous command extrapolated at its speed and acceleration.
        pred = state.q + state.qd * dt
        if state.qdd is not None:
            pred += (0.5 * dt * dt) * state.qdd
        q0 = np.minimum(np.maximum(pred, lo), hi)
        if opts.compiled:
            q, iters, ep, er = self._solve_fast(q0, np.ascontiguousarray(X), lo, hi, s_pref)
        else:
            q, iters, ep, er = self._solve(q0, _se3(X), lo, hi, s_pref)
        # Iterate to the tight tolerance, accept (REACHABLE) within the acceptance one.
        tol_p, tol_r = opts.accept_position_m, opts.accept_rotation_rad
        converged = ep <= tol_p and er <= tol_r
        target = _se3(X) if not converged else None  # Pinocchio's, for the rare paths below
        if target is not None and ep < _BOXED_BELOW and er < _BOXED_BELOW:
            # Within a hair of the target but held by the window: the greedy locks may
            # have picked the wrong coordinates. An exact box-constrained Gauss-Newton
            # settles it (rare; ~0.3 ms, so not tried when the target is plainly beyond).
            qb, itb, epb, erb = self._solve_boxed(q, target, lo, hi, iterations=2)
            iters += itb
            if epb + erb < ep + er:
                q, ep, er = qb, epb, erb
                converged = ep <= tol_p and er <= tol_r
        reseeded = False
        oracle: ReachCheck | None = None
        q_goal: FloatArray | None = None
        if target is not None and not converged:
            track_now = float(q0[0]) if self._arm0 else None
            oracle = self.reach(
                X, branch=state.branch, reference=q0, track_m=track_now, exhaustive=False
            )
            if oracle.q is not None:
                far = self._reconfiguration(oracle.q, q0)
                if far is not None:
                    oracle = ReachCheck(False, None, far)
            if oracle.q is not None and opts.reseed:
                # Catch up towards the closed-form solution q*, braking to arrive there at
                # rest (no overshoot), inside the window; then refine from there.
                # A goal inside the window is taken exactly; otherwise the catch-up
                # point is short of the target by construction (no polish: it could
                # not converge, and it would undo the braking profile).
                q_cu = self._catch_up(state, oracle.q, lo, hi, dt)
                reseeded = True
                ep, er = self._pose_error(q_cu, target)
                q = q_cu
                converged = ep <= tol_p and er <= tol_r
                if not converged:
                    q_goal = oracle.q
        reasons: list[str] = []
        if branch_of(self._geom, q[self._arm0 :]) != state.branch:
            reasons.append(f"the solution would switch branch (from {state.branch}); not sent")
        if not self._a2a3_ok(q):
            reasons.append("A2/A3 interdependent range exceeded; not sent")
        if reasons:
            return state_hold(state), _unreachable(state, tuple(reasons), ep, er, iters)
        if converged:
            verdict = Verdict.REACHABLE
        else:
            assert oracle is not None
            if oracle.reachable:
                verdict = Verdict.CLAMPED
                reasons.append(
                    f"limited by this cycle's speed/acceleration window: {ep * 1e3:.3f} mm, "
                    f"{math.degrees(er):.4f}° short of the target"
                )
            elif ep <= opts.clamp_tolerance_m and er <= opts.clamp_tolerance_rad:
                verdict = Verdict.CLAMPED
                reasons.append(
                    f"held at a joint limit {ep * 1e3:.3f} mm, {math.degrees(er):.4f}° from the "
                    f"target ({oracle.reason})"
                )
            else:
                reasons.append(
                    f"unreachable: {oracle.reason}; best in-limit pose {ep * 1e3:.1f} mm, "
                    f"{math.degrees(er):.2f}° away"
                )
                return state_hold(state), _unreachable(state, tuple(reasons), ep, er, iters)
        qd = (q - state.q) / dt
        result = IkResult(verdict, q, qd, ep, er, iters, reseeded, tuple(reasons))
        qdd = (qd - state.qd) / dt
        return IkState(q=q, qd=qd, branch=state.branch, q_goal=q_goal, qdd=qdd), result


def state_hold(state: IkState) -> IkState:
    """The state after a hold: the previous command, at rest (the controller stops the robot)."""
    return IkState(q=state.q, qd=np.zeros_like(state.qd), branch=state.branch)


def _unreachable(
    state: IkState,
    reasons: tuple[str, ...],
    ep: float = math.inf,
    er: float = math.inf,
    iters: int = 0,
) -> IkResult:
    return IkResult(
        Verdict.UNREACHABLE, state.q.copy(), np.zeros_like(state.qd), ep, er, iters, False, reasons
    )
