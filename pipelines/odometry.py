"""`pipe odometry`: trajectories straight from raw scans (no store), a thin loop over `deeplo.Odometry`.

The top level imports only light modules (`pipe --help` stays fast); torch, numba and scipy
come with `deeplo.odometry.odometry` and the trajectory writers when the command runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from pipelines import options
from pipelines.odometry_outputs import FLAG_NAMES, anomaly_line, flag_line, stage_line, write_outputs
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
    help="Trained DeepLO whose prediction starts the refinement ('default': the shipped one). Default: none.",
)
@click.option(
    "--refine",
    type=click.IntRange(min=0),
    help="Gauss-Newton iterations of test-time refinement per scan, at most (0: the network's output as it "
    "is). Default: 10.",
)
@click.option(
    "--dataloader",
    help="Read --root through KISS-ICP's dataloader NAME (kitti_raw, mulran, ouster, rosbag, ...; the kiss extra).",
)
@click.option("--topic", help="Point-cloud topic of a rosbag / mcap recording (--dataloader).")
@click.option(
    "--local-map",
    type=click.IntRange(min=1),
    help="Scans in the local map each scan is refined against (1: the previous scan alone). Default: 5.",
)
@click.option(
    "--start",
    type=click.Choice(["motion", "alignment"]),
    default="motion",
    show_default=True,
    help="Refinement start: motion: --checkpoint's prediction, else the last motion; alignment: its turn and step.",
)
@click.option(
    "--retry/--no-retry",
    default=True,
    show_default=True,
    help="Where a registration looks failed, refine from the alignment too and keep the better.",
)
@click.option(
    "--plane-weight",
    type=click.FloatRange(min=0),
    help="Refinement weighs each pair by |n . v|^P (0: the training loss's unweighted mean). Default: 0.5.",
)
@click.option(
    "--kitti-correction/--no-kitti-correction",
    default=None,
    help="Raise KITTI scans by 0.205 deg of elevation (as KISS-ICP). Default: on without --checkpoint.",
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

    section = options.catalog(ctx)["kitti"]
    settings = odometry_settings(checkpoint, refine, local_map, plane_weight, start, retry, mirror_average, device)
    refine, local_map, plane_weight = settings["refine"], settings["local_map"], settings["plane_weight"]
    check_usage(checkpoint is not None, refine, start, dataloader, root, kitti_correction)
    kitti_correction = (checkpoint is None) if kitti_correction is None else kitti_correction
    root, names = sequence_names(section, root, sequences, dataloader)
    try:
        opened = open_sequences(root, names, dataloader, topic, kitti_correction)
        if checkpoint is None:
            maps = layout(section)
            settings.update(projection=maps.projection, normals=maps.normals)
        totals = Totals()
        for sequence in opened:
            totals.add(*register_sequence(out, sequence, settings))
    except (kitti.KittiFormatError, ScanReadError, ValueError, RuntimeError, FileNotFoundError) as error:
        raise click.ClickException(str(error)) from None
    how = method(
        checkpoint is not None, refine, local_map, plane_weight, kitti_correction and dataloader is None, start, retry
    )
    click.echo(totals.line(how))


def odometry_settings(
    checkpoint: Path | None,
    refine: int | None,
    local_map: int | None,
    plane_weight: float | None,
    start: str,
    retry: bool,
    mirror_average: bool | None,
    device: str,
) -> dict[str, Any]:
    """`Odometry`'s arguments from the options, the library's defaults where one is not given."""
    from deeplo.odometry.odometry import DEFAULT_LOCAL_MAP, DEFAULT_REFINE
    from deeplo.odometry.refine import RefineParams

    return {
        "checkpoint": checkpoint,
        "refine": DEFAULT_REFINE if refine is None else refine,
        "local_map": DEFAULT_LOCAL_MAP if local_map is None else local_map,
        "device": device,
        "mirror_average": mirror_average,
        "plane_weight": RefineParams.plane_weight if plane_weight is None else plane_weight,
        "start": start,
        "retry": retry,
    }


def check_usage(
    network: bool, refine: int, start: str, dataloader: str | None, root: Path | None, kitti_correction: bool | None
) -> None:
    """Refuse options that do not go together: no estimator with --refine 0, and --dataloader without --root or with
    --kitti-correction."""
    if not network and refine == 0 and start == "motion":
        raise click.UsageError(
            "--refine 0 needs a --checkpoint or --start alignment (without either, refinement is the estimator)"
        )
    if dataloader is not None and (root is None or kitti_correction):
        raise click.UsageError(
            "--dataloader needs --root, and applies its own scan corrections (no --kitti-correction)"
        )


def sequence_names(
    section: dict, root: Path | None, sequences: str | None, dataloader: str | None
) -> tuple[Path, list[str] | None]:
    """The root and the sequences to read: for KITTI the catalog's (``section``) where not given; for --dataloader
    the names given, or None (its only sequence)."""
    if dataloader is not None:
        return root, None if sequences is None else options.parse_names(sequences, "--sequences")
    names = section["sequences"] if sequences is None else options.parse_sequences(sequences)
    return root or Path(section["raw_root"]), names


def register_sequence(out: Path, sequence: ScanSequence, settings: dict[str, Any]) -> tuple[Odometry, float]:
    """Register ``sequence`` with a new ``Odometry(**settings)``, write its outputs (`write_outputs`) and say what was
    written, the stage times, the broken input and the unsure registrations; return the odometry and its seconds."""
    from deeplo.odometry.odometry import Odometry

    odometry = Odometry(**settings)
    poses, seconds, reading = run(sequence, odometry)
    paths = write_outputs(out, sequence, odometry)
    others = ", ".join(p.name for k, p in paths.items() if k != "txt")
    name = sequence.name
    click.echo(
        f"odometry: {name}: {len(poses)} scans in {seconds:.1f} s ({len(poses) / seconds:.1f} Hz) "
        f"-> {paths['txt']} (+ {others})"
    )
    click.echo(f"odometry: {name}: {stage_line(odometry, reading, len(poses))}")
    click.echo(f"odometry: {name}: {anomaly_line(odometry, sequence.frames)}")
    click.echo(f"odometry: {name}: {flag_line(odometry, sequence.frames, paths['flags.csv'])}")
    return odometry, seconds


@dataclass
class Totals:
    """What the summary line counts over the sequences: frames, seconds, refinement iterations and flags by name."""

    frames: int = 0
    seconds: float = 0.0
    iterations: list[int] = field(default_factory=list)
    flagged: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FLAG_NAMES.values(), 0))

    def add(self, odometry: Odometry, seconds: float) -> None:
        """Count a registered sequence in."""
        self.frames, self.seconds = self.frames + len(odometry.poses), self.seconds + seconds
        self.iterations += odometry.iterations
        for flag, indices in odometry.flags.items():
            self.flagged[FLAG_NAMES[flag]] += len(indices)

    def line(self, how: str) -> str:
        """The summary line, ending with ``how`` the scans were registered (`method`)."""
        mean = sum(self.iterations) / max(len(self.iterations), 1)
        flagged = ", ".join(f"{count} {name}" for name, count in self.flagged.items())
        return (
            f"odometry: {self.frames} frames in {self.seconds:.1f} s, {self.frames / self.seconds:.1f} Hz, "
            f"{mean:.2f} refinement iterations a scan on average, {flagged} ({how})"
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
