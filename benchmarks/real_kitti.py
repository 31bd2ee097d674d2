"""DeepLO's network alone on real KITTI scans it never saw: zero-shot, and after label-free adaptation on others.

    python benchmarks/real_kitti.py --checkpoint sup=learn/sup_11.pt --checkpoint uns=learn/uns_11.pt \
        [--adapt-steps 300]

The real scans of KITTI 00 in ``../shared/data`` are split once, before anything was measured on them:

- frames 11-40 (``ADAPT``): label-free adaptation and development, the only real frames anything was chosen on;
- frames 41-60 (``SCORED["41-60"]``, a straight stretch) and 0-5 (``SCORED["0-5"]``, the start, whose ground truth
  disagrees with the scans by about 0.15 m a pair, see its PROVENANCE.md): scored only.

Per checkpoint (trained on generated drives only): the mean per-pair error of the network's own prediction
(``predict_motions``, no refinement) on each scored set, then the same after ``--adapt-steps`` steps of ``pipe train
--mode uns --init-from`` on the adaptation frames (no ground truth; the last checkpoint is kept, nothing is chosen).
Next to its controls on the same pairs: the same network untrained (`learn.untrained_like`: as its run initialised
it, with the same alignment) and the alignment alone (no network); and to the identity and constant velocity (the
scored frames' mean ground-truth motion, in hindsight). Ratios: to the better of identity and constant velocity, and
to the alignment alone; the forward and yaw gains (`learn.motion_gains`) with the forward scale (mean predicted over
mean true forward motion: on a straight stretch the gains' slopes rest on little spread).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import click
import numpy as np
import torch

from deeplo.io.formats.kitti_subset import link_frames
from deeplo.network.checkpoint import load_model
from deeplo.odometry.infer import predict_motions
from deeplo.training.data import FramePairs
from learn import controls, errors, motion_gains, pipe, untrained_like  # benchmarks/learn.py, next to this file

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
SOURCES = (SHARED / "kitti-odometry-seq00-frames000011-000060", SHARED / "kitti-odometry-seq00-frames000000-000005")
ADAPT = range(11, 41)
SCORED = {"41-60": range(41, 61), "0-5": range(0, 6)}


def real_store(work: Path, name: str, frames: range, sources: tuple[Path, ...] = SOURCES) -> str:
    """Frames ``frames`` of the real KITTI 00 scans ingested into ``work/name.zarr`` (group 00)."""
    root = link_frames(sources, "00", frames, work / name)
    url = str(work / f"{name}.zarr")
    pipe("ingest-kitti", "--root", root, "--sequences", "00", "--out", url, "--dask-workers", 1)
    return url


def adapt(checkpoint: Path, url: str, run: Path, steps: int, recipe: str) -> Path:
    """``checkpoint`` after ``steps`` unsupervised steps on ``url:00`` (no ground truth); the last checkpoint."""
    pipe(
        "train",
        "--data",
        f"{url}:00",
        "--mode",
        "uns",
        "--init-from",
        checkpoint,
        "--out",
        run,
        "--max-steps",
        steps,
        "--batch-size",
        8,
        "--device",
        "cpu",
        "--seed",
        1,
        "--recipe",
        recipe,
        "--loader-workers",
        0,
    )
    return run / "last.pt"


def scores(url: str, model: torch.nn.Module) -> tuple[float, ...]:
    """t err, r err, forward gain, yaw gain, forward scale of ``model`` alone on ``url:00``."""
    predicted = predict_motions(model, url, "00").motions
    truth = FramePairs([(url, "00")]).poses.astype(np.float64)
    forward_scale = predicted[:, 0, 3].mean() / truth[:, 0, 3].mean()
    return (*errors(url, "00", dict(enumerate(predicted))), *motion_gains(predicted, truth), forward_scale)


@click.command()
@click.option(
    "--checkpoint",
    "checkpoints",
    multiple=True,
    required=True,
    metavar="NAME=FILE",
    help="A model trained on generated data only (repeatable).",
)
@click.option("--adapt-steps", default=300, show_default=True, help="Unsupervised steps on frames 11-40 (0: none).")
@click.option("--recipe", default="quick", show_default=True)
@click.option("--threads", default=2, show_default=True)
@click.option("--keep", type=click.Path(file_okay=False, path_type=Path), help="Copy the adapted checkpoints here.")
def benchmark(checkpoints: tuple[str, ...], adapt_steps: int, recipe: str, threads: int, keep: Path | None) -> None:
    torch.set_num_threads(threads)
    models = {name: Path(path) for name, path in (item.split("=", 1) for item in checkpoints)}
    rows = {scored: [] for scored in SCORED}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        urls = {scored: real_store(work, f"scored_{scored}", frames) for scored, frames in SCORED.items()}
        adapted = {}
        if adapt_steps:
            adapt_url = real_store(work, "adapt", ADAPT)
            adapted = {
                f"{name} + {adapt_steps} uns steps on 11-40": adapt(
                    path, adapt_url, work / f"adapt_{name}", adapt_steps, recipe
                )
                for name, path in models.items()
            }
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                for name in models:
                    shutil.copyfile(work / f"adapt_{name}" / "last.pt", keep / f"{name}_adapted.pt")
        networks = {
            **{f"{n} untrained": untrained_like(p) for n, p in models.items()},
            **{
                name: load_model(path)
                for name, path in {**{f"{n} zero-shot": p for n, p in models.items()}, **adapted}.items()
            },
        }
        for scored, url in urls.items():
            reference = controls(url, "00")
            best = [min(reference[name][i] for name in ("identity", "constant velocity")) for i in (0, 1)]
            aligned = reference["alignment alone"]
            rows[scored] = [
                (name, t, r, t / best[0], r / best[1], t / aligned[0], r / aligned[1], np.nan, np.nan, np.nan)
                for name, (t, r) in reference.items()
            ]
            for name, network in networks.items():
                t, r, forward, yaw, scale = scores(url, network)
                rows[scored].append(
                    (name, t, r, t / best[0], r / best[1], t / aligned[0], r / aligned[1], forward, yaw, scale)
                )
    for scored, table in rows.items():
        click.echo(
            f"\nreal KITTI 00 frames {scored}, no refinement, mean per-pair error; /base: ratio to the better of "
            "identity and constant velocity; /align: to the alignment alone; gain: slope of predicted on true forward "
            "motion / yaw; fwd scale: mean ratio"
        )
        click.echo(
            f"{'method':40s} {'t (m)':>7s} {'r (deg)':>8s} {'t/base':>7s} {'r/base':>7s} {'t/align':>7s} "
            f"{'r/align':>7s} "
            f"{'fwd gain':>9s} {'yaw gain':>9s} {'fwd scale':>10s}"
        )
        for name, t, r, *ratios, forward, yaw, scale in table:
            cells = " ".join(f"{x:7.2f}" for x in ratios)
            click.echo(f"{name:40s} {t:7.4f} {r:8.4f} {cells} {forward:9.2f} {yaw:9.2f} {scale:10.2f}")


if __name__ == "__main__":
    benchmark()
