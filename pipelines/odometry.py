"""`pipe odometry`: trajectories straight from raw scans (no store), a thin loop over `deeplo.Odometry`.

The top level imports only light modules (`pipe --help` stays fast); torch, numba and scipy
come with `deeplo.odometry.odometry` and the trajectory writers when the command runs.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from deeplo.runtime import atomic
from pipelines import options
from pipelines.threads import threads_option

if TYPE_CHECKING:
    import numpy as np

    from deeplo.io.formats.scans import ScanSequence
    from deeplo.odometry.odometry import Odometry


def run(sequence: ScanSequence, odometry: Odometry) -> tuple[np.ndarray, float, float]:
    """Register every scan of ``sequence``, reading and preparing scan k+1 on a thread while scan k is registered;
    return the sensor-frame poses, the seconds it took and the seconds of reading."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    reading = [0.0]

    def prepared(k: int):
        started = time.perf_counter()
        points = sequence.read(k)
        reading[0] += time.perf_counter() - started
        return odometry.prepare(points)

    started = time.perf_counter()
    shape = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} scans [{elapsed}<{remaining}{postfix}]"
    with ThreadPoolExecutor(1) as ahead, tqdm(total=len(sequence), desc=sequence.name, bar_format=shape) as bar:
        upcoming = ahead.submit(prepared, 0)
        for k in range(len(sequence)):
            scan = upcoming.result()
            if k + 1 < len(sequence):
                upcoming = ahead.submit(prepared, k + 1)
            odometry.register(scan, float(sequence.timestamps[k]))
            bar.update()
            bar.set_postfix_str(
                f"{bar.n / (time.perf_counter() - started):.1f} Hz", refresh=False
            )  # all steps, read included
    return odometry.poses, time.perf_counter() - started, reading[0]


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


def open_sequences(
    root: Path, names: list[str] | None, dataloader: str | None, topic: str | None, kitti_correction: bool = False
) -> list[ScanSequence]:
    """The sequences to run, all validated before any scan is registered."""
    from deeplo.io.formats.scans import kitti_sequence

    if dataloader is None:
        if not root.is_dir():
            raise click.ClickException(f"{root}: KITTI root folder not found")
        return [kitti_sequence(root, name, kitti_correction) for name in names]
    from deeplo.io.formats.kiss import open_dataloader

    return [open_dataloader(dataloader, root, name, topic) for name in (names or [None])]


