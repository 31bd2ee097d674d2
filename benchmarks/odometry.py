"""`pipe odometry` against the ground truth and KISS-ICP, in one run on the same CPU.

    python benchmarks/odometry.py [--real DATASET ...] [--checkpoint CKPT | --train-steps 400 | --no-synthetic]
                                  [--threads 0] [--compare CHECKOUT] [--no-variants] [--repeats 2]

1. Real scans (default ``../shared/data/kitti-odometry-seq00-frames000011-000060``, KITTI 00 scans
   11-60): `pipe odometry` without a checkpoint (the previous motion starts the refinement) as it
   runs by default (a local map of 5 scans, KITTI's elevation correction, the plane weight 0.5),
   with one refinement thread, and (``--variants``, the default) with the training loss's
   unweighted objective (``--plane-weight 0``), without the correction, and scan to scan
   (``--local-map 1``) with and without it, next to KISS-ICP's own ``OdometryPipeline`` with its
   default configuration and its KITTI dataloader (which applies the same correction, and has no
   point timestamps to deskew with) on the same folder; ``--compare CHECKOUT``: that checkout's
   default `pipe odometry` too (e.g. the code before a change). The methods alternate, ``--repeats``
   rounds, as the CPU is shared and its load changes; Hz and CPU times are given per round.
2. The held-out synthetic drive (``pipe make-sample --frames 300 --held-out-frames 100 --seed 11``,
   sequence 01; its simulated sensor has no elevation error, so ``--no-kitti-correction``):
   `pipe odometry --checkpoint` with ``--refine 0`` (the network alone) and the default refinement,
   next to no checkpoint, scan to scan and against the local map, with and without the plane
   weight. The checkpoint is ``--checkpoint``, else one trained here (``pipe train --mode sup
   --max-steps N --recipe quick`` on sequence 00, as benchmarks/learn.py).

Per method: mean per-pair translation (m) and rotation (deg) error of ``inv(T_gt) @ T`` in the
Velodyne frame, end-point drift (distance of the last position from the ground truth's, in % of the
path) and what it is made of: the drift of the true motions with the estimated rotations put in
(heading) and with the estimated translations put in (position); the KITTI devkit's metric on
segments of 10-40 m from every scan (`deeplo.evaluate.kitti_metric`; the devkit's 100-800 m do not
fit these drives), which depends less on one end point; the yaw gain, the least-squares slope of
the estimated yaw of each pair on the true one (with an offset; 1: no bias, below 1: turns
underestimated; none on a drive that hardly turns); Hz: frames / seconds of the registration
loop (scan read included for `pipe odometry`, excluded for KISS-ICP, whose own timer measures
``register_frame`` only); and CPU milliseconds a scan, of all threads, which a busy CPU distorts
less than wall time (`pipe odometry`: the whole command, reading and writing included; KISS-ICP:
its loop, reading included). A second table gives `pipe odometry`'s milliseconds a scan per stage
(read and maps run on a thread of their own, beside the rest), the mean refinement iterations and
KISS-ICP's Hz of the same round. ``--threads 0`` leaves both at their defaults (`pipe odometry`:
a refinement thread per core; KISS-ICP: all cores); N gives both N.
"""

from __future__ import annotations

import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import click
import numpy as np
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from deeplo.evaluate.kitti_metric import segment_errors
from deeplo.evaluate.trajectory_io import read_kitti_poses
from deeplo.geometry.se3 import invert, relative
from deeplo.io.formats import kitti
from pipelines.cli import main

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti-odometry-seq00-frames000011-000060"
DEFAULT_RUNS = {
    "deeplo, no checkpoint (default: local map, KITTI correction, plane weight)": (),
    "deeplo, no checkpoint, 1 refinement thread (--threads 1)": ("--threads", 1),
}
VARIANT_RUNS = {
    "deeplo, no checkpoint, --plane-weight 0 (the loss's unweighted mean)": ("--plane-weight", 0),
    "deeplo, no checkpoint, --no-kitti-correction": ("--no-kitti-correction",),
    "deeplo, no checkpoint, scan to scan (--local-map 1)": ("--local-map", 1),
    "deeplo, no checkpoint, scan to scan, --no-kitti-correction": ("--local-map", 1, "--no-kitti-correction"),
}
REPO = Path(__file__).resolve().parents[1]


