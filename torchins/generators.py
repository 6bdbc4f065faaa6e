"""Built-in synthetic trajectories, smooth enough for finite-difference IMU readings to be physically plausible.

All generators return a `Trajectory` sampled at `freq` Hz from t = 0 to `duration` s (inclusive), in a local NED
frame starting near the origin. Attitudes follow the flight path: yaw along the horizontal velocity, pitch equal to
the flight-path angle (zero angle of attack and sideslip), roll the coordinated-turn bank angle
`atan(V_h * yaw_rate / g)`. Positions are C^infinity (figure-eight) or C^3 (survey), attitudes at least C^2.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from . import so3
from .errors import bad_input
from .imu import GRAVITY
from .trajectory import MIN_SAMPLES, Trajectory


def _time_grid(duration: float, freq: float, where: str) -> np.ndarray:
    for field, x in (("duration", duration), ("freq", freq)):
        if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
            raise bad_input(where, field, x, "a finite number > 0")
    n = int(math.floor(duration * freq * (1 + 1e-12))) + 1
    if n < MIN_SAMPLES:
        raise bad_input(where, "duration*freq", duration * freq, f"at least {MIN_SAMPLES - 1} sampling intervals")
    return np.arange(n) / freq


def _flight_path_attitude(vel: np.ndarray, yaw_rate: np.ndarray, g: float) -> np.ndarray:
    """ZYX Euler angles `(T, 3)` rad of a vehicle flying along `vel (T, 3)` m/s NED turning at `yaw_rate (T,)`."""
    vh = np.hypot(vel[:, 0], vel[:, 1])
    yaw = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    pitch = np.arctan2(-vel[:, 2], vh)
    roll = np.arctan(vh * yaw_rate / g)
    return np.stack((roll, pitch, yaw), -1)


def _trajectory(t, p, euler, name) -> Trajectory:
    return Trajectory.from_arrays(torch.from_numpy(t), torch.from_numpy(p), euler=torch.from_numpy(euler),
                                  where=name, name=name)


def static(duration: float = 10.0, freq: float = 100.0, position=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0),
           name: str = "static") -> Trajectory:
    """Vehicle at rest at `position` (m, NED) with constant attitude `euler` (roll, pitch, yaw, rad).

    The noise-free IMU then reads zero angular rate and the specific force `-R^T g_n` (1 g upwards).
    """
    t = _time_grid(duration, freq, "generators.static")
    p = np.broadcast_to(np.asarray(position, dtype=np.float64), (t.size, 3)).copy()
    e = np.broadcast_to(np.asarray(euler, dtype=np.float64), (t.size, 3)).copy()
    return _trajectory(t, p, e, name)


def figure_eight(duration: float = 120.0, freq: float = 100.0, north_amplitude: float = 50.0,
                 east_amplitude: float = 25.0, period: float = 60.0, altitude: float = 0.0,
                 altitude_amplitude: float = 0.0, altitude_period: float = 120.0, g: float = GRAVITY,
                 name: str = "figure_eight") -> Trajectory:
    """Lemniscate (figure-eight) flight, closed form.

    `north = A sin(2 pi t / P)`, `east = B sin(4 pi t / P)`, `down = -(altitude + h sin(2 pi t / P_h))` with
    A = `north_amplitude` m, B = `east_amplitude` m, P = `period` s, h = `altitude_amplitude` m and
    P_h = `altitude_period` s. Yaw along the velocity (unwrapped), pitch the flight-path angle, roll the
    coordinated-turn bank. The defaults match the shipped `lemniscate_600s.csv` positions and yaw (speed ~5 m/s,
    bank up to ~6 deg; its recorded roll/pitch are not a coordinated turn). With A, B > 0 the speed never
    vanishes, so the heading is defined everywhere.
    """
    where = "generators.figure_eight"
    for field, x in (("north_amplitude", north_amplitude), ("east_amplitude", east_amplitude),
                     ("period", period), ("altitude_period", altitude_period)):
        if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
            raise bad_input(where, field, x, "a finite number > 0")
    t = _time_grid(duration, freq, where)
    w, wh = 2 * math.pi / period, 2 * math.pi / altitude_period
    A, B, h = north_amplitude, east_amplitude, altitude_amplitude
    s1, c1, s2, c2 = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t)
    p = np.stack((A * s1, B * s2, -(altitude + h * np.sin(wh * t))), -1)
    vel = np.stack((A * w * c1, 2 * B * w * c2, -h * wh * np.cos(wh * t)), -1)
    acc_n, acc_e = -A * w * w * s1, -4 * B * w * w * s2
    yaw_rate = (vel[:, 0] * acc_e - vel[:, 1] * acc_n) / (vel[:, 0] ** 2 + vel[:, 1] ** 2)
    return _trajectory(t, p, _flight_path_attitude(vel, yaw_rate, g), name)


# ------------------------------------------------------------------------------------------ survey flight
def _smootherstep(x: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 ramp on [0, 1] with zero first and second derivatives at both ends (C^2 overall)."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _smootherstep_integral(x: np.ndarray) -> np.ndarray:
    """`int_0^x smootherstep`, continued linearly (slope 1) beyond x = 1; equals 1/2 at x = 1."""
    xc = np.clip(x, 0.0, 1.0)
    return xc**4 * (2.5 - 3 * xc + xc * xc) + np.maximum(x - 1.0, 0.0)


def _pulse(t: np.ndarray, start: float, ramp: float, hold: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit-height trapezoid with smootherstep edges (rise `ramp`, plateau `hold`, fall `ramp`, s) starting at
    `start`: returns its value and its running integral (s) at `t`."""
    x_up = (t - start) / ramp
    x_down = (t - start - ramp - hold) / ramp
    value = _smootherstep(x_up) - _smootherstep(x_down)
    integral = ramp * (_smootherstep_integral(x_up) - _smootherstep_integral(x_down))
    return value, integral


