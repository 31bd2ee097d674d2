"""Short drives through the manoeuvres that defeat a constant-velocity guess, for odometry's hard cases.

Each drive (`CASES`) runs on a street of `deeplo.synth.scene` at ``rate_hz``, level, the sensor at
`SENSOR_HEIGHT`; its speed and yaw rate change without ramps where a real car would take a second:

- ``corner``: 8 m/s into a 90 deg corner of 10 m radius, the yaw rate stepping from 0 to 0.8 rad/s and back;
- ``stop``: 10 m/s, braking at 5 m/s^2 to a standstill of 1 s, then 3 m/s^2 up to 8 m/s;
- ``speed jumps``: the speed doubling and halving, 5 and 10 m/s, every second;
- ``reverse``: 6 m/s, braking at 4 m/s^2 and backing at 3 m/s^2 to 4.5 m/s.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid

from deeplo.geometry.se3 import pose_from_euler
from deeplo.synth.kitti import RATE_HZ, simulate_hdl64
from deeplo.synth.scene import build_street
from deeplo.synth.trajectory import SENSOR_HEIGHT

CASES = ("corner", "stop", "speed jumps", "reverse")
SUBSTEPS = 100  # integration steps a frame


def _corner(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    turning = (t >= 1.5) & (t < 1.5 + np.pi / 2 / 0.8)
    return np.full_like(t, 8.0), np.where(turning, 0.8, 0.0)


def _stop(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    speed = np.where(t < 1.0, 10.0, np.maximum(10.0 - 5.0 * (t - 1.0), 0.0))
    return np.where(t < 4.0, speed, np.minimum(3.0 * (t - 4.0), 8.0)), np.zeros_like(t)


def _speed_jumps(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.where(np.floor(t) % 2 == 0, 5.0, 10.0), np.zeros_like(t)


def _reverse(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.where(t < 1.0, 6.0, np.maximum(6.0 - 4.0 * (t - 1.0), -3.0 * (t - 2.5)).clip(-4.5)), np.zeros_like(t)


PROFILES = {"corner": _corner, "stop": _stop, "speed jumps": _speed_jumps, "reverse": _reverse}


def manoeuvre_path(case: str, n_frames: int, rate_hz: float = RATE_HZ) -> np.ndarray:
    """World poses (N, 4, 4) of the sensor (x forward, y left, z up) through ``case``, one a frame; the first at the
    origin."""
    if case not in PROFILES:
        raise ValueError(f"unknown manoeuvre {case!r}; use one of {', '.join(CASES)}")
    t = np.arange((n_frames - 1) * SUBSTEPS + 1) / (rate_hz * SUBSTEPS)
    speed, yaw_rate = PROFILES[case](t)
    heading = cumulative_trapezoid(yaw_rate, t, initial=0.0)
    x, y = (cumulative_trapezoid(speed * f(heading), t, initial=0.0) for f in (np.cos, np.sin))
    frames = slice(None, None, SUBSTEPS)
    xyz = np.column_stack([x[frames], y[frames], np.full(n_frames, SENSOR_HEIGHT)])
    return pose_from_euler(xyz, np.column_stack([np.zeros((n_frames, 2)), heading[frames]]))


def street_line(poses: np.ndarray, spacing: float = 0.5) -> np.ndarray:
    """(M, 2) the path's points each ``spacing`` further along it than the last, and one 1 m beyond: the street to build
    (a standstill or a reversal would fold it back)."""
    kept = [poses[0, :2, 3]]
    for pose in poses[1:]:
        if (pose[:2, 3] - kept[-1]) @ pose[:2, 0] > spacing:
            kept.append(pose[:2, 3])
    return np.vstack([*kept, kept[-1] + poses[-1, :2, 0]])


def manoeuvre_scans(
    case: str, n_frames: int, seed: int, step: int = 1, rate_hz: float = RATE_HZ
) -> tuple[list[np.ndarray], np.ndarray]:
    """Simulated HDL-64E scans (each (M, 4) float32, `simulate_hdl64`) of every ``step``-th frame of ``case`` on a
    street of ``seed``, and their poses relative to the first (n, 4, 4)."""
    poses = manoeuvre_path(case, n_frames, rate_hz)[::step]
    scene = build_street(street_line(poses), seed)
    rng = np.random.default_rng(seed)
    return [simulate_hdl64(scene, pose, rng) for pose in poses], poses