def pipe(*args) -> str:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exit_code:
        raise RuntimeError(f"pipe {' '.join(map(str, args))}:\n{result.output[-3000:]}")
    return result.output


class Scores(NamedTuple):
    translation: float  # m, mean per pair
    rotation: float  # deg, mean per pair
    drift: float  # % of the path, end point
    heading: float  # % of the path, end point with only the estimated rotations
    position: float  # % of the path, end point with only the estimated translations
    segment_translation: float  # %, devkit metric on 10-40 m segments
    segment_rotation: float  # deg / 100 m, the same
    yaw_gain: float  # slope of estimated on true yaw per pair


SEGMENTS = (10.0, 20.0, 30.0, 40.0)  # m


def scores(poses: np.ndarray, truth: np.ndarray) -> Scores:
    """Per-pair errors, end-point drift and its parts, the devkit metric on short segments, the yaw gain."""
    estimated, true = relative(poses[:-1], poses[1:]), relative(truth[:-1], truth[1:])
    difference = invert(true) @ estimated
    translation = np.linalg.norm(difference[:, :3, 3], axis=1).mean()
    rotation = np.degrees(Rotation.from_matrix(difference[:, :3, :3]).magnitude()).mean()
    path = np.linalg.norm(true[:, :3, 3], axis=1).sum()
    headings, positions = true.copy(), true.copy()
    headings[:, :3, :3], positions[:, :3, 3] = estimated[:, :3, :3], estimated[:, :3, 3]
    drifts = [
        100 * np.linalg.norm(end_point(motions) - end_point(true)) / path
        for motions in (estimated, headings, positions)
    ]
    segments = segment_errors(truth, poses, lengths=SEGMENTS, step_size=1)
    return Scores(
        float(translation),
        float(rotation),
        *map(float, drifts),
        segments.t_rel,
        segments.r_rel,
        yaw_gain(estimated, true),
    )


def yaw_gain(estimated: np.ndarray, true: np.ndarray, min_spread_deg: float = 0.02) -> float:
    """Least-squares slope (with an offset) of the estimated yaw of (n, 4, 4) motions on the true yaw;
    NaN where the true yaws hardly vary (their standard deviation below ``min_spread_deg``)."""
    yaws = [Rotation.from_matrix(motions[:, :3, :3]).as_rotvec()[:, 2] for motions in (estimated, true)]
    if np.degrees(yaws[1].std()) < min_spread_deg:
        return float("nan")
    return float(np.polyfit(yaws[1], yaws[0], 1)[0])


def end_point(motions: np.ndarray) -> np.ndarray:
    """The last position of a chain of relative motions (n, 4, 4) started at the identity."""
    pose = np.eye(4)
    for motion in motions:
        pose = pose @ motion
    return pose[:3, 3]


class Run(NamedTuple):
    poses: np.ndarray  # Velodyne frame
    hz: float
    cpu: float  # milliseconds a scan, all threads
    stages: str = ""  # `pipe odometry`'s line of milliseconds a scan per stage


