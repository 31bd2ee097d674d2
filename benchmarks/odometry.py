"""`pipe odometry` against the ground truth and KISS-ICP, in one run on the same CPU.

    python benchmarks/odometry.py [--real DATASET] [--checkpoint CKPT | --train-steps 400] [--threads 0]

1. Real scans (default ``../shared/data/kitti-odometry-seq00-frames000011-000060``, KITTI 00 scans
   11-60): `pipe odometry` without a checkpoint (the previous motion starts the refinement), with and
   without ``--kitti-correction``, next to KISS-ICP's own ``OdometryPipeline`` with its default
   configuration and its KITTI dataloader (which applies the same correction) on the same folder.
2. The held-out synthetic drive (``pipe make-sample --frames 300 --held-out-frames 100 --seed 11``,
   sequence 01): `pipe odometry --checkpoint` with ``--refine 0`` (the network alone) and the default
   refinement, next to no checkpoint. The checkpoint is ``--checkpoint``, else one trained here
   (``pipe train --mode sup --max-steps N --recipe quick`` on sequence 00, as benchmarks/learn.py).

Per method: mean per-pair translation (m) and rotation (deg) error of ``inv(T_gt) @ T`` in the
Velodyne frame, end-point drift (distance of the last position from the ground truth's, in % of the
path), and Hz: frames / seconds of the registration loop (scan read included for `pipe odometry`,
excluded for KISS-ICP, whose own timer measures ``register_frame`` only). ``--threads 0`` leaves
both at their defaults (`pipe odometry`: one torch thread; KISS-ICP: all cores); N gives both N.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import click
import numpy as np
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from deeplo.evaluate.trajectory_io import read_kitti_poses
from deeplo.formats import kitti
from deeplo.geometry import invert, relative
from pipelines.cli import main

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti-odometry-seq00-frames000011-000060"


def pipe(*args) -> str:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exit_code:
        raise RuntimeError(f"pipe {' '.join(map(str, args))}:\n{result.output[-3000:]}")
    return result.output


def scores(poses: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """Mean per-pair translation (m) and rotation (deg) error, and end-point drift (% of the path)."""
    estimated, true = relative(poses[:-1], poses[1:]), relative(truth[:-1], truth[1:])
    difference = invert(true) @ estimated
    translation = np.linalg.norm(difference[:, :3, 3], axis=1).mean()
    rotation = np.degrees(Rotation.from_matrix(difference[:, :3, :3]).magnitude()).mean()
    end = invert(poses[0]) @ poses[-1]
    end_true = invert(truth[0]) @ truth[-1]
    drift = np.linalg.norm(end[:3, 3] - end_true[:3, 3]) / np.linalg.norm(true[:, :3, 3], axis=1).sum()
    return float(translation), float(rotation), float(100 * drift)


def deeplo_run(root: Path, sequence: str, out: Path, threads: int, *options) -> tuple[np.ndarray, float]:
    """`pipe odometry`'s Velodyne-frame poses and its Hz (from its summary line)."""
    options = (*options, "--threads", threads) if threads else options
    output = pipe("odometry", "--root", root, "--sequences", sequence, "--out", out, *options)
    hz = float(re.search(r"frames in [\d.]+ s, ([\d.]+) Hz", output).group(1))
    poses, _ = read_kitti_poses(out / f"{sequence}.txt")
    return kitti.cam_to_velo(poses, kitti.open_sequence(root, sequence).velo_to_cam), hz


def kiss_run(root: Path, sequence: str, work: Path, threads: int) -> tuple[np.ndarray, float]:
    """KISS-ICP's own pipeline (default config, its KITTI dataloader): Velodyne-frame poses and Hz (its timer)."""
    from kiss_icp.datasets import dataset_factory
    from kiss_icp.pipeline import OdometryPipeline

    config = work / "kiss.yaml"
    config.write_text(f"out_dir: {work / 'kiss'}\n" + (f"registration:\n  max_num_threads: {threads}\n" if threads else ""))
    pipeline = OdometryPipeline(dataset_factory("kitti", root, sequence=sequence), config=config)
    pipeline._run_pipeline()  # its loop as run() runs it; run()'s TUM writer fails on its KITTI timestamps under numpy 2
    return pipeline.poses, len(pipeline.poses) / (pipeline.times.sum() * 1e-9)