def _gauss_cumulative(fun, t: np.ndarray) -> np.ndarray:
    """`int_{t_0}^{t_k} fun` at every sample `(T, m)`: 4-point Gauss-Legendre per interval, then a cumulative
    sum (quadrature error ~ dt^8 f^(8), far below rounding for the smooth integrands here)."""
    x, wts = np.polynomial.legendre.leggauss(4)
    a, b = t[:-1], t[1:]
    half = 0.5 * (b - a)
    nodes = 0.5 * (a + b)[:, None] + half[:, None] * x[None, :]  # (T-1, 4)
    vals = fun(nodes.reshape(-1)).reshape(nodes.shape + (-1,))  # (T-1, 4, m)
    steps = half[:, None] * np.einsum("q,kqm->km", wts, vals)
    return np.concatenate((np.zeros((1, steps.shape[1])), np.cumsum(steps, 0)), 0)


def fixed_wing_survey(duration: float = 600.0, freq: float = 100.0, airspeed: float = 18.0,
                      altitude: float = 100.0, climb_rate: float = 3.0, leg_length: float = 800.0,
                      bank: float = math.radians(25.0), roll_time: float = 2.0, heading: float = 0.0,
                      g: float = GRAVITY, name: str = "fixed_wing_survey") -> Trajectory:
    """Synthetic fixed-wing mapping flight at constant airspeed (no wind, so airspeed = ground speed).

    From the origin at ground level, heading `heading` (rad from north): a straight climb at vertical speed
    `climb_rate` m/s (entered and left with `roll_time` s smootherstep ramps) to `altitude` m, then a lawnmower
    pattern of straight legs (`leg_length` m of straight flight, the first one including the climb) joined by
    alternating right/left 180-degree turns at bank angle `bank` rad (yaw rate `g tan(bank) / V`, entered and left
    over `roll_time` s), until `duration` s. Leg spacing is about `2 V^2 / (g tan bank)` (~140 m by default).

    The yaw rate and vertical speed are C^2 (quintic ramps), so positions are C^3 and attitudes C^2.
    Positions integrate the velocity with Gauss-Legendre quadrature.
    """
    where = "generators.fixed_wing_survey"
    for field, x in (("airspeed", airspeed), ("altitude", altitude), ("climb_rate", climb_rate),
                     ("leg_length", leg_length), ("bank", bank), ("roll_time", roll_time)):
        if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
            raise bad_input(where, field, x, "a finite number > 0")
    if climb_rate >= airspeed:
        raise bad_input(where, "climb_rate", climb_rate, f"less than airspeed = {airspeed} m/s")
    if bank >= math.pi / 2:
        raise bad_input(where, "bank", bank, "a bank angle < pi/2 rad")
    t = _time_grid(duration, freq, where)
    V = float(airspeed)
    rate = g * math.tan(bank) / V  # rad/s on the plateau of a turn
    turn_hold = math.pi / rate - roll_time  # heading change of a pulse = rate * (ramp + hold)
    climb_hold = altitude / climb_rate - roll_time
    if turn_hold < 0 or climb_hold < 0:
        raise bad_input(where, "roll_time", roll_time, f"at most {min(math.pi / rate, altitude / climb_rate):.3g} s "
                        "(shorter than a turn and than the climb)")
    leg_time = leg_length / V
    turn_time = 2 * roll_time + turn_hold
    starts = np.arange(leg_time, duration, leg_time + turn_time)
    signs = np.where(np.arange(starts.size) % 2 == 0, 1.0, -1.0)

    def profile(tt):
        """Yaw (rad), yaw rate (rad/s) and vertical speed (m/s, up) at times `tt`."""
        yaw = np.full_like(tt, heading)
        yaw_rate = np.zeros_like(tt)
        for s0, sign in zip(starts, signs):
            val, integ = _pulse(tt, s0, roll_time, turn_hold)
            yaw_rate += sign * rate * val
            yaw += sign * rate * integ
        climb, _ = _pulse(tt, 0.0, roll_time, climb_hold)
        return yaw, yaw_rate, climb_rate * climb

    def velocity(tt):
        yaw, _, up = profile(tt)
        vh = np.sqrt(V * V - up * up)
        return np.stack((vh * np.cos(yaw), vh * np.sin(yaw), -up), -1)

    p = _gauss_cumulative(velocity, t)
    _, yaw_rate, _ = profile(t)
    return _trajectory(t, p, _flight_path_attitude(velocity(t), yaw_rate, g), name)
