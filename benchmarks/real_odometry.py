"""`Odometry` on real KITTI scans from constant velocity and from a network: per-pair error and refinement iterations.

    python benchmarks/real_odometry.py --checkpoint default --checkpoint adapted=run/last.pt [--frames 41-60]
    python benchmarks/real_odometry.py --every 1 --every 2 --every 3 --every 4 --every 5 [--no-hard]

Registers the scored real frames (`real_kitti.SCORED`, KITTI 00 41-60 by default) with the library loop of
``pipe odometry`` (default refinement and local map; the KITTI elevation correction off, as for a network), once
starting each pair from the previous motion and once per checkpoint from the network, and prints the mean
per-pair translation and rotation error against the ground truth and the mean number of Gauss-Newton
iterations per refined scan (`Odometry.mean_iterations`); with the ``kiss`` extra also KISS-ICP's pipeline on the
same scans, the registration the networks' per-pair errors compare with.

``--every K`` (repeatable): the frame-skip tables. Real KITTI 00 scans 11-60 (every scan of ``SOURCES[0]``), every K-th,
registered by `Odometry` from each start of `STARTS` (`pipe odometry`'s defaults otherwise: the KITTI elevation
correction without a network, none with one), and by KISS-ICP's pipeline on the same scans (its KITTI dataloader, which
corrects them too); then (unless ``--no-hard``) the generated drives of `deeplo.synth.manoeuvres` (60 scans at 10 Hz,
street seed 5, every K-th; KISS-ICP is left out there: on these ideal scans its registration stays near zero motion
from the first scans on). Per start and K: the mean per-pair translation
error, the end-point drift (% of the path), the scans re-tried and Hz (frames / seconds of the registration loop,
maps and network included, reading excluded; KISS-ICP: its own timer). Everything on one thread.
"""

from __future__ import annotations

import importlib.util
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import click
import numba
import numpy as np
import torch

from deeplo import Odometry
from deeplo.evaluate.ate_rpe import rotation_angle
from deeplo.geometry.se3 import relative
from deeplo.io.formats import kitti
from deeplo.io.formats.kitti_subset import link_frames
from deeplo.network.weights import resolve_checkpoint
from deeplo.synth.manoeuvres import CASES, manoeuvre_scans
from odometry import kiss_run, scores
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
    r = np.degrees(rotation_angle(np.linalg.inv(estimate) @ true)).mean()
    return float(t), float(r)


STARTS = {
    "constant velocity, no re-try": {"retry": False},
    "constant velocity + re-try (default)": {},
    "alignment every scan": {"start": "alignment"},
    "network (default weights), no re-try": {"checkpoint": "default", "retry": False},
    "network (default weights) + re-try": {"checkpoint": "default"},
}
KISS = "KISS-ICP (its pipeline, default config)"
HARD_FRAMES, HARD_SEED = 60, 5


class Skipped(NamedTuple):
    translation: float  # m, mean per pair
    drift: float  # % of the path, end point
    retried: int  # scans
    hz: float


def skipped(poses: np.ndarray, truth: np.ndarray, retried: int, hz: float) -> Skipped:
    found = scores(poses, truth)
    return Skipped(found.translation, found.drift, retried, hz)


def odometry_run(
    scans: list[np.ndarray], times: np.ndarray, options: dict, corrected: list[np.ndarray] | None = None
) -> tuple[np.ndarray, int, float]:
    """`Odometry(**options)` on ``scans`` (``corrected`` instead without a checkpoint, as `pipe odometry`): poses, scans
    re-tried, Hz."""
    options = (
        {**options, "checkpoint": resolve_checkpoint(options["checkpoint"])} if "checkpoint" in options else options
    )
    chosen = scans if "checkpoint" in options or corrected is None else corrected
    odometry = Odometry(**options)
    started = time.perf_counter()
    for scan, stamp in zip(chosen, times, strict=True):
        odometry.register_frame(scan, float(stamp))
    return odometry.poses, len(odometry.flags["retried"]), len(chosen) / (time.perf_counter() - started)


def starts_rows(
    scans: list[np.ndarray], times: np.ndarray, truth: np.ndarray, corrected: list[np.ndarray] | None = None
) -> dict[str, Skipped]:
    """Each start of `STARTS` on ``scans`` (`odometry_run`), scored against ``truth``."""
    return {
        name: skipped(poses, truth, retried, hz)
        for name, (poses, retried, hz) in (
            (name, odometry_run(scans, times, options, corrected)) for name, options in STARTS.items()
        )
    }


