"""How precisely the maps pin down a pair's motion: the refinement started at the true motion, at 0.5 and 0.25 deg.

    python benchmarks/map_resolution.py [--seed 201] [--pairs 100] [--sensor ideal] [--out map-resolution]

``pipe make-sample --seed S --sensor SENSOR`` writes a generated drive; each of its first ``--pairs`` pairs is
projected at the network's 0.5 deg pixels and at 0.25 deg (the same fields of view), given NICP normals, and refined
(`deeplo.odometry.refine`, plane weight 0 and 0.5) from the true motion. Where the maps held the motion exactly, the
refinement would stay there: how far it moves is the precision the maps give the point-to-plane objective. Prints the
mean per-pair translation (mm) and rotation (mdeg) error and their mean per axis (x forward, y left, z up; roll, pitch,
yaw).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click
import numba
import numpy as np

from deeplo.evaluate.ate_rpe import rotation_angle
from deeplo.geometry.se3 import euler_from_pose, relative
from deeplo.io.formats import kitti
from deeplo.maps.projection import ProjectionParams
from deeplo.maps.scan import scan_maps
from deeplo.odometry.refine import RefineParams, refine
from learn import pipe  # benchmarks/learn.py, next to this file

RESOLUTIONS = (0.5, 0.25)  # deg a pixel
PLANE_WEIGHTS = (0.0, 0.5)


def refined_errors(
    sequence: kitti.KittiSequence,
    frames: list[tuple[np.ndarray, np.ndarray]],
    projection: ProjectionParams,
    weight: float,
) -> np.ndarray:
    """``T_true^-1 T_refined`` (pairs, 4, 4) of the consecutive pairs of ``frames`` (vertex and normal maps), the
    refinement started at the true motion."""
    params = RefineParams(plane_weight=weight, initial_distance=RefineParams().max_distance)  # no coarse gates
    errors = []
    for i in range(len(frames) - 1):
        truth = relative(sequence.poses_velo[i], sequence.poses_velo[i + 1])
        pose, _ = refine(*frames[i], frames[i + 1][0], truth, projection, params)
        errors.append(np.linalg.inv(truth) @ pose)
    return np.array(errors)


@click.command()
@click.option("--seed", default=201, show_default=True, help="The drive's seed (201: development).")
@click.option("--pairs", default=100, show_default=True)
@click.option("--sensor", type=click.Choice(["ideal", "kitti"]), default="ideal", show_default=True)
@click.option("--threads", default=1, show_default=True, help="Numba threads.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("map-resolution"))
def benchmark(seed: int, pairs: int, sensor: str, threads: int, out: Path) -> None:
    numba.set_num_threads(threads)
    root = out / f"seed_{seed}_{sensor}_{pairs}"
    if not (root / "kitti" / "poses" / "00.txt").exists():
        pipe("make-sample", "--out", root, "--frames", pairs + 1, "--held-out-frames", 0, "--robotcar-length", 0,
             "--held-out-robotcar-length", 0, "--seed", seed, "--sensor", sensor)  # fmt: skip
    sequence = kitti.open_sequence(root / "kitti", "00")
    click.echo(f"generated drive of seed {seed} ({sensor} sensor), {pairs} pairs, refined from the true motion:")
    click.echo(f"{'pixel':>6s} {'plane w':>7s} {'t (mm)':>7s} {'mean x / y / z (mm)':>22s} {'r (mdeg)':>8s} "
               f"{'mean roll / pitch / yaw (mdeg)':>31s}")  # fmt: skip
    for resolution in RESOLUTIONS:
        projection = replace(ProjectionParams(), res_h=resolution, res_v=resolution)
        scans = sequence.scan_paths[: pairs + 1]
        frames = [scan_maps(kitti.read_scan(path).points[:, :3], projection) for path in scans]
        for weight in PLANE_WEIGHTS:
            errors = refined_errors(sequence, frames, projection, weight)
            t, angles = errors[:, :3, 3] * 1e3, euler_from_pose(errors, degrees=True) * 1e3
            r = np.degrees(rotation_angle(errors)) * 1e3
            click.echo(
                f"{resolution:6.2f} {weight:7.1f} {np.linalg.norm(t, axis=1).mean():7.2f} "
                f"{' / '.join(f'{m:+.2f}' for m in t.mean(0)):>22s} {r.mean():8.2f} "
                f"{' / '.join(f'{m:+.2f}' for m in angles.mean(0)):>31s}"
            )


if __name__ == "__main__":
    benchmark()
