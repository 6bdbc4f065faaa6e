"""Built-in synthetic trajectories, smooth enough for finite-difference IMU readings to be physically plausible.

All generators return a `Trajectory` sampled at `freq` Hz from t = 0 to `duration` s (inclusive), in a local NED
frame starting near the origin. Aircraft attitudes follow the flight path: yaw along the horizontal velocity, pitch
equal to the flight-path angle (zero angle of attack and sideslip), roll the coordinated-turn bank angle
`atan(V_h * yaw_rate / g)`. The car drive has yaw along the road, pitch the road grade and zero roll, so its
velocity has no lateral or vertical body-frame component. Positions are C^infinity (figure-eight) or C^3 (survey,
car drive), attitudes at least C^2.
"""
from __future__ import annotations

__all__ = ["car_drive", "figure_eight", "fixed_wing_survey", "static"]

import math

import numpy as np
import torch

from ._renamed import renamed_keywords
from .errors import bad_input
from .imu import GRAVITY
from .trajectory import MIN_SAMPLES, Trajectory


def _check_numbers(where: str, fields: dict, zero: bool = False) -> None:
    """Each of `fields` ({name: value}) a finite number > 0 (>= 0 with `zero`), else a bad_input naming it."""
    for field, x in fields.items():
        if not (isinstance(x, (int, float)) and math.isfinite(x) and (x >= 0 if zero else x > 0)):
            raise bad_input(where, field, x, f"a finite number {'>=' if zero else '>'} 0")


def _time_grid(duration: float, freq: float, where: str) -> np.ndarray:
    _check_numbers(where, dict(duration=duration, freq=freq))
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


