"""Does DeepLO learn odometry that transfers to a drive it never saw? Learning curves and the held-out check.

    python benchmarks/learn.py [--seeds 11,12,13] [--steps 1000] [--every 100] [--recipe quick] [--out learn]

Per seed S, as a user would: ``pipe make-sample --frames 600 --held-out-frames 300 --robotcar-length 0
--seed S`` (00 drives seed S, 01 seed S+1), ``pipe ingest-kitti``, then for each mode ``pipe train
--data STORE:00 --mode MODE --max-steps N --batch-size 8 --device cpu --seed 1 --recipe R`` (the
unsupervised run sees no ground truth; nothing is chosen on 01), run in pieces of ``--every``
steps with ``--resume`` (exact, so the curve is that of one run) to measure the mean per-pair
error on the training drive and on the held-out drive after each piece. Prints the final table
next to the identity and the best constant velocity (01's mean ground-truth motion), the ratio to
the better of the two, and writes ``OUT/learning_curve_S.png``, ``OUT/learn.json`` and the final
checkpoints ``OUT/<mode>_S.pt``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import click
import numpy as np
import torch
from click.testing import CliRunner
from matplotlib.figure import Figure

from deeplo.baselines import constant_velocity
from deeplo.data import FramePairs
from deeplo.evaluate.plots import save_png
from deeplo.geometry import euler_from_pose
from deeplo.infer import predict_motions
from deeplo.checkpoint import load_model
from deeplo.validation import pair_metrics
from deeplo.trajectories import group_poses
from pipelines.cli import main

TRAIN, HELD_OUT = "00", "01"


def pipe(*args: str) -> None:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exit_code:
        raise RuntimeError(f"pipe {' '.join(map(str, args))}:\n{result.output[-3000:]}")


def make_store(work: Path, seed: int, train_frames: int, held_out_frames: int) -> str:
    pipe("make-sample", "--out", work / "sample", "--frames", train_frames, "--held-out-frames", held_out_frames,
         "--robotcar-length", 0, "--held-out-robotcar-length", 0, "--seed", seed)
    url = str(work / "kitti.zarr")
    pipe("ingest-kitti", "--root", work / "sample" / "kitti", "--sequences", f"{TRAIN},{HELD_OUT}", "--out", url, "--dask-workers", 2)
    return url


def errors(url: str, group: str, motions: dict[int, np.ndarray]) -> tuple[float, float]:
    metrics = pair_metrics(FramePairs([(url, group)]), motions)
    return metrics["val_t_err"], metrics["val_r_err"]


def baselines(url: str, group: str) -> dict[str, tuple[float, float]]:
    n = len(FramePairs([(url, group)]))
    steady = constant_velocity(group_poses(url, group))[1]  # the trajectory starts at the identity: pose 1 is the step
    return {"identity": errors(url, group, {i: np.eye(4) for i in range(n)}),
            "constant velocity": errors(url, group, {i: steady for i in range(n)})}


def model_errors(url: str, checkpoint: Path, group: str) -> tuple[float, float]:
    motions = predict_motions(load_model(checkpoint), url, group).motions
    return errors(url, group, dict(enumerate(motions)))


def gains(url: str, checkpoint: Path, group: str) -> tuple[float, float]:
    """Least-squares slopes of the predicted on the true forward motion and yaw of a group's pairs (1: unbiased;
    under 1: the answers shrink towards the mean motion, as a regression that does not see the motion does)."""
    truth = FramePairs([(url, group)], skips=(1,)).poses.astype(np.float64)
    return motion_gains(predict_motions(load_model(checkpoint), url, group).motions, truth)


def motion_gains(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Slopes of the predicted (N, 4, 4) on the true forward motion and yaw (see `gains`)."""
    forward = np.polyfit(truth[:, 0, 3], predicted[:, 0, 3], 1)[0]
    yaw = np.polyfit(euler_from_pose(truth)[:, 2], euler_from_pose(predicted)[:, 2], 1)[0]
    return forward, yaw


def learning_curve(url: str, run: Path, mode: str, steps: int, every: int, recipe: str, flags: tuple[str, ...] = (),
                   drives: tuple[tuple[str, str], ...] = (("train", TRAIN), ("held_out", HELD_OUT))) -> list[dict[str, float]]:
    """Train ``mode`` (``recipe`` and the extra ``pipe train`` ``flags``) to ``steps`` in pieces of ``every``; the errors
    on ``drives`` (name, group) after each piece."""
    curve = []
    for done in range(every, steps + every, every):
        done = min(done, steps)
        resume = ["--resume"] if curve else ["--data", f"{url}:{TRAIN}", "--mode", mode, "--batch-size", 8,
                                             "--device", "cpu", "--seed", 1, "--recipe", recipe, *flags]
        pipe("train", "--out", run, "--max-steps", done, "--log-every", 50, *resume)
        point = {"step": done}
        for name, group in drives:
            point[f"{name}_t"], point[f"{name}_r"] = model_errors(url, run / "last.pt", group)
        curve.append(point)
        click.echo(f"  {mode} step {done}: " + ", ".join(
            f"{name.replace('_', ' ')} {point[f'{name}_t']:.3f} m / {point[f'{name}_r']:.3f} deg" for name, _ in drives))
        if done == steps:
            break
    return curve


