"""Checks of the values a raw file holds, shared by the format readers: each gives what is wrong in words, or None."""

from __future__ import annotations

import numpy as np

ROTATION_TOLERANCE = (
    1e-3  # largest |R^T R - I| entry and |det R - 1| of a rotation read from a file (6 digits print ~1e-6)
)


def rotation_problem(rotation: np.ndarray) -> str | None:
    """Why a 3x3 matrix is no rotation (orthonormal, determinant +1, within `ROTATION_TOLERANCE`), or None."""
    if not np.isfinite(rotation).all():
        return "rotation is not finite"
    determinant = float(np.linalg.det(rotation))
    if abs(determinant) < ROTATION_TOLERANCE:
        return f"rotation is singular (determinant {determinant:.3g})"
    deviation = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if deviation > ROTATION_TOLERANCE:
        return (
            f"rotation is not orthonormal (R^T R differs from I by {deviation:.3g}, more than {ROTATION_TOLERANCE:g}; "
            f"determinant {determinant:.3g})"
        )
    if abs(determinant - 1) > ROTATION_TOLERANCE:
        return f"rotation has determinant {determinant:.3g}, not +1 (a reflection)"
    return None


def first_not_increasing(values: np.ndarray) -> int | None:
    """The index of the first value that is not after the one before it, or None when they strictly increase."""
    bad = np.flatnonzero(~(np.diff(values) > 0))
    return int(bad[0]) + 1 if len(bad) else None
