"""Training-side benchmark: loader pairs/s, training step time, inference Hz and parameter count.

    python benchmarks/train.py                      # generates a small synthetic KITTI store first
    python benchmarks/train.py --store out/kitti.zarr:00 --device cuda

Goals on the 2-core CI machine: >= 500 pairs/s from the loader with 2 workers, and a
forward pass faster than KISS-ICP on the same CPU (~64 Hz).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import click
import torch
from torch.utils.data import DataLoader

from deeplo.data import FramePairs
from deeplo.losses import LossBalance
from deeplo.model import DeepLO, ModelConfig, count_parameters
from deeplo.synth.kitti import write_kitti_sequence
from deeplo.train import EpochSampler, TrainConfig, objective, with_targets
from pipelines.cli import main as pipe
from pipelines.train import parse_data


def generated_store(folder: Path, frames: int) -> str:
    """A synthetic KITTI sequence, ingested with `pipe ingest-kitti` (the catalog's projection)."""
    root, url = folder / "kitti", str(folder / "kitti.zarr")
    write_kitti_sequence(root, "00", n_frames=frames, seed=0)
    pipe(["ingest-kitti", "--root", str(root), "--sequences", "00", "--out", url, "--workers", "2"], standalone_mode=False)
    return url


def loader_rate(data: FramePairs, workers: int, batch_size: int, seconds: float) -> float:
    """Pairs/s over whole epochs of a shuffled DataLoader (at least ``seconds`` of reading)."""
    sampler = EpochSampler(len(data), batch_size, seed=0)
    loader = DataLoader(data, batch_size=batch_size, sampler=sampler, num_workers=workers, persistent_workers=workers > 0)
    next(iter(loader))  # start the workers
    pairs, started, epoch = 0, time.perf_counter(), 0
    while time.perf_counter() - started < seconds:
        epoch += 1
        sampler.set_epoch(epoch)
        pairs += sum(len(batch["index"]) for batch in loader)
    return pairs / (time.perf_counter() - started)


def step_seconds(model: DeepLO, batch: dict, mode: str, device: torch.device, steps: int, projection) -> float:
    """Median seconds of one optimiser step (forward, loss, backward, step) on a loaded batch."""
    balance = LossBalance().to(device)
    optimizer = torch.optim.Adam([*model.parameters(), *balance.parameters()], lr=1e-4)
    config = TrainConfig(train=[], mode=mode, warmup_steps=0)
    batch = {k: v.to(device) for k, v in batch.items()}
    times = []
    for _ in range(steps + 1):
        started = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda"):
            t, q = model(batch["frame_t"], batch["frame_t1"])
        loss, _ = objective(t.float(), q.float(), with_targets(batch, 1, config), config, balance, projection)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - started)
    return statistics.median(times[1:])


def forward_seconds(model: DeepLO, batch: dict, device: torch.device, repeats: int) -> float:
    """Median seconds of one inference forward pass at batch size 1 (eval, channels-last)."""
    model = model.eval().to(memory_format=torch.channels_last)
    frame_t, frame_t1 = batch["frame_t"][:1].to(device), batch["frame_t1"][:1].to(device)
    times = []
    with torch.inference_mode():
        for _ in range(repeats + 3):
            started = time.perf_counter()
            model(frame_t, frame_t1)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - started)
    return statistics.median(times[3:])


@click.command()
@click.option("--store", "spec", metavar="STORE[:group,...]", help="Store groups to read. Default: generate one.")
@click.option("--frames", default=64, show_default=True, help="Frames of the generated sequence.")
@click.option("--batch-size", default=8, show_default=True)
@click.option("--seconds", default=8.0, show_default=True, help="Reading time per loader measurement.")
@click.option("--steps", default=5, show_default=True, help="Timed training steps per mode.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--threads", default=1, show_default=True, help="Torch intra-op threads (on the shared 2-core CI machine a 2nd thread made steps 10-60x slower).")
def benchmark(spec: str | None, frames: int, batch_size: int, seconds: float, steps: int, device: str, threads: int) -> None:
    """Print loader, training-step and inference figures of the default DeepLO configuration."""
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as folder:
        groups = parse_data(spec) if spec else [(generated_store(Path(folder), frames), "00")]
        data = FramePairs(groups)
        height, width = data.projection.height, data.projection.width
        print(f"store: {len(data)} pairs of {height} x {width} maps, {torch.get_num_threads()} torch threads, device {device}")
        for workers in (0, 2):
            print(f"loader, {workers} workers: {loader_rate(data, workers, batch_size, seconds):8.1f} pairs/s")
        batch = next(iter(DataLoader(data, batch_size=batch_size, shuffle=True)))
    dev = torch.device(device)
    torch.manual_seed(0)
    model = DeepLO(ModelConfig(wrap=data.projection.wraps)).to(dev)
    print(f"parameters: {count_parameters(model):,}")
    for mode in ("sup", "uns"):
        seconds_per_step = step_seconds(model, batch, mode, dev, steps, data.projection)
        print(f"training step, {mode}, batch {batch_size}: {seconds_per_step * 1e3:8.1f} ms ({batch_size / seconds_per_step:.1f} pairs/s)")
    forward = forward_seconds(model, batch, dev, repeats=30)
    print(f"inference, batch 1: {forward * 1e3:8.2f} ms per pair ({1 / forward:.0f} Hz)")


if __name__ == "__main__":
    benchmark()