def deeplo_run(root: Path, sequence: str, out: Path, threads: int, *options, code: Path = REPO) -> Run:
    """`pipe odometry` of the checkout ``code`` in a process of its own: poses, Hz (from its summary line), the CPU
    time of the whole command a scan and its stage line."""
    options = (*options, "--threads", threads) if threads and "--threads" not in options else options
    command = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "odometry",
        "--root",
        root,
        "--sequences",
        sequence,
        "--out",
        out,
        *options,
    ]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = subprocess.run(
        [str(c) for c in command],
        capture_output=True,
        text=True,
        cwd=code,
        env={**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": str(threads or 1)},
    )
    if result.returncode:
        raise RuntimeError(
            f"pipe odometry {' '.join(map(str, options))} ({code}):\n{result.stdout[-3000:]}{result.stderr[-3000:]}"
        )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    hz = float(re.search(r"frames in [\d.]+ s, ([\d.]+) Hz", result.stdout).group(1))
    stages = re.search(r"per scan: (.*)$", result.stdout, re.MULTILINE)
    poses, _ = read_kitti_poses(out / f"{sequence}.txt")
    return Run(
        kitti.cam_to_velo(poses, kitti.open_sequence(root, sequence).velo_to_cam),
        hz,
        1e3 * cpu / len(poses),
        stages.group(1) if stages else "",
    )


def kiss_run(root: Path, sequence: str, work: Path, threads: int) -> Run:
    """KISS-ICP's own pipeline (default config, its KITTI dataloader): poses, Hz (its timer), CPU time of its loop a
    scan."""
    from kiss_icp.datasets import dataset_factory
    from kiss_icp.pipeline import OdometryPipeline

    config = work / "kiss.yaml"
    config.write_text(
        f"out_dir: {work / 'kiss'}\n" + (f"registration:\n  max_num_threads: {threads}\n" if threads else "")
    )
    pipeline = OdometryPipeline(dataset_factory("kitti", root, sequence=sequence), config=config)
    started = time.process_time()  # all its threads
    # its loop as run() runs it; run()'s TUM writer fails on its KITTI timestamps under numpy 2
    pipeline._run_pipeline()
    cpu = time.process_time() - started
    return Run(pipeline.poses, len(pipeline.poses) / (pipeline.times.sum() * 1e-9), 1e3 * cpu / len(pipeline.poses))


def make_sample(work: Path) -> Path:
    """The KITTI folder of the generated drives: 00 (seed 11) to train on, 01 (seed 12) held out."""
    pipe(
        "make-sample",
        "--out",
        work / "sample",
        "--frames",
        300,
        "--held-out-frames",
        100,
        "--robotcar-length",
        0,
        "--held-out-robotcar-length",
        0,
        "--seed",
        11,
    )
    return work / "sample" / "kitti"


def train(root: Path, work: Path, steps: int) -> Path:
    """A checkpoint trained supervised on sequence 00 of ``root`` for ``steps`` steps."""
    url = str(work / "kitti.zarr")
    pipe("ingest-kitti", "--root", root, "--sequences", "00", "--out", url, "--dask-workers", 1)
    pipe(
        "train",
        "--data",
        f"{url}:00",
        "--mode",
        "sup",
        "--max-steps",
        steps,
        "--batch-size",
        8,
        "--device",
        "cpu",
        "--seed",
        1,
        "--recipe",
        "quick",
        "--loader-workers",
        0,
        "--out",
        work / "run",
    )
    return work / "run" / "last.pt"


@click.command()
@click.option(
    "--real",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    multiple=True,
    default=[REAL],
    show_default=True,
    help="KITTI folder(s) of real scans (sequence 00), each its own table.",
)
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    help="Checkpoint trained on the generated drive of seed 11 (sequence 00); default: train one here.",
)
@click.option(
    "--sample",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    help="KITTI folder of that generated sample (make-sample --frames 300 --held-out-frames 100 --seed 11).",
)
@click.option("--train-steps", default=400, show_default=True, help="Steps of the checkpoint trained here.")
@click.option("--threads", default=0, show_default=True, help="Threads of both methods (0: their defaults).")
@click.option(
    "--synthetic/--no-synthetic",
    default=True,
    show_default=True,
    help="Also the held-out generated drive (trains a checkpoint unless --checkpoint).",
)
@click.option(
    "--variants/--no-variants",
    default=True,
    show_default=True,
    help="Also the real scans without the plane weight, the correction, the local map.",
)
@click.option(
    "--compare",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    help="Another checkout (e.g. the code before a change): its default pipe odometry in the same rounds.",
)
@click.option("--repeats", default=2, show_default=True, help="Rounds of the real-scan methods, alternating.")
def benchmark(
    real: tuple[Path, ...],
    checkpoint: Path | None,
    sample: Path | None,
    train_steps: int,
    threads: int,
    synthetic: bool,
    variants: bool,
    compare: Path | None,
    repeats: int,
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        kiss_name = "KISS-ICP (its pipeline, default config)"
        for folder in real:
            truth = kitti.open_sequence(folder, "00").poses_velo
            rows: dict[str, tuple[Scores, list[Run]]] = {}
            for _ in range(repeats):  # alternate the methods: the CPU is shared, its load changes
                runs = {
                    name: deeplo_run(folder, "00", work / "real", threads, *options)
                    for name, options in {**DEFAULT_RUNS, **(VARIANT_RUNS if variants else {})}.items()
                }
                if compare is not None:
                    runs[f"deeplo of {compare} (its default)"] = deeplo_run(
                        folder, "00", work / "real", threads, code=compare.resolve()
                    )
                runs[kiss_name] = kiss_run(folder, "00", work, threads)
                for name, run in runs.items():
                    rows.setdefault(name, (scores(run.poses, truth), []))[1].append(run)
            report(f"{len(truth)} real KITTI 00 scans ({folder.name})", rows)
            stage_report(rows, kiss_name)
        if not synthetic:
            return

        sample = sample or make_sample(work)
        checkpoint = checkpoint or train(sample, work, train_steps)
        held_out = kitti.open_sequence(sample, "01").poses_velo
        rows = {}
        for name, options in {
            "no checkpoint, scan to scan (--local-map 1)": ("--local-map", 1, "--no-kitti-correction"),
            "no checkpoint, --plane-weight 0": ("--plane-weight", 0, "--no-kitti-correction"),
            "no checkpoint (local map)": ("--no-kitti-correction",),
            f"{checkpoint.name}, --refine 0 (network only)": ("--checkpoint", checkpoint, "--refine", 0),
            f"{checkpoint.name}, refined (default: local map)": ("--checkpoint", checkpoint),
        }.items():
            run = deeplo_run(sample, "01", work / "synthetic", threads, *options)
            rows[name] = (scores(run.poses, held_out), [run])
        report(f"{len(held_out)} scans of the held-out generated drive (seed 12, sequence 01)", rows)
        stage_report(rows)


def report(title: str, rows: dict[str, tuple[Scores, list[Run]]]) -> None:
    click.echo(f"\n{title}; CPU cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    click.echo(
        "| method | t err (m) | r err (deg) | end-point drift (% of path) | of the rotations alone | "
        "of the translations alone | 10-40 m segments: t (%) | r (deg/100 m) | yaw gain | Hz (each run) | "
        "CPU ms a scan (each run) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    for name, (s, runs) in rows.items():
        click.echo(
            f"| {name} | {s.translation:.4f} | {s.rotation:.4f} | {s.drift:.2f} | {s.heading:.2f} | "
            f"{s.position:.2f} | {s.segment_translation:.2f} | {s.segment_rotation:.2f} | {s.yaw_gain:.3f} | "
            f"{' / '.join(f'{run.hz:.1f}' for run in runs)} | {' / '.join(f'{run.cpu:.0f}' for run in runs)} |"
        )


STAGES = ("read", "maps", "network", "refinement", "local map")


def stage_report(rows: dict[str, tuple[Scores, list[Run]]], kiss_name: str | None = None) -> None:
    """`pipe odometry`'s milliseconds a scan per stage and mean iterations, each round, next to KISS-ICP's Hz."""
    kiss = [run.hz for run in rows[kiss_name][1]] if kiss_name in rows else []
    click.echo(
        "\nper scan, each round (ms; read and maps on a thread of their own)\n| method | Hz | "
        + " | ".join(STAGES)
        + " | iterations | KISS-ICP Hz |\n|---|"
        + "---:|" * (len(STAGES) + 3)
    )
    for name, (_, runs) in rows.items():
        if name == kiss_name:
            continue
        for round_, run in enumerate(runs):
            found = dict(re.findall(r"([a-z][a-z ]*?) ([\d.]+) ms", run.stages))
            iterations = re.search(r"([\d.]+) refinement iterations", run.stages)
            cells = [found.get(stage, "-") for stage in STAGES] + [iterations.group(1) if iterations else "-"]
            hz = f"{kiss[round_]:.1f}" if round_ < len(kiss) else "-"
            click.echo(f"| {name} | {run.hz:.1f} | " + " | ".join(cells) + f" | {hz} |")


if __name__ == "__main__":
    benchmark()