def plot_curves(path: Path, seed: int, curves: dict[str, list[dict]], reference: dict[str, tuple[float, float]]) -> Path:
    figure = Figure(figsize=(11, 4))
    for column, (unit, axes) in enumerate(zip(("t", "r"), figure.subplots(1, 2))):
        for mode, curve in curves.items():
            steps = [p["step"] for p in curve]
            line, = axes.plot(steps, [p[f"held_out_{unit}"] for p in curve], "o-", label=f"{mode}: held-out drive")
            axes.plot(steps, [p[f"train_{unit}"] for p in curve], "o--", color=line.get_color(), alpha=0.6,
                      label=f"{mode}: training drive")
        for (name, values), style in zip(reference.items(), (":", "-.")):
            axes.axhline(values[column], color="grey", linestyle=style, label=f"{name} (held out)")
        axes.set(xlabel="optimiser step (batch 8)", ylabel="mean per-pair " + ("translation error (m)" if unit == "t" else "rotation error (deg)"))
        axes.grid(alpha=0.3)
    axes.legend(fontsize=7)
    figure.suptitle(f"DeepLO learning curves, generated drives: train seed {seed}, held out seed {seed + 1}")
    return save_png(figure, path)


@click.command()
@click.option("--seeds", default="11,12,13", show_default=True, help="Drive seeds (00: S, held-out 01: S+1).")
@click.option("--modes", default="sup,uns", show_default=True)
@click.option("--steps", default=1000, show_default=True)
@click.option("--every", default=1000, show_default=True, help="Measure both drives every this many steps (the curve).")
@click.option("--recipe", default="quick", show_default=True)
@click.option("--train-frames", default=600, show_default=True)
@click.option("--held-out-frames", default=300, show_default=True)
@click.option("--threads", default=2, show_default=True, help="Torch intra-op threads.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("learn"), show_default=True)
def benchmark(seeds: str, modes: str, steps: int, every: int, recipe: str, train_frames: int, held_out_frames: int,
              threads: int, out: Path) -> None:
    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    rows, results = [], {}
    for seed in map(int, seeds.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            url = make_store(work, seed, train_frames, held_out_frames)
            reference = baselines(url, HELD_OUT)
            best = tuple(min(values[i] for values in reference.values()) for i in (0, 1))
            curves = {}
            for mode in modes.split(","):
                started = time.perf_counter()
                curves[mode] = learning_curve(url, work / mode, mode, steps, every, recipe)
                final = curves[mode][-1]
                ratio = (final["held_out_t"] / best[0], final["held_out_r"] / best[1])
                slopes = gains(url, work / mode / "last.pt", HELD_OUT)
                rows.append((seed, f"DeepLO {mode}", final["held_out_t"], final["held_out_r"], *ratio, *slopes))
                click.echo(f"seed {seed} {mode}: {time.perf_counter() - started:.0f} s")
                shutil.copyfile(work / mode / "last.pt", out / f"{mode}_{seed}.pt")  # for benchmarks/real_kitti.py
            rows += [(seed, name, t, r, t / best[0], r / best[1], np.nan, np.nan) for name, (t, r) in reference.items()]
            results[seed] = {"baselines": reference, "curves": curves}
            plot_curves(out / f"learning_curve_{seed}.png", seed, curves, reference)
    (out / "learn.json").write_text(json.dumps({"recipe": recipe, "steps": steps, "results": results}, indent=1))
    click.echo(f"\nheld-out drive 01, mean per-pair error after {steps} steps of batch 8 (recipe {recipe}); "
               "ratio: to the better of identity and constant velocity; gain: slope of the predicted on the true forward "
               "motion and yaw")
    click.echo(f"{'seed':>4s} {'method':18s} {'t err (m)':>10s} {'r err (deg)':>12s} {'t ratio':>8s} {'r ratio':>8s} "
               f"{'fwd gain':>9s} {'yaw gain':>9s}")
    for seed, method, t, r, t_ratio, r_ratio, forward, yaw in rows:
        click.echo(f"{seed:4d} {method:18s} {t:10.3f} {r:12.3f} {t_ratio:8.2f} {r_ratio:8.2f} {forward:9.2f} {yaw:9.2f}")
    click.echo(f"curves: {out}/learning_curve_*.png")


if __name__ == "__main__":
    benchmark()
