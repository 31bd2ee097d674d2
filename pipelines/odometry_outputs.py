"""The outputs of `pipe odometry` for each sequence: its files (`write_outputs`) and its report lines (the stage
times, the broken input, the unsure registrations)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from deeplo.runtime import atomic

if TYPE_CHECKING:
    import numpy as np

    from deeplo.io.formats.scans import ScanSequence
    from deeplo.odometry.odometry import Odometry


def stage_line(odometry: Odometry, reading: float, scans: int) -> str:
    """Milliseconds a scan of each stage (read and maps run on a thread of their own) and the mean iteration count."""
    stages = {"read": reading, **odometry.seconds}
    times = ", ".join(f"{name} {1e3 * seconds / max(scans, 1):.1f} ms" for name, seconds in stages.items())
    return f"per scan: {times}; {odometry.mean_iterations:.2f} refinement iterations on average"


def counted(groups: dict[str, list[int]], frames: np.ndarray, shown: int = 10) -> str:
    """Each group's count and frame numbers (the first ``shown``), e.g. ``1 repeated (frame 3); 0 still``."""

    def kind(name: str, indices: list[int]) -> str:
        listed = ", ".join(str(frames[k]) for k in indices[:shown]) + (", ..." if len(indices) > shown else "")
        return f"{len(indices)} {name}" + (f" (frame{'s' * (len(indices) > 1)} {listed})" if indices else "")

    return "; ".join(kind(name, indices) for name, indices in groups.items())


def anomaly_line(odometry: Odometry, frames: np.ndarray) -> str:
    """The broken scans by kind, with counts and frame numbers."""
    found = counted(odometry.anomalies, frames)
    return f"input: {found}" + ("; those frames have the predicted pose" if any(odometry.anomalies.values()) else "")


FLAG_NAMES = {"retried": "re-tried", "weak": "poorly constrained", "residual_high": "high residual"}


def flag_line(odometry: Odometry, frames: np.ndarray, path: Path) -> str:
    """The registrations flagged unsure by kind (`deeplo.odometry.odometry.Check`), with counts and frame numbers."""
    flags = {FLAG_NAMES[flag]: indices for flag, indices in odometry.flags.items()}
    return f"unsure: {counted(flags, frames)} -> {path.name}"


FLAG_COLUMNS = "frame,start,retried,weak,residual_high,residual_m,inliers,constraint"


def write_flags(path: Path, odometry: Odometry, frames: np.ndarray) -> None:
    """``<name>.flags.csv``: a line per scan (`FLAG_COLUMNS`; `deeplo.odometry.odometry.Check`); a scan with no check
    has the start ``first`` (the first scan), ``predicted`` (a broken scan: the input line) or ``unrefined``
    (--refine 0), and no figures."""
    anomalous = {index for indices in odometry.anomalies.values() for index in indices}
    lines = [FLAG_COLUMNS]
    for index, frame in enumerate(frames):
        check = None if index in anomalous else odometry.checks.get(index)
        if check is None:
            start = "first" if index == 0 else "predicted" if index in anomalous else "unrefined"
            lines.append(f"{frame},{start},,,,,,")
        else:
            lines.append(
                f"{frame},{check.start},{check.retried:d},{check.weak:d},{check.residual_high:d},"
                f"{check.residual:.5f},{check.inliers:.4f},{check.constraint:.4f}"
            )
    atomic.write_text(path, "\n".join(lines) + "\n")


def write_outputs(out: Path, sequence: ScanSequence, odometry: Odometry) -> dict[str, Path]:
    """``<name>.txt`` (KITTI, 12 numbers a line), ``<name>.frames.txt``, ``<name>.flags.csv`` (`write_flags`) and, with
    timestamps, ``<name>.tum``, each written whole or not at all (the ``.txt`` after its ``.frames.txt``)."""
    import numpy as np

    from deeplo.evaluate.trajectory_io import write_kitti_poses, write_tum_poses

    paths = {kind: out / f"{sequence.name}.{kind}" for kind in ("txt", "frames.txt", "flags.csv", "tum")}
    written, times = sequence.to_output(odometry.poses), sequence.timestamps
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_kitti_poses(paths["txt"], written, sequence.frames)
        if np.isfinite(times).all() and (np.diff(times) > 0).all():
            write_tum_poses(paths["tum"], written, times)
        else:
            del paths["tum"]
        write_flags(paths["flags.csv"], odometry, sequence.frames)
    except OSError as error:  # a full or read-only disk: nothing half-written is left
        raise ValueError(f"{paths['txt']}: cannot be written ({error.strerror or error})") from None
    return paths
