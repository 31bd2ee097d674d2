"""Training-side benchmark: loader pairs/s over workers, training step time, inference Hz and parameter count.

    python benchmarks/train.py                      # ingests real KITTI scans (repeated) into a store first
    python benchmarks/train.py --store out/kitti.zarr:00 --device cuda
    python benchmarks/train.py --compare ../main    # the loader of another checkout too, same store, same run

The loader figures are shuffled epochs of `FramePairs` (batch 8, the store on local disk) for each worker
count, read by the trainer's `Batches` (threads) and by a `DataLoader` of worker processes. Targets: >= 1000 pairs/s
with 2 workers, and a forward pass faster than KISS-ICP on the same CPU (~64 Hz). The load average is printed with each
loader figure. Then the arithmetic of `pipe infer`'s forward pass (GFLOP a batch, and the GFLOP/s this CPU reaches on
it). Last, `pipe infer` frames/s at its defaults (batch 8, mirror averaging, torch's default threads) with a
checkpoint of the default architecture recorded as trained with mirroring, alternating with ``--compare``'s.
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click
import psutil
import torch
from torch.utils.data import DataLoader
from torch.utils.flop_counter import FlopCounterMode

from deeplo.config.model import ModelConfig
from deeplo.config.training import TrainConfig
from deeplo.network.model import DeepLO, count_parameters
from deeplo.synth.kitti import write_kitti_sequence
from deeplo.training import data as loaders
from deeplo.training.data import FramePairs
from deeplo.training.losses import LossBalance
from deeplo.training.schedule import EpochSampler
from deeplo.training.trainer import objective, with_targets
from pipelines.cli import main as pipe
from pipelines.train import parse_data

Batches = getattr(loaders, "Batches", None)  # a checkout measured with --compare may predate it
REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def generated_store(folder: Path, frames: int) -> str:
    """Real KITTI scans repeated to ``frames`` (synthetic ones without ../shared/data), ingested with `pipe
    ingest-kitti`."""
    sys.path.insert(0, str(Path(__file__).parent))
    from ingest import REAL, repeated_sequence  # benchmarks/ingest.py, next to this file

    root, url = folder / "kitti", str(folder / "kitti.zarr")
    if all((SHARED / name).is_dir() for name in REAL):
        repeated_sequence(SHARED, root, frames)
    else:
        write_kitti_sequence(root, "00", n_frames=frames, seed=0)
    pipe(
        ["ingest-kitti", "--root", str(root), "--sequences", "00", "--out", url, "--dask-workers", "2"],
        standalone_mode=False,
    )
    return url


def loader_rates(groups: list[tuple[str, str]], workers: list[int], batch_size: int, seconds: float) -> None:
    """Print pairs/s and CPU ms a pair for each worker count: the trainer's `Batches` (threads, where the checkout
    has them) and a `DataLoader` of worker processes over the same `FramePairs`."""
    data = FramePairs(groups)
    kinds = ("threads", "processes") if Batches is not None else ("processes",)
    for kind in kinds:
        rates = {}
        for count in workers:
            rates[count], cpu_ms = loader_rate(data, kind, count, batch_size, seconds)
            cores = max(count, 1)
            print(
                f"  loader, {count} worker {kind}, batch {batch_size}: {rates[count]:8.1f} pairs/s (load "
                f"{os.getloadavg()[0]:.1f}); "
                f"CPU {cpu_ms:.2f} ms a pair (all processes), {1e3 * cores / cpu_ms:.0f} pairs/s on {cores} idle "
                "core(s)",
                flush=True,
            )
        if len(rates) > 1:
            print(
                f"  measured scaling, {kind}: "
                + ", ".join(f"{count}: {rate / rates[workers[0]]:.2f}x" for count, rate in rates.items())
            )


def loader_rate(data: FramePairs, kind: str, workers: int, batch_size: int, seconds: float) -> tuple[float, float]:
    """Pairs/s over whole shuffled epochs (at least ``seconds`` of reading) and CPU ms a pair, of ``workers``
    threads (`Batches`) or processes (`DataLoader`)."""
    sampler = EpochSampler(len(data), batch_size, seed=0)
    if kind == "threads":
        loader = Batches(data, sampler, batch_size, workers=workers)
    else:
        loader = DataLoader(
            data, batch_size=batch_size, sampler=sampler, num_workers=workers, persistent_workers=workers > 0
        )
    next(iter(loader))  # start the workers, open the arrays
    pairs, started, epoch, used = 0, time.perf_counter(), 0, _cpu_seconds()
    while time.perf_counter() - started < seconds:
        epoch += 1
        sampler.set_epoch(epoch)
        pairs += sum(len(batch["index"]) for batch in loader)
    return pairs / (time.perf_counter() - started), 1e3 * (_cpu_seconds() - used) / pairs


def _cpu_seconds() -> float:
    """CPU seconds of this process and its children (the loader's workers) so far."""
    me = psutil.Process()
    return sum(sum(p.cpu_times()[:2]) for p in (me, *me.children(recursive=True)))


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


def inference_seconds(
    model: torch.nn.Module,
    frame_t: torch.Tensor,
    frame_t1: torch.Tensor,
    device: torch.device,
    repeats: int,
    warmup: int,
) -> float:
    """Median seconds of ``model``'s forward of the pair after ``warmup`` untimed ones (inference mode)."""
    times = []
    with torch.inference_mode():
        for _ in range(warmup + repeats):
            started = time.perf_counter()
            model(frame_t, frame_t1)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - started)
    return statistics.median(times[warmup:])


