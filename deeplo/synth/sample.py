"""The sample data set: synthetic streets in the native KITTI and RobotCar formats, a training and a held-out one
each."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from deeplo.runtime.processes import side_by_side

TRAIN_SEQUENCE, HELD_OUT_SEQUENCE = "00", "01"
ROBOTCAR_TRAVERSAL = "2014-05-14-13-50-20"  # named as the paper's first test traversal (Alternate)
HELD_OUT_TRAVERSAL = "2014-06-25-16-22-15"  # another seed, never trained on: named as the paper's Short test traversal
SENSOR_NAMES = ("ideal", "kitti")  # deeplo.synth.kitti.SENSORS, named here so the CLI starts without importing it


def make_sample(
    out: Path,
    frames: int,
    held_out_frames: int,
    robotcar_length: float,
    held_out_robotcar_length: float,
    seed: int,
    sensor: str = "ideal",
    notice: Callable[[str], object] = print,
) -> None:
    """Write synthetic streets in KITTI format, ``out/kitti/{sequences,poses}`` (`TRAIN_SEQUENCE` with ``frames`` scans,
    `HELD_OUT_SEQUENCE` with ``held_out_frames``, another seed; fewer than 2: none), and in RobotCar format,
    ``out/robotcar/<datetime>/`` (`ROBOTCAR_TRAVERSAL` and the held-out `HELD_OUT_TRAVERSAL`, metres of driving each;
    0: none). The KITTI-format sequences are written side by side; ``notice`` gets a line per dataset."""
    from deeplo.synth.robotcar import write_robotcar_traversal

    root = out / "kitti"
    asked = ((TRAIN_SEQUENCE, frames, seed), (HELD_OUT_SEQUENCE, held_out_frames, seed + 1))
    plan = [sequence for sequence in asked if sequence[1] >= 2]
    started = time.perf_counter()
    with side_by_side(len(plan)) as pool:
        for done in [
            pool.submit(_write_kitti, root, *sequence, position, sensor) for position, sequence in enumerate(plan)
        ]:
            done.result()
    written = " and ".join(f"{sequence} ({count} scans)" for sequence, count, _ in plan)
    skipped = "".join(f"; no {sequence} ({count} scans asked)" for sequence, count, _ in asked if count < 2)
    notice(
        f"make-sample: KITTI-format {'sequence' if len(plan) == 1 else 'sequences'} {written or 'none'} in {root} "
        f"({time.perf_counter() - started:.1f} s){skipped}"
    )
    for name, length, traversal_seed in (
        (ROBOTCAR_TRAVERSAL, robotcar_length, seed),
        (HELD_OUT_TRAVERSAL, held_out_robotcar_length, seed + 1),
    ):
        if length <= 0:
            continue
        started = time.perf_counter()
        traversal = write_robotcar_traversal(
            out / "robotcar", name, seed=traversal_seed, length_m=length, progress=_progress(f"robotcar {name}")
        )
        notice(
            f"make-sample: RobotCar-format traversal ({length:g} m, {len(traversal.scan_times)} lms_front "
            f"scans, stereo VO) in {traversal.path} ({time.perf_counter() - started:.1f} s)"
        )


def _progress(description: str, total: int | None = None, position: int | None = None):
    """A wrapper that shows a progress bar over an iterable of frames (on line ``position`` of several)."""
    from tqdm import tqdm

    return lambda frames: tqdm(frames, total=total, unit="scans", desc=description, position=position)


def _write_kitti(root: Path, sequence: str, count: int, seed: int, position: int, sensor: str) -> None:
    """One KITTI-format sequence, in a process of its own (a spawned one; a function it can import)."""
    from deeplo.synth.kitti import SENSORS, write_kitti_sequence

    write_kitti_sequence(
        root,
        sequence,
        n_frames=count,
        seed=seed,
        progress=_progress(f"kitti {sequence}", count, position),
        sensor=SENSORS[sensor],
    )