@renamed_keywords(g="gravity")
def figure_eight(duration: float = 120.0, freq: float = 100.0, north_amplitude: float = 50.0,
                 east_amplitude: float = 25.0, period: float = 60.0, altitude: float = 0.0,
                 altitude_amplitude: float = 0.0, altitude_period: float = 120.0, gravity: float = GRAVITY,
                 name: str = "figure_eight") -> Trajectory:
    """Lemniscate (figure-eight) flight, closed form.

    `north = A sin(2 pi t / P)`, `east = B sin(4 pi t / P)`, `down = -(altitude + h sin(2 pi t / P_h))` with
    A = `north_amplitude` m, B = `east_amplitude` m, P = `period` s, h = `altitude_amplitude` m and
    P_h = `altitude_period` s. Yaw along the velocity (unwrapped), pitch the flight-path angle, roll the
    coordinated-turn bank (`gravity` m/s^2). The defaults match the shipped `lemniscate_600s.csv` positions and yaw (speed ~5 m/s,
    bank up to ~6 deg; its recorded roll/pitch are not a coordinated turn). With A, B > 0 the speed never
    vanishes, so the heading is defined everywhere.
    """
    where = "generators.figure_eight"
    _check_numbers(where, dict(north_amplitude=north_amplitude, east_amplitude=east_amplitude, period=period,
                               altitude_period=altitude_period))
    t = _time_grid(duration, freq, where)
    w, wh = 2 * math.pi / period, 2 * math.pi / altitude_period
    A, B, h = north_amplitude, east_amplitude, altitude_amplitude
    s1, c1, s2, c2 = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t)
    p = np.stack((A * s1, B * s2, -(altitude + h * np.sin(wh * t))), -1)
    vel = np.stack((A * w * c1, 2 * B * w * c2, -h * wh * np.cos(wh * t)), -1)
    acc_n, acc_e = -A * w * w * s1, -4 * B * w * w * s2
    yaw_rate = (vel[:, 0] * acc_e - vel[:, 1] * acc_n) / (vel[:, 0] ** 2 + vel[:, 1] ** 2)
    return _trajectory(t, p, _flight_path_attitude(vel, yaw_rate, gravity), name)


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
    `start`: returns its value and its running integral (s) at `t`. Once the pulse is over the integral is the
    constant `ramp + hold` exactly (the difference of the two linear continuations would jitter by rounding,
    which a vehicle standing still after a pulse must not see)."""
    x_up = (t - start) / ramp
    x_down = (t - start - ramp - hold) / ramp
    value = _smootherstep(x_up) - _smootherstep(x_down)
    integral = ramp * (_smootherstep_integral(x_up) - _smootherstep_integral(x_down))
    return value, np.where(x_down >= 1.0, ramp + hold, integral)


def _pulse_train(t: np.ndarray, starts, heights, ramp: float, hold: float) -> tuple[np.ndarray, np.ndarray]:
    """Sum of `_pulse`s of the given `heights` starting at `starts` (all with the same `ramp` and `hold`, s):
    its value and running integral at `t` (height unit, and height unit x s)."""
    value, integral = np.zeros_like(t), np.zeros_like(t)
    for s0, h in zip(starts, heights):
        val, integ = _pulse(t, s0, ramp, hold)
        value += h * val
        integral += h * integ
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


@renamed_keywords(g="gravity")
def fixed_wing_survey(duration: float = 600.0, freq: float = 100.0, airspeed: float = 18.0,
                      altitude: float = 100.0, climb_rate: float = 3.0, leg_length: float = 800.0,
                      bank: float = math.radians(25.0), roll_time: float = 2.0, heading: float = 0.0,
                      gravity: float = GRAVITY, name: str = "fixed_wing_survey") -> Trajectory:
    """Synthetic fixed-wing mapping flight at constant airspeed (no wind, so airspeed = ground speed).

    From the origin at ground level, heading `heading` (rad from north): a straight climb at vertical speed
    `climb_rate` m/s (entered and left with `roll_time` s smootherstep ramps) to `altitude` m, then a lawnmower
    pattern of straight legs (`leg_length` m of straight flight, the first one including the climb) joined by
    alternating right/left 180-degree turns at bank angle `bank` rad (yaw rate `g tan(bank) / V`, g = `gravity`
    m/s^2, entered and left over `roll_time` s), until `duration` s. Leg spacing is about `2 V^2 / (g tan bank)` (~140 m by default).

    The yaw rate and vertical speed are C^2 (quintic ramps), so positions are C^3 and attitudes C^2.
    Positions integrate the velocity with Gauss-Legendre quadrature.
    """
    where = "generators.fixed_wing_survey"
    _check_numbers(where, dict(airspeed=airspeed, altitude=altitude, climb_rate=climb_rate, leg_length=leg_length,
                               bank=bank, roll_time=roll_time))
    if climb_rate >= airspeed:
        raise bad_input(where, "climb_rate", climb_rate, f"less than airspeed = {airspeed} m/s")
    if bank >= math.pi / 2:
        raise bad_input(where, "bank", bank, "a bank angle < pi/2 rad")
    t = _time_grid(duration, freq, where)
    V = float(airspeed)
    rate = gravity * math.tan(bank) / V  # rad/s on the plateau of a turn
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
        yaw_rate, turned = _pulse_train(tt, starts, rate * signs, roll_time, turn_hold)
        climb, _ = _pulse(tt, 0.0, roll_time, climb_hold)
        return heading + turned, yaw_rate, climb_rate * climb

    def velocity(tt):
        yaw, _, up = profile(tt)
        vh = np.sqrt(V * V - up * up)
        return np.stack((vh * np.cos(yaw), vh * np.sin(yaw), -up), -1)

    p = _gauss_cumulative(velocity, t)
    _, yaw_rate, _ = profile(t)
    return _trajectory(t, p, _flight_path_attitude(velocity(t), yaw_rate, gravity), name)


# ------------------------------------------------------------------------------------------ car drive
def car_drive(duration: float = 600.0, freq: float = 100.0, cruise_speed: float = 14.0, turn_speed: float = 6.0,
              accel: float = 1.5, stop_time: float = 5.0, block_length: float = 300.0, turn_radius: float = 15.0,
              steer_time: float = 1.5, turns=(1, -1), heading: float = 0.0, altitude_amplitude: float = 3.0,
              altitude_wavelength: float = 600.0, name: str = "car_drive") -> Trajectory:
    """Synthetic urban/suburban car drive: straight roads, 90-degree turns and stops, on a gently undulating road.

    One cycle of the pattern, repeated until `duration` s, starting at rest at the origin heading `heading` (rad
    from north):

    1. stand still for `stop_time` s (traffic light);
    2. accelerate to `cruise_speed` m/s, cruise, slow down to `turn_speed` m/s: `block_length` m of straight road;
    3. turn by 90 degrees at `turn_speed` on an arc of radius `turn_radius` m, the yaw rate (`turn_speed /
       turn_radius` rad/s on the arc) entered and left over `steer_time` s; turns follow `turns` cyclically,
       +1 right and -1 left (the default alternates);
    4. accelerate to `cruise_speed`, cruise, brake to a full stop: another `block_length` m of straight road.

    So turns are two blocks of straight road (plus the arc) apart, with a stop halfway; four cycles of
    `turns=(1, 1, 1, 1)` close a square and bring the car back to its start.

    Every speed change is a quintic (smootherstep) ramp with peak longitudinal acceleration `accel` m/s^2, i.e.
    lasting `15/8 |dv| / accel` s; `block_length` must leave room for the ramps. The altitude follows the distance
    `s` driven along the road, `altitude_amplitude * sin(2 pi s / altitude_wavelength)` m (0 for a flat road), so
    the car does not move vertically while it stands; `cruise_speed` and `turn_speed` are horizontal speeds.
    The defaults give ramps of 17.5 s (0 <-> 14 m/s) and 10 s (14 <-> 6 m/s), 5.5 s of cruise per block, a
    lateral acceleration of 2.4 m/s^2 in the turns, a grade of up to 3.1% and a cycle of ~76.5 s.

    Attitude: yaw along the road (the integrated yaw rate: defined, and held, while the car stands still), pitch
    the road grade `atan(dh/ds)`, roll zero (a rigid car on roads without cross-slope: the turns' centripetal
    acceleration shows as a lateral specific force, unlike an aircraft's coordinated turn). The velocity is thus
    along the body x axis (non-holonomic: no lateral or vertical body-frame velocity) and exactly zero during
    stops. Speed and yaw rate are C^2, so positions are C^3 and attitudes C^2. Positions integrate the velocity
    with Gauss-Legendre quadrature.
    """
    where = "generators.car_drive"
    _check_numbers(where, dict(cruise_speed=cruise_speed, turn_speed=turn_speed, accel=accel,
                               block_length=block_length, turn_radius=turn_radius, steer_time=steer_time,
                               altitude_wavelength=altitude_wavelength))
    _check_numbers(where, dict(stop_time=stop_time, altitude_amplitude=altitude_amplitude), zero=True)
    if not (isinstance(heading, (int, float)) and math.isfinite(heading)):
        raise bad_input(where, "heading", heading, "a finite angle (rad)")
    if turn_speed >= cruise_speed:
        raise bad_input(where, "turn_speed", turn_speed, f"less than cruise_speed = {cruise_speed} m/s")
    pattern = np.asarray(turns, dtype=object).reshape(-1)
    if pattern.size == 0 or any(isinstance(s, bool) or s not in (1, -1) for s in pattern):
        raise bad_input(where, "turns", turns, "a non-empty sequence of +1 (right) and -1 (left)")
    t = _time_grid(duration, freq, where)
    Vc, Vt = float(cruise_speed), float(turn_speed)
    ramp_stop = 15 / 8 * Vc / accel  # s, 0 <-> cruise
    ramp_turn = 15 / 8 * (Vc - Vt) / accel  # s, cruise <-> turn speed
    ramp_distance = 0.5 * Vc * ramp_stop + 0.5 * (Vc + Vt) * ramp_turn  # m, driven on a block's two ramps
    if block_length < ramp_distance:
        raise bad_input(where, "block_length", block_length, f"at least {ramp_distance:.4g} m (the distance driven "
                        f"accelerating to cruise_speed and slowing to turn_speed at accel = {accel} m/s^2)")
    rate = Vt / turn_radius  # rad/s on the arc
    turn_hold = math.pi / 2 / rate - steer_time  # heading change of a pulse = rate * (ramp + hold)
    if turn_hold < 0:
        raise bad_input(where, "steer_time", steer_time, f"at most {math.pi / 2 / rate:.4g} s (the time of a "
                        "90-degree turn at turn_speed / turn_radius)")
    cruise = (block_length - ramp_distance) / Vc  # s at cruise speed on each block
    turn_time = 2 * steer_time + turn_hold
    moving = 2 * (ramp_stop + cruise + ramp_turn) + turn_time  # s from start to stop
    go = np.arange(stop_time, duration, stop_time + moving)  # s, end of each stop
    turn_start = go + ramp_stop + cruise + ramp_turn  # s, turn speed reached
    signs = np.resize(pattern.astype(np.float64), go.size)
    k_h = 2 * math.pi / altitude_wavelength

    def profile(tt):
        """Horizontal speed (m/s), distance driven (m), yaw (rad) and yaw rate (rad/s) at times `tt`: a stop-to-
        stop speed pulse per cycle with a dip to turn speed that spans the turn's yaw-rate pulse."""
        v_trip, s_trip = _pulse_train(tt, go, np.full(go.size, Vc), ramp_stop, moving - 2 * ramp_stop)
        v_dip, s_dip = _pulse_train(tt, turn_start - ramp_turn, np.full(go.size, Vt - Vc), ramp_turn, turn_time)
        yaw_rate, turned = _pulse_train(tt, turn_start, rate * signs, steer_time, turn_hold)
        return v_trip + v_dip, s_trip + s_dip, heading + turned, yaw_rate

    def grade(s):
        """dh/ds of the road at distance s (m)."""
        return altitude_amplitude * k_h * np.cos(k_h * s)

    def velocity(tt):
        speed, s, yaw, _ = profile(tt)
        return np.stack((speed * np.cos(yaw), speed * np.sin(yaw), -speed * grade(s)), -1)

    p = _gauss_cumulative(velocity, t)
    _, s, yaw, _ = profile(t)
    pitch = np.arctan(grade(s))
    return _trajectory(t, p, np.stack((np.zeros_like(t), pitch, yaw), -1), name)