def forward_flops(model: DeepLO, batch: dict, device: torch.device) -> tuple[float, float]:
    """GFLOP (a multiply-add is 2) of `pipe infer`'s forward of one batch (mirror averaging: the pair and its mirror
    image in one pass) and its median seconds: the arithmetic the frames/s below are bound by."""
    from deeplo.network.fusion import fold_batch_norms
    from deeplo.network.mirror import MirrorAverage

    averaged = MirrorAverage(fold_batch_norms(model.eval()))
    frame_t, frame_t1 = batch["frame_t"].to(device), batch["frame_t1"].to(device)
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        averaged(frame_t, frame_t1)
    return counter.get_total_flops() / 1e9, inference_seconds(averaged, frame_t, frame_t1, device, repeats=3, warmup=1)


def forward_seconds(model: DeepLO, batch: dict, device: torch.device, repeats: int) -> float:
    """Median seconds of one inference forward pass at batch size 1 (eval, channels-last)."""
    model = model.eval().to(memory_format=torch.channels_last)
    frame_t, frame_t1 = batch["frame_t"][:1].to(device), batch["frame_t1"][:1].to(device)
    return inference_seconds(model, frame_t, frame_t1, device, repeats, warmup=3)


def infer_rates(
    spec: str, model: DeepLO, data: FramePairs, folder: Path, checkouts: dict[str, Path], rounds: int = 2
) -> None:
    """`pipe infer` frames/s of each checkout on ``spec`` (its own process, default settings), alternating."""
    checkpoint = folder / "mirrored.pt"
    torch.save(
        {
            "model": model.cpu().state_dict(),
            "architecture": model.config.as_dict(),
            "projection": data.projection.as_dict(),
            "normals": data.normals.as_dict(),
            "config": {"augmentation": {"mirror": True}},
        },
        checkpoint,
    )
    for round_ in range(rounds):
        for label, code in checkouts.items():
            result = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "pipelines.cli",
                    "infer",
                    "--checkpoint",
                    str(checkpoint),
                    "--data",
                    spec,
                    "--out",
                    str(folder / "infer"),
                    "--device",
                    "cpu",
                ],
                capture_output=True,
                text=True,
                cwd=code,
                env={**os.environ, "PYTHONPATH": str(code)},
            )
            rate = re.search(r"([\d.]+) frames/s", result.stdout)
            print(
                f"pipe infer, {label}, round {round_ + 1}: "
                f"{rate.group(1) + ' frames/s' if rate else result.stdout[-500:] + result.stderr[-500:]}"
                f" (load {os.getloadavg()[0]:.1f})",
                flush=True,
            )