def real_rows(every: int, work: Path) -> dict[str, Skipped]:
    """Every start and KISS-ICP on every ``every``-th real scan of ``SOURCES[0]``."""
    sequence = kitti.open_sequence(SOURCES[0], "00")
    frames = sequence.scan_indices[::every]
    folder = link_frames(SOURCES, "00", frames, work / f"every{every}")
    truth = sequence.poses_velo[::every]
    scans = [kitti.read_scan(path).points[:, :3] for path in sequence.scan_paths[::every]]
    corrected = [kitti.correct_elevation(scan) for scan in scans]
    rows = starts_rows(scans, sequence.timestamps[::every], truth, corrected)
    run = kiss_run(folder, "00", work, 1)
    rows[KISS] = skipped(np.asarray(run.poses), truth, 0, run.hz)
    return rows


def hard_rows(case: str, every: int) -> dict[str, Skipped]:
    """Every start on every ``every``-th scan of the generated ``case``."""
    scans, truth = manoeuvre_scans(case, HARD_FRAMES, HARD_SEED, every)
    return starts_rows([scan[:, :3] for scan in scans], np.arange(len(scans)) * 0.1 * every, truth)


def skip_table(title: str, rows: dict[int, dict[str, Skipped]]) -> None:
    """A row per method, a column group per K: t err (cm), drift (%), re-tried, Hz."""
    everys = list(rows)
    click.echo(f"\n{title}: per-pair t err (cm) / end-point drift (%) / scans re-tried / Hz")
    click.echo("| method | " + " | ".join(f"k={k}" for k in everys) + " |\n|---|" + "---:|" * len(everys))
    for name in rows[everys[0]]:
        cells = [rows[k][name] for k in everys]
        click.echo(
            f"| {name} | "
            + " | ".join(f"{100 * c.translation:.2f} / {c.drift:.2f} / {c.retried} / {c.hz:.1f}" for c in cells)
            + " |"
        )


def frame_skip(everys: tuple[int, ...], hard: bool) -> None:
    """The frame-skip tables: the real scans, then each generated hard case."""
    with tempfile.TemporaryDirectory() as tmp:
        real = {k: real_rows(k, Path(tmp)) for k in everys}
    pairs = ", ".join(f"k={k}: {len(range(0, 50, k)) - 1}" for k in everys)
    skip_table(f"Real KITTI 00 scans 11-60, every k-th ({pairs} pairs)", real)
    for case in CASES if hard else ():
        skip_table(
            f"Generated drive '{case}' ({HARD_FRAMES} scans at 10 Hz, seed {HARD_SEED}), every k-th",
            {k: hard_rows(case, k) for k in everys},
        )


@click.command()
@click.option(
    "--checkpoint", "checkpoints", multiple=True, metavar="[NAME=]FILE", help="'default' or NAME=FILE (repeatable)."
)
@click.option("--frames", type=click.Choice(list(SCORED)), default="41-60", show_default=True)
@click.option(
    "--every",
    "everys",
    type=click.IntRange(min=1),
    multiple=True,
    help="Also the frame-skip tables at every K-th scan (repeatable).",
)
@click.option("--hard/--no-hard", default=True, show_default=True, help="With --every: also the generated hard cases.")
def benchmark(checkpoints: tuple[str, ...], frames: str, everys: tuple[int, ...], hard: bool) -> None:
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    starts = {"constant velocity": None}
    starts |= {item.split("=", 1)[0]: resolve_checkpoint(item.split("=", 1)[-1]) for item in checkpoints}
    with tempfile.TemporaryDirectory() as tmp:
        folder = link_frames(SOURCES, "00", SCORED[frames], Path(tmp))
        rows = {name: register(folder, path) for name, path in starts.items()}
        if importlib.util.find_spec("kiss_icp"):  # the `kiss` extra: the reference registration on the same scans
            rows["KISS-ICP (its pipeline)"] = (
                *pair_errors(
                    np.asarray(kiss_run(folder, "00", Path(tmp), 0).poses), kitti.open_sequence(folder, "00").poses_velo
                ),
                float("nan"),
            )
    click.echo(f"Odometry on real KITTI 00 frames {frames}: mean per-pair error, mean refinement iterations per scan")
    click.echo(f"{'start':28s} {'t (m)':>8s} {'r (deg)':>8s} {'iterations':>11s}")
    for name, (t, r, iterations) in rows.items():
        click.echo(f"{name:28s} {t:8.4f} {r:8.4f} {iterations:11.2f}")
    if everys:
        frame_skip(everys, hard)


if __name__ == "__main__":
    benchmark()
