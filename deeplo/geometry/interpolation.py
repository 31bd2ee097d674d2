"""Pose interpolation at arbitrary times: linear in translation, slerp (shortest path) in rotation.

Never extrapolates and never returns NaN. A query time is invalid, and gets no pose, when it is
outside the pose times (or NaN), inside a gap between consecutive poses longer than
``max_gap_us``, or when it draws on a row whose status is not good. A row "draws" when its
interpolation weight is > 0, so a query exactly at a good row stays valid next to a gap or a bad row.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from deeplo.geometry.se3 import make_pose

GOOD_INS_STATUSES = frozenset({"INS_SOLUTION_GOOD"})
DEFAULT_MAX_GAP_US = 100_000  # 5 periods of RobotCar's 50 Hz INS


@dataclass(frozen=True, eq=False)
class InterpolatedPoses:
    """Poses at the valid ones of N query times, and why the others are invalid.

    ``poses`` is ``(n_valid, 4, 4)`` for ``times[valid]`` in query order; the masks are ``(N,)``.
    A time can be both ``gap`` and ``bad_status``; ``outside`` excludes both.
    """

    poses: np.ndarray
    valid: np.ndarray
    outside: np.ndarray
    gap: np.ndarray
    bad_status: np.ndarray

    @property
    def counts(self) -> dict[str, int]:
        """Number of valid, outside, gap and bad_status times."""
        return {name: int(getattr(self, name).sum()) for name in ("valid", "outside", "gap", "bad_status")}


class PoseInterpolator:
    """Interpolates poses ``(N, 4, 4)`` given at strictly increasing int64 times (microseconds).

    ``status`` (one string per row, default all good) marks rows outside ``good_statuses`` as bad.
    The inputs are copied, never modified.
    """

    def __init__(
        self,
        times: Sequence[int] | np.ndarray,
        poses: np.ndarray,
        status: Sequence[str] | np.ndarray | None = None,
        *,
        good_statuses: Collection[str] = GOOD_INS_STATUSES,
        max_gap_us: float = DEFAULT_MAX_GAP_US,
    ) -> None:
        times = np.array(times, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64)
        if times.ndim != 1 or len(times) < 2 or poses.shape != (len(times), 4, 4):
            raise ValueError(f"need >= 2 times and (N, 4, 4) poses, got {times.shape} and {poses.shape}")
        if np.any(np.diff(times) <= 0):
            raise ValueError("pose times must be strictly increasing")
        if not np.isfinite(poses).all():
            raise ValueError("poses must be finite")
        self.times = times
        self.max_gap_us = max_gap_us
        self._keys = self._offsets(times)
        self._positions = poses[:, :3, 3].copy()
        self._slerp = Slerp(self._keys, Rotation.from_matrix(poses[:, :3, :3]))
        self._good = (
            np.ones(len(times), dtype=bool)
            if status is None
            else np.isin(np.asarray(status, dtype=str), list(good_statuses))
        )

    def _offsets(self, times: Sequence[float] | np.ndarray) -> np.ndarray:
        """Float microseconds since the first pose (exact for integer input)."""
        times = np.atleast_1d(np.asarray(times))
        if times.dtype.kind in "iu":
            return (times.astype(np.int64) - self.times[0]).astype(np.float64)
        return times.astype(np.float64) - self.times[0]

    def __call__(self, times: Sequence[float] | np.ndarray) -> InterpolatedPoses:
        """Interpolate at ``times`` (microseconds); see :class:`InterpolatedPoses`."""
        t = self._offsets(times)
        keys = self._keys
        inside = (t >= 0) & (t <= keys[-1])
        lower = np.clip(np.searchsorted(keys, t, side="right") - 1, 0, len(keys) - 2)
        span = keys[lower + 1] - keys[lower]
        frac = np.where(inside, (t - keys[lower]) / span, 0.0)
        gap = inside & (span > self.max_gap_us) & (frac > 0) & (frac < 1)
        bad = inside & (((frac < 1) & ~self._good[lower]) | ((frac > 0) & ~self._good[lower + 1]))
        valid = inside & ~gap & ~bad
        i, f = lower[valid], frac[valid, None]
        xyz = (1 - f) * self._positions[i] + f * self._positions[i + 1]
        return InterpolatedPoses(make_pose(self._slerp(t[valid]), xyz), valid, ~inside, gap, bad)
