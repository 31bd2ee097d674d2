"""`Odometry` on real KITTI scans from constant velocity and from a network: per-pair error and refinement iterations.

    python benchmarks/real_odometry.py --checkpoint default --checkpoint adapted=run/last.pt [--frames 41-60]

Registers the scored real frames (`real_kitti.SCORED`, KITTI 00 41-60 by default) with the library loop of
``pipe odometry`` (default refinement and local map; the KITTI elevation correction off, as for a network), once
starting each pair from the previous motion and once per checkpoint from the network, and prints the mean
per-pair translation and rotation error against the ground truth and the mean number of Gauss-Newton
iterations per refined scan (`Odometry.mean_iterations`); with the ``kiss`` extra also KISS-ICP's pipeline on the
same scans, the registration the networks' per-pair errors compare with.
"""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path

import click
import numpy as np
import torch

from deeplo import Odometry
from deeplo.formats import kitti
from deeplo.formats.kitti_subset import link_frames
from deeplo.geometry import relative
from deeplo.evaluate.kitti_metric import rotation_error
from deeplo.weights import resolve_checkpoint
from odometry import kiss_run
from real_kitti import SCORED, SOURCES


def register(folder: Path, checkpoint: Path | None) -> tuple[float, float, float]:
    """t err (m), r err (deg) per pair and mean iterations per scan of `Odometry` on the scans in ``folder``."""
    sequence = kitti.open_sequence(folder, "00")
    odometry = Odometry(checkpoint=checkpoint)
    poses = np.array([odometry.register_frame(kitti.read_scan(path).points[:, :3]) for path in sequence.scan_paths])
    return *pair_errors(poses, sequence.poses_velo), odometry.mean_iterations


def pair_errors(poses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Mean per-pair translation (m) and rotation (deg) error of consecutive ``poses`` against ``truth``'s."""
    estimate, true = relative(poses[:-1], poses[1:]), relative(truth[:-1], truth[1:])
    t = np.linalg.norm(estimate[:, :3, 3] - true[:, :3, 3], axis=1).mean()
    r = np.degrees(rotation_error(np.linalg.inv(estimate) @ true)).mean()
    return float(t), float(r)


@click.command()
@click.option("--checkpoint", "checkpoints", multiple=True, metavar="[NAME=]FILE", help="'default' or NAME=FILE (repeatable).")
@click.option("--frames", type=click.Choice(list(SCORED)), default="41-60", show_default=True)
def benchmark(checkpoints: tuple[str, ...], frames: str) -> None:
    torch.set_num_threads(1)
    starts = {"constant velocity": None}
    starts |= {item.split("=", 1)[0]: resolve_checkpoint(item.split("=", 1)[-1]) for item in checkpoints}
    with tempfile.TemporaryDirectory() as tmp:
        folder = link_frames(SOURCES, "00", SCORED[frames], Path(tmp))
        rows = {name: register(folder, path) for name, path in starts.items()}
        if importlib.util.find_spec("kiss_icp"):  # the `kiss` extra: the reference registration on the same scans
            rows["KISS-ICP (its pipeline)"] = (*pair_errors(np.asarray(kiss_run(folder, "00", Path(tmp), 0).poses),
                                                            kitti.open_sequence(folder, "00").poses_velo), float("nan"))
    click.echo(f"Odometry on real KITTI 00 frames {frames}: mean per-pair error, mean refinement iterations per scan")
    click.echo(f"{'start':28s} {'t (m)':>8s} {'r (deg)':>8s} {'iterations':>11s}")
    for name, (t, r, iterations) in rows.items():
        click.echo(f"{name:28s} {t:8.4f} {r:8.4f} {iterations:11.2f}")


if __name__ == "__main__":
    benchmark()