@click.command()
@click.option("--store", "spec", metavar="STORE[:group,...]", help="Store groups to read. Default: generate one.")
@click.option("--frames", default=512, show_default=True, help="Frames of the generated store.")
@click.option("--batch-size", default=8, show_default=True)
@click.option("--seconds", default=8.0, show_default=True, help="Reading time per loader measurement.")
@click.option("--steps", default=5, show_default=True, help="Timed training steps per mode.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option(
    "--threads",
    default=1,
    show_default=True,
    help="Torch intra-op threads (with more threads than free cores, a 2nd thread made steps 10-60x slower).",
)
@click.option("--workers", "worker_counts", default="0,1,2", show_default=True, help="Loader worker counts to measure.")
@click.option(
    "--compare",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    help="Another checkout (e.g. main): its loader on the same store, measured in the same run.",
)
@click.option("--loader-only", is_flag=True, hidden=True)
def benchmark(
    spec: str | None,
    frames: int,
    batch_size: int,
    seconds: float,
    steps: int,
    device: str,
    threads: int,
    worker_counts: str,
    compare: Path | None,
    loader_only: bool,
) -> None:
    """Print loader, training-step and inference figures of the default DeepLO configuration."""
    torch_threads = torch.get_num_threads()  # torch's default, as `pipe infer` runs
    torch.set_num_threads(threads)
    workers = [int(w) for w in worker_counts.split(",")]
    if loader_only:  # one checkout's loader figures (run with its PYTHONPATH)
        loader_rates(parse_data(spec), workers, batch_size, seconds)
        return
    from deeplo.runtime.allocator import keep_freed_memory

    keep_freed_memory()  # as the trainer and `pipe infer` run
    with tempfile.TemporaryDirectory() as folder:
        spec = spec or f"{generated_store(Path(folder), frames)}:00"
        groups = parse_data(spec)
        data = FramePairs(groups)
        height, width = data.projection.height, data.projection.width
        print(
            f"store: {len(data)} pairs of {height} x {width} maps, {torch.get_num_threads()} torch threads, device "
            f"{device}"
        )
        for label, code in {"this checkout": REPO, **({str(compare): compare.resolve()} if compare else {})}.items():
            print(f"{label}:", flush=True)
            subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--store",
                    spec,
                    "--loader-only",
                    "--workers",
                    worker_counts,
                    "--batch-size",
                    str(batch_size),
                    "--seconds",
                    str(seconds),
                ],
                env={**os.environ, "PYTHONPATH": str(code)},
                cwd=code,
                check=True,
            )
        batch = next(iter(DataLoader(data, batch_size=batch_size, shuffle=True)))
        dev = torch.device(device)
        torch.manual_seed(0)
        model = DeepLO(ModelConfig(wrap=data.projection.wraps)).to(dev)
        print(f"parameters: {count_parameters(model):,}")
        for mode in ("sup", "uns"):
            seconds_per_step = step_seconds(model, batch, mode, dev, steps, data.projection)
            print(
                f"training step, {mode}, batch {batch_size}: {seconds_per_step * 1e3:8.1f} ms "
                f"({batch_size / seconds_per_step:.1f} pairs/s)"
            )
        forward = forward_seconds(model, batch, dev, repeats=30)
        print(f"inference, batch 1: {forward * 1e3:8.2f} ms per pair ({1 / forward:.0f} Hz)")
        torch.set_num_threads(torch_threads)
        gflop, seconds = forward_flops(model, batch, dev)
        print(
            f"inference, batch {batch_size} with mirror averaging, {torch_threads} torch threads: {gflop:.1f} GFLOP in "
            f"{seconds * 1e3:.0f} ms ({gflop / seconds:.0f} GFLOP/s, {batch_size / seconds:.1f} pairs/s)"
        )
        infer_rates(
            spec,
            model,
            data,
            Path(folder),
            {"this checkout": REPO, **({str(compare): compare.resolve()} if compare else {})},
        )


if __name__ == "__main__":
    benchmark()