def make_sample(work: Path) -> Path:
    """The KITTI folder of the generated drives: 00 (seed 11) to train on, 01 (seed 12) held out."""
    pipe("make-sample", "--out", work / "sample", "--frames", 300, "--held-out-frames", 100, "--robotcar-length", 0,
         "--held-out-robotcar-length", 0, "--seed", 11)
    return work / "sample" / "kitti"


def train(root: Path, work: Path, steps: int) -> Path:
    """A checkpoint trained supervised on sequence 00 of ``root`` for ``steps`` steps."""
    url = str(work / "kitti.zarr")
    pipe("ingest-kitti", "--root", root, "--sequences", "00", "--out", url, "--workers", 1)
    pipe("train", "--data", f"{url}:00", "--mode", "sup", "--max-steps", steps, "--batch-size", 8, "--device", "cpu",
         "--seed", 1, "--recipe", "quick", "--workers", 0, "--out", work / "run")
    return work / "run" / "last.pt"


@click.command()
@click.option("--real", type=click.Path(file_okay=False, exists=True, path_type=Path), default=REAL, show_default=True)
@click.option("--checkpoint", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="Checkpoint trained on the generated drive of seed 11 (sequence 00); default: train one here.")
@click.option("--sample", type=click.Path(file_okay=False, exists=True, path_type=Path),
              help="KITTI folder of that generated sample (make-sample --frames 300 --held-out-frames 100 --seed 11).")
@click.option("--train-steps", default=400, show_default=True, help="Steps of the checkpoint trained here.")
@click.option("--threads", default=0, show_default=True, help="Threads of both methods (0: their defaults).")
def benchmark(real: Path, checkpoint: Path | None, sample: Path | None, train_steps: int, threads: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        truth = kitti.open_sequence(real, "00").poses_velo
        rows = {}
        for repeat in range(2):  # alternate the methods: the CPU is shared, its load changes
            runs = {"deeplo, no checkpoint": deeplo_run(real, "00", work / "plain", threads),
                    "deeplo, no checkpoint, --kitti-correction": deeplo_run(real, "00", work / "corrected", threads,
                                                                           "--kitti-correction"),
                    "KISS-ICP (its pipeline, default config)": kiss_run(real, "00", work, threads)}
            for name, (poses, hz) in runs.items():
                rows.setdefault(name, (scores(poses, truth), []))[1].append(hz)
        report(f"{len(truth)} real KITTI 00 scans ({real.name})", rows)

        sample = sample or make_sample(work)
        checkpoint = checkpoint or train(sample, work, train_steps)
        held_out = kitti.open_sequence(sample, "01").poses_velo
        rows = {}
        for name, options in {"no checkpoint (refinement from the previous motion)": (),
                              f"{checkpoint.name}, --refine 0 (network only)": ("--checkpoint", checkpoint, "--refine", 0),
                              f"{checkpoint.name}, refined (default)": ("--checkpoint", checkpoint)}.items():
            poses, hz = deeplo_run(sample, "01", work / "synthetic", threads, *options)
            rows[name] = (scores(poses, held_out), [hz])
        report(f"{len(held_out)} scans of the held-out generated drive (seed 12, sequence 01)", rows)


def report(title: str, rows: dict[str, tuple[tuple[float, float, float], list[float]]]) -> None:
    click.echo(f"\n{title}; CPU cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    click.echo(f"| method | t err (m) | r err (deg) | end-point drift (% of path) | Hz (each run) |\n|---|---:|---:|---:|---:|")
    for name, ((t, r, drift), hz) in rows.items():
        click.echo(f"| {name} | {t:.4f} | {r:.4f} | {drift:.2f} | {' / '.join(f'{h:.1f}' for h in hz)} |")


if __name__ == "__main__":
    benchmark()
