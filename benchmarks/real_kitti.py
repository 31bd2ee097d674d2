"""A synthetic-trained DeepLO on 50 real KITTI scans, before and after unsupervised fine-tuning on them.

    python benchmarks/real_kitti.py --checkpoint learn/sup_11.pt [--steps 200] [--recipe quick]

Ingests ``../shared/data/kitti-odometry-seq00-frames000011-000060`` (KITTI 00, scans 11-60), prints
the mean per-pair error of the checkpoint there next to the identity and constant velocity
(the frames' mean ground-truth motion), then fine-tunes it with the unsupervised loss on the same
frames (``pipe train --mode uns --init-from``: no ground truth) and prints the error again. The
fine-tuned model is scored on the frames it adapted to without labels: test-time adaptation, not
a held-out result.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import click
import torch

from learn import baselines, model_errors, pipe  # benchmarks/learn.py, next to this file

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti-odometry-seq00-frames000011-000060"


@click.command()
@click.option("--checkpoint", type=click.Path(dir_okay=False, exists=True, path_type=Path), required=True)
@click.option("--steps", default=200, show_default=True, help="Unsupervised fine-tuning steps.")
@click.option("--recipe", default="quick", show_default=True)
@click.option("--data", type=click.Path(file_okay=False, exists=True, path_type=Path), default=REAL, show_default=True)
@click.option("--threads", default=2, show_default=True)
def benchmark(checkpoint: Path, steps: int, recipe: str, data: Path, threads: int) -> None:
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        url = str(Path(tmp) / "real.zarr")
        pipe("ingest-kitti", "--root", data, "--sequences", "00", "--out", url, "--workers", 1)
        rows = {**baselines(url, "00"), f"{checkpoint.name} (synthetic-trained)": model_errors(url, checkpoint, "00")}
        run = Path(tmp) / "finetune"
        pipe("train", "--data", f"{url}:00", "--mode", "uns", "--init-from", checkpoint, "--out", run, "--max-steps", steps,
             "--batch-size", 8, "--device", "cpu", "--seed", 1, "--recipe", recipe, "--workers", 0)
        rows[f"+ {steps} unsupervised steps on these frames"] = model_errors(url, run / "last.pt", "00")
    click.echo("\n50 real KITTI 00 scans (11-60, 49 pairs), mean per-pair error:")
    click.echo(f"{'method':52s} {'t err (m)':>10s} {'r err (deg)':>12s}")
    for method, (t, r) in rows.items():
        click.echo(f"{method:52s} {t:10.3f} {r:12.3f}")


if __name__ == "__main__":
    benchmark()
