"""Smooth synthetic vehicle trajectories: turns, speed changes, a slow start, small pitch and roll."""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid, solve_ivp
from scipy.interpolate import PchipInterpolator

from deeplo.geometry.se3 import pose_from_euler

SENSOR_HEIGHT = 1.73  # m above the ground, as KITTI's Velodyne
MAX_LATERAL_ACCELERATION = 2.5  # m/s^2: the driver slows down for tight turns


def vehicle_path(n_frames: int, seed: int, rate_hz: float = 10.0) -> np.ndarray:
    """World poses (N, 4, 4) of the sensor (x forward, y left, z up), one per frame at ``rate_hz``.

    The vehicle creeps for the first ~0.5-1 s, then drives at 3-12 m/s (smoothly varying,
    slower in tight turns), taking turns of 30-90 deg every 30-100 m; pitch and roll stay
    within ~1.2 deg and the sensor ~1.73 m above the ground. Deterministic for ``seed``.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / rate_hz
    speed = _speed_profile(rng, t[-1])
    heading = _heading(rng, length=float(speed.antiderivative()(t[-1])) + 1.0)
    s = _arc_length(speed, heading.derivative(), t)
    x, y = _integrate_plane(heading, s)
    roll, pitch, dz = _wobble(rng, t)
    rpy = np.column_stack([roll, pitch, heading(s)])
    return pose_from_euler(np.column_stack([x, y, SENSOR_HEIGHT + dz]), rpy)


def _speed_profile(rng: np.random.Generator, duration: float) -> PchipInterpolator:
    """Desired speed over time: near standstill for 0.5-1 s, then PCHIP through 3-12 m/s every 4-7 s."""
    creep = rng.uniform(0.5, 1.0)
    knots = creep + np.concatenate([[-creep, 0.0], np.cumsum(rng.uniform(4.0, 7.0, int(duration / 4) + 2))])
    speed = np.concatenate([rng.uniform(0.0, 0.1, 2), rng.uniform(3.0, 12.0, len(knots) - 2)])
    return PchipInterpolator(knots, speed)


def _heading(rng: np.random.Generator, length: float) -> PchipInterpolator:
    """Heading over arc length: straights of 30-100 m joined by 30-90 deg turns of 12-40 m radius."""
    n = int(length / 30) + 2
    straight = rng.uniform(30.0, 100.0, n)
    straight[0] = rng.uniform(15.0, 40.0)
    turn = np.radians(rng.uniform(30.0, 90.0, n)) * rng.choice([-1.0, 1.0], n)
    arc = rng.uniform(12.0, 40.0, n) * np.abs(turn)  # radius times angle
    starts = np.cumsum(straight) + np.concatenate([[0.0], np.cumsum(arc)[:-1]])
    heading = rng.uniform(-np.pi, np.pi) + np.concatenate([[0.0], np.cumsum(turn)])
    knot_s = np.concatenate([[0.0], np.column_stack([starts, starts + arc]).ravel()])
    knot_h = np.concatenate([[heading[0]], np.column_stack([heading[:-1], heading[1:]]).ravel()])
    return PchipInterpolator(knot_s, knot_h)


def _arc_length(speed: PchipInterpolator, curvature: PchipInterpolator, t: np.ndarray) -> np.ndarray:
    """Distance travelled at times ``t``, at the desired speed capped by the lateral-acceleration limit."""

    def ds_dt(time: float, s: np.ndarray) -> np.ndarray:
        limit = np.sqrt(MAX_LATERAL_ACCELERATION / max(abs(curvature(s[0])), 1e-6))
        return np.array([min(speed(time), limit)])

    if len(t) == 1:
        return np.zeros(1)
    return solve_ivp(ds_dt, (0.0, t[-1]), [0.0], t_eval=t, max_step=0.05, rtol=1e-8, atol=1e-8).y[0]


def _integrate_plane(heading: PchipInterpolator, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x, y at arc lengths ``s`` of the curve with the given heading, starting at the origin."""
    grid = np.linspace(0.0, s[-1] + 1.0, int(s[-1] / 0.05) + 2)
    psi = heading(grid)
    x = cumulative_trapezoid(np.cos(psi), grid, initial=0.0)
    y = cumulative_trapezoid(np.sin(psi), grid, initial=0.0)
    return np.interp(s, grid, x), np.interp(s, grid, y)


def _wobble(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
    """Smooth roll, pitch (rad, |.| <= 1.2 deg) and height offset (m, |.| <= 2.4 cm) at times ``t``."""
    knots = np.arange(0.0, t[-1] + 4.0, 2.0)
    scale = np.array([np.radians(0.5), np.radians(0.5), 0.01])
    values = np.clip(rng.normal(0.0, 1.0, (len(knots), 3)), -2.4, 2.4) * scale
    return PchipInterpolator(knots, values)(t).T
