"""A smooth analytic flight for estimator tests: truth, and the sensor messages made from it.

Position, velocity and acceleration are closed forms; the attitude is a
smooth ZYX trajectory whose body rates come from the Euler rates. The IMU
sees the mean acceleration over each sample (Δv/Δt), as an integrating IMU
does, so the filter's propagation model is exact up to the rate integration.
"""

import math
from dataclasses import dataclass

import numpy as np

from controller.sensor_models import (
    BaroModelParams,
    GpsModelParams,
    GpsState,
    HeadingModelParams,
    ImuModelParams,
    Noise,
    baro_measure,
    gps_measure,
    heading_measure,
    imu_initial_bias,
    imu_measure,
    specific_force_B,
)
from controller.so3 import mat_from_euler, q_from_euler
from controller.vehicle import body_rates


def position(t):
    return (3.0 * math.sin(0.3 * t), 2.0 * math.sin(0.5 * t), 5.0 + 0.5 * math.sin(0.4 * t))


def velocity(t):
    return (0.9 * math.cos(0.3 * t), 1.0 * math.cos(0.5 * t), 0.2 * math.cos(0.4 * t))


def euler(t):
    return (0.05 * math.sin(0.7 * t), 0.06 * math.cos(0.5 * t), 0.8 + 0.3 * math.sin(0.2 * t))


def euler_dot(t):
    return (0.035 * math.cos(0.7 * t), -0.03 * math.sin(0.5 * t), 0.06 * math.cos(0.2 * t))


def omega_B(t):
    phi, theta, _ = euler(t)
    return body_rates(phi, theta, *euler_dot(t))


@dataclass
class Truth:
    t: float
    p: tuple
    v: tuple
    q: tuple
    accel_bias: tuple
    gyro_bias: tuple
    baro_bias: float
    yaw_bias: float


class NavSim:
    """Sensor streams of the analytic flight, seeded; ``gps_outages`` as (start, duration)."""

    def __init__(self, seed, imu_rate=250.0, gps_outages=(), gps_latency_s=0.1):
        self.noise = Noise(np.random.default_rng(seed))
        self.imu_p = ImuModelParams(rate_hz=imu_rate)
        self.gps_p = GpsModelParams(latency_s=gps_latency_s, outages=tuple(gps_outages))
        self.baro_p = BaroModelParams()
        self.head_p = HeadingModelParams()
        self.bias = imu_initial_bias(self.imu_p, self.noise)
        self.baro_bias = self.baro_p.bias_sigma_m * self.noise.normal()
        self.yaw_bias = self.head_p.yaw_bias_sigma_rad * self.noise.normal()
        self.gps_state = GpsState()
        self.dt = 1.0 / imu_rate

    def imu(self, t):
        dt = self.dt
        v0, v1 = velocity(t - dt), velocity(t)
        a = tuple((v1[i] - v0[i]) / dt for i in range(3))
        R = mat_from_euler(*euler(t))
        w0, w1 = omega_B(t - dt), omega_B(t)
        om = tuple(0.5 * (w0[i] + w1[i]) for i in range(3))
        self.bias, acc, gyr = imu_measure(
            self.imu_p, self.bias, specific_force_B(R, a), om, dt, self.noise
        )
        return acc, gyr

    def gps(self, t):
        self.gps_state, r = gps_measure(
            self.gps_p, self.gps_state, t, position(t), velocity(t), 0.2, self.noise
        )
        return r

    def baro(self, t):
        self.baro_bias, alt, _ = baro_measure(
            self.baro_p, self.baro_bias, position(t)[2], 0.02, self.noise
        )
        return alt

    def heading(self, t):
        from controller.so3 import euler_from_q

        return euler_from_q(
            heading_measure(self.head_p, self.yaw_bias, q_from_euler(*euler(t)), self.noise)
        )[2]

    def truth(self, t):
        return Truth(
            t,
            position(t),
            velocity(t),
            q_from_euler(*euler(t)),
            self.bias.accel_B_mps2,
            self.bias.gyro_B_rad_s,
            self.baro_bias,
            self.yaw_bias,
        )