@click.command("odometry", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--root",
    type=click.Path(path_type=Path),
    help="KITTI `dataset` folder (as for ingest-kitti), or what --dataloader reads. Default: catalog kitti.raw_root.",
)
@click.option(
    "--sequences",
    help="Sequences, e.g. 00,02-04. KITTI default: catalog kitti.sequences; "
    "with --dataloader only for multi-sequence datasets.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    callback=options.outside_stores,
    help="Output folder (never inside a store).",
)
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False, path_type=Path),
    callback=options.checkpoint_option,
    help="Trained DeepLO: its prediction starts the refinement; 'default': the checkpoint shipped with the "
    "package (trained on generated drives only). Default: none (the previous motion does).",
)
@click.option(
    "--refine",
    type=click.IntRange(min=0),
    help="Gauss-Newton iterations of test-time refinement per scan, at most (0: the network's output as it "
    "is). Default: 10.",
)
@click.option(
    "--dataloader",
    help="Read --root through KISS-ICP's dataloader NAME (kitti_raw, mulran, nclt, ncd, "
    "nuscenes, ouster, rosbag, mcap, generic, ...; needs the kiss extra).",
)
@click.option("--topic", help="Point-cloud topic of a rosbag / mcap recording (--dataloader).")
@click.option(
    "--local-map",
    type=click.IntRange(min=1),
    help="Scans in the local map each scan is refined against, rendered from its guessed pose (1: the "
    "previous scan alone). Default: 5.",
)
@click.option(
    "--start",
    type=click.Choice(["motion", "alignment"]),
    default="motion",
    show_default=True,
    help="Where each scan's refinement starts: motion: the network's prediction with --checkpoint, else the "
    "previous motion; alignment: the turn and step the maps' far points match best at (no network).",
)
@click.option(
    "--retry/--no-retry",
    default=True,
    show_default=True,
    help="Refine again from the alignment's start where a registration looks failed (poorly constrained, or "
    "its residual 1.5x the recent median) and keep the better: what keeps track through stops, "
    "reversals, corners and scans far apart.",
)
@click.option(
    "--plane-weight",
    type=click.FloatRange(min=0),
    help="Refinement weighs each pair by |n . v|^P, the distance of its plane from the sensor (0: the "
    "training loss's unweighted mean). Default: 0.5.",
)
@click.option(
    "--kitti-correction/--no-kitti-correction",
    default=None,
    help="Raise KITTI scans by 0.205 deg of elevation (their HDL-64E intrinsics; KISS-ICP's KITTI dataloader "
    "does it too). Default: on without --checkpoint, off with one (stores and trained networks use the "
    "scans as they are, and a network sees the maps it was trained on).",
)
@options.mirror_average_option
@options.device_option("the network")
@threads_option
@click.pass_context
def command(
    ctx: click.Context,
    root: Path | None,
    sequences: str | None,
    out: Path,
    checkpoint: Path | None,
    refine: int | None,
    local_map: int | None,
    dataloader: str | None,
    topic: str | None,
    start: str,
    retry: bool,
    plane_weight: float | None,
    kitti_correction: bool | None,
    mirror_average: bool | None,
    device: str,
) -> None:
    """Register the scans of each sequence one by one and write OUT/<seq>.txt, .tum, .frames.txt and .flags.csv.

    KITTI input is written in camera-0 coordinates (calib.txt's Tr), as the devkit and evo
    expect; --dataloader input in the dataloader's output frame (the sensor's for most).
    One line per scan in scan order, the first pose the identity; .frames.txt holds the scan
    index of each line, .tum the scans' timestamps (when the input has them), .flags.csv a line
    per scan: frame, start (velocity, network, alignment; first, or predicted for a broken scan),
    retried, weak (poorly constrained), residual_high (0 or 1 each), residual_m (mean |r| of the
    pairs), inliers (share of the scan's points paired) and constraint (smallest over largest
    eigenvalue of the refinement's Hessian). Maps have the checkpoint's projection and normal
    parameters, else the catalog's kitti ones.
    """
    from deeplo.io.catalog import layout
    from deeplo.io.formats import kitti
    from deeplo.io.formats.scans import ScanReadError
    from deeplo.odometry.odometry import DEFAULT_LOCAL_MAP, DEFAULT_REFINE, Odometry
    from deeplo.odometry.refine import RefineParams

    section = options.catalog(ctx)["kitti"]
    refine = DEFAULT_REFINE if refine is None else refine
    local_map = DEFAULT_LOCAL_MAP if local_map is None else local_map
    plane_weight = RefineParams.plane_weight if plane_weight is None else plane_weight
    if checkpoint is None and refine == 0 and start == "motion":
        raise click.UsageError(
            "--refine 0 needs a --checkpoint or --start alignment (without either, refinement is the estimator)"
        )
    if dataloader is not None and (root is None or kitti_correction):
        raise click.UsageError(
            "--dataloader needs --root, and applies its own scan corrections (no --kitti-correction)"
        )
    kitti_correction = (checkpoint is None) if kitti_correction is None else kitti_correction
    if dataloader is None:
        root = root or Path(section["raw_root"])
        names = section["sequences"] if sequences is None else options.parse_sequences(sequences)
    else:
        names = None if sequences is None else options.parse_names(sequences, "--sequences")
    try:
        opened = open_sequences(root, names, dataloader, topic, kitti_correction)
        odometry_options = {
            "checkpoint": checkpoint,
            "refine": refine,
            "local_map": local_map,
            "device": device,
            "mirror_average": mirror_average,
            "plane_weight": plane_weight,
            "start": start,
            "retry": retry,
        }
        if checkpoint is None:
            maps = layout(section)
            odometry_options.update(projection=maps.projection, normals=maps.normals)
        total_frames, total_seconds, iterations, flagged = 0, 0.0, [], {name: 0 for name in FLAG_NAMES.values()}
        for sequence in opened:
            odometry = Odometry(**odometry_options)
            poses, seconds, reading = run(sequence, odometry)
            paths = write_outputs(out, sequence, odometry)
            total_frames, total_seconds = total_frames + len(poses), total_seconds + seconds
            iterations += odometry.iterations
            for flag, indices in odometry.flags.items():
                flagged[FLAG_NAMES[flag]] += len(indices)
            click.echo(
                f"odometry: {sequence.name}: {len(poses)} scans in {seconds:.1f} s ({len(poses) / seconds:.1f} Hz) "
                f"-> {paths['txt']} (+ {', '.join(p.name for k, p in paths.items() if k != 'txt')})"
            )
            click.echo(f"odometry: {sequence.name}: {stage_line(odometry, reading, len(poses))}")
            click.echo(f"odometry: {sequence.name}: {anomaly_line(odometry, sequence.frames)}")
            click.echo(f"odometry: {sequence.name}: {flag_line(odometry, sequence.frames, paths['flags.csv'])}")
    except (kitti.KittiFormatError, ScanReadError, ValueError, RuntimeError, FileNotFoundError) as error:
        raise click.ClickException(str(error)) from None
    mean = sum(iterations) / max(len(iterations), 1)
    how = method(
        checkpoint is not None, refine, local_map, plane_weight, kitti_correction and dataloader is None, start, retry
    )
    click.echo(
        f"odometry: {total_frames} frames in {total_seconds:.1f} s, {total_frames / total_seconds:.1f} Hz, "
        f"{mean:.2f} refinement iterations a scan on average, "
        f"{', '.join(f'{count} {name}' for name, count in flagged.items())} "
        f"({how})"
    )


def method(
    network: bool,
    refine: int,
    local_map: int,
    plane_weight: float,
    corrected: bool,
    start: str = "motion",
    retry: bool = True,
) -> str:
    """What the summary line says was run, e.g. ``network + 10 refinement iterations at most per scan (local map of 5,
    plane weight 0.5) + re-tries from the alignment``."""
    steps = (
        (["network"] if network and start == "motion" else ["alignment"] if start == "alignment" else [])
        + (
            [
                f"{refine} refinement iterations at most per scan (local map of {local_map}, plane weight "
                f"{plane_weight:g})"
            ]
            if refine
            else []
        )
        + (["re-tries from the alignment"] if retry and refine and start == "motion" else [])
    )
    return " + ".join(steps) + ("; KITTI elevation correction" if corrected else "")
