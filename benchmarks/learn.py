"""Does DeepLO learn odometry that transfers to a drive it never saw? Learning curves and the held-out check.

    python benchmarks/learn.py [--seeds 11,12,13] [--steps 1000] [--every 100] [--recipe quick] [--out learn]
    python benchmarks/learn.py --rescore --out learn   # its record re-measured from its kept networks

Per seed S, as a user would: ``pipe make-sample --frames 600 --held-out-frames 300 --robotcar-length 0
--seed S --sensor SENSOR`` (00 drives seed S, 01 seed S+1), ``pipe ingest-kitti``, then for each mode ``pipe train
--data STORE:00 --mode MODE --max-steps N --batch-size 8 --device cpu --seed 1 --recipe R`` (the
unsupervised run sees no ground truth; nothing is chosen on 01), run in pieces of ``--every``
steps with ``--resume`` (exact, so the curve is that of one run) to measure the mean per-pair
error on the training drive and on the held-out drive after each piece. The curve starts at step 0:
the network as initialised (``--max-steps 0``), the untrained control.

Next to the trained network, on the same held-out pairs: its untrained control, the alignment alone (the
``quick`` recipe's `MotionAlignment`, no network), the identity and the best constant velocity (01's mean
ground-truth motion). Prints each row's error and its ratios to the better of identity and constant velocity,
to the alignment alone and to the untrained network; writes ``OUT/learning_curve_S.png``, ``OUT/learn.json``
(after every point), ``OUT/training_S.png`` (each run's loss terms, learned loss weights and per-block gradient norms by
step) and the final checkpoints ``OUT/<mode>_S.pt``. The stores and runs stay in ``OUT/seed_S``,
so a stopped run, or one asked for more ``--steps``, resumes where it stopped.
"""

from __future__ import annotations

import json
import shlex
import shutil
import time
from pathlib import Path

import click
import numpy as np
import torch
from click.testing import CliRunner
from matplotlib.figure import Figure

from deeplo.config.model import ModelConfig
from deeplo.evaluate.plots import save_png
from deeplo.evaluate.trajectories import group_poses
from deeplo.geometry.se3 import euler_from_pose
from deeplo.network.checkpoint import build_model, load_checkpoint, load_model
from deeplo.network.model import DeepLO
from deeplo.odometry.baselines import constant_velocity, motion_alignment
from deeplo.odometry.infer import predict_motions
from deeplo.training.data import FramePairs
from deeplo.training.validation import pair_metrics
from pipelines.cli import main

TRAIN, HELD_OUT = "00", "01"
CONTROLS = ("identity", "constant velocity", "alignment alone")


def pipe(*args: str) -> None:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exit_code:
        raise RuntimeError(f"pipe {' '.join(map(str, args))}:\n{result.output[-3000:]}")


def make_store(work: Path, seed: int, train_frames: int, held_out_frames: int, sensor: str = "ideal") -> str:
    """The store of drives 00 (seed) and 01 (seed + 1) of ``sensor``'s scans in ``work``; kept there once complete,
    and reused."""
    url, complete = work / "kitti.zarr", work / "kitti.complete"
    if not complete.exists():
        pipe(
            "make-sample",
            "--out",
            work / "sample",
            "--frames",
            train_frames,
            "--held-out-frames",
            held_out_frames,
            "--robotcar-length",
            0,
            "--held-out-robotcar-length",
            0,
            "--seed",
            seed,
            "--sensor",
            sensor,
        )
        pipe(
            "ingest-kitti",
            "--root",
            work / "sample" / "kitti",
            "--sequences",
            f"{TRAIN},{HELD_OUT}",
            "--out",
            url,
            "--dask-workers",
            2,
            "--overwrite",
        )
        complete.write_text(f"{seed} {train_frames} {held_out_frames} {sensor}\n")
    return str(url)


def errors(url: str, group: str, motions: dict[int, np.ndarray]) -> tuple[float, float]:
    metrics = pair_metrics(FramePairs([(url, group)]), motions)
    return metrics["val_t_err"], metrics["val_r_err"]


def baselines(url: str, group: str) -> dict[str, tuple[float, float]]:
    """The identity's and the best constant velocity's mean per-pair errors on ``group``."""
    n = len(FramePairs([(url, group)]))
    steady = constant_velocity(group_poses(url, group))[1]  # the trajectory starts at the identity: pose 1 is the step
    return {
        "identity": errors(url, group, {i: np.eye(4) for i in range(n)}),
        "constant velocity": errors(url, group, {i: steady for i in range(n)}),
    }


def controls(url: str, group: str) -> dict[str, tuple[float, float]]:
    """`baselines` and the alignment alone (no network), on ``group``."""
    aligned = predict_motions(motion_alignment(), url, group).motions
    return {**baselines(url, group), "alignment alone": errors(url, group, dict(enumerate(aligned)))}


def untrained_like(checkpoint: Path) -> torch.nn.Module:
    """The network of ``checkpoint`` as its run initialised it (its architecture and seed), untrained, wrapped as the
    trained one is (`build_model`): the control of ``checkpoint`` where its run's step-0 checkpoint is not kept."""
    recorded = load_checkpoint(checkpoint)
    torch.manual_seed(recorded["config"]["seed"])
    initialised = DeepLO(ModelConfig(**recorded["architecture"])).state_dict()
    return build_model({**recorded, "model": initialised})


def model_errors(url: str, model: torch.nn.Module, group: str) -> tuple[float, float]:
    motions = predict_motions(model, url, group).motions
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


def learning_curve(
    url: str,
    run: Path,
    mode: str,
    steps: int,
    every: int,
    recipe: str,
    flags: tuple[str, ...] = (),
    drives: tuple[tuple[str, str], ...] = (("train", TRAIN), ("held_out", HELD_OUT)),
    curve: list[dict[str, float]] | None = None,
    on_point=lambda curve: None,
) -> list[dict[str, float]]:
    """Train ``mode`` (``recipe`` and the extra ``pipe train`` ``flags``) to ``steps`` in pieces of ``every``; the
    errors on ``drives`` (name, group) at step 0 (the untrained network) and after each piece. ``curve``: the points a
    stopped run measured (its run folder kept), continued from there; ``on_point`` is called after each new point."""
    curve = list(curve or []) if (run / "last.pt").exists() else []  # the points of a run that is still there
    targets = [0, *range(every, steps, every), steps]
    for done in targets[len(curve) :]:
        resume = (
            ["--resume"]
            if (run / "last.pt").exists() and curve
            else [
                "--data",
                f"{url}:{TRAIN}",
                "--mode",
                mode,
                "--batch-size",
                8,
                "--device",
                "cpu",
                "--seed",
                1,
                "--recipe",
                recipe,
                "--overwrite",
                *flags,
            ]
        )
        pipe("train", "--out", run, "--max-steps", done, "--log-every", 25, *resume)
        point = {"step": done}
        for name, group in drives:
            point[f"{name}_t"], point[f"{name}_r"] = model_errors(url, load_model(run / "last.pt"), group)
        curve.append(point)
        on_point(curve)
        click.echo(
            f"  {mode} step {done}: "
            + ", ".join(
                f"{name.replace('_', ' ')} {point[f'{name}_t']:.4f} m / {point[f'{name}_r']:.4f} deg"
                for name, _ in drives
            )
        )
    return curve


def remeasure(record: dict, out: Path) -> None:
    """Re-measure ``record`` (of ``out``) with the current metrics: each seed's controls, and the untrained and final
    points of each run from its final network ``OUT/<mode>_S.pt`` (`untrained_like` rebuilds the untrained one). A
    curve with points between is refused: the networks between are not kept."""
    for seed, result in record["results"].items():
        url = str(out / f"seed_{seed}" / "kitti.zarr")
        result["controls"] = controls(url, HELD_OUT)
        for mode, curve in result["curves"].items():
            checkpoint = out / f"{mode}_{seed}.pt"
            if len(curve) != 2 or not checkpoint.exists():
                raise click.ClickException(f"{checkpoint}: seed {seed} {mode} has {len(curve)} points or no network")
            for point, model in zip(curve, (untrained_like(checkpoint), load_model(checkpoint)), strict=True):
                for name, group in (("train", TRAIN), ("held_out", HELD_OUT)):
                    point[f"{name}_t"], point[f"{name}_r"] = model_errors(url, model, group)
            click.echo(f"seed {seed} {mode}: re-measured")


def plot_curves(
    path: Path, seed: int, curves: dict[str, list[dict]], reference: dict[str, tuple[float, float]]
) -> Path:
    figure = Figure(figsize=(11, 4), layout="constrained")
    for column, (unit, axes) in enumerate(zip(("t", "r"), figure.subplots(1, 2), strict=True)):
        for mode, curve in curves.items():
            steps = [p["step"] for p in curve]
            (line,) = axes.plot(steps, [p[f"held_out_{unit}"] for p in curve], "o-", label=f"{mode}: held-out drive")
            axes.plot(
                steps,
                [p[f"train_{unit}"] for p in curve],
                "o--",
                color=line.get_color(),
                alpha=0.6,
                label=f"{mode}: training drive",
            )
        for (name, values), style in zip(reference.items(), (":", "-.", "--"), strict=False):
            axes.axhline(values[column], color="grey", linestyle=style, label=f"{name} (held out)")
        axes.set(
            xlabel="optimiser step (batch 8; step 0: untrained)",
            yscale="log",
            ylabel="mean per-pair " + ("translation error (m)" if unit == "t" else "rotation error (deg)"),
        )
        axes.grid(alpha=0.3, which="both")
    axes.legend(fontsize=7)
    figure.suptitle(f"DeepLO learning curves, generated drives: train seed {seed}, held out seed {seed + 1}")
    return save_png(figure, path)


def plot_diagnostics(path: Path, runs: dict[str, Path]) -> Path:
    """Per run (mode -> run folder): its logged loss terms, learned log-weights s and per-block gradient norms by
    step."""
    figure = Figure(figsize=(15, 3.6 * len(runs)), layout="constrained")
    for row, (mode, run) in zip(figure.subplots(len(runs), 3, squeeze=False), runs.items(), strict=True):
        records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if '"loss"' in line]
        steps = [r["step"] for r in records]
        for axes, prefix, title, scale in zip(
            row,
            ("", "s_", "grad_"),
            ("loss terms (before weighting)", "learned log-weights s", "gradient L2 norm per block"),
            ("log", "linear", "log"),
            strict=True,
        ):
            keys = [k for k in records[-1] if (k.startswith(prefix) if prefix else k in ("t", "r", "icp", "fov"))]
            for key in keys:
                axes.plot(steps, [r.get(key, np.nan) for r in records], label=key.removeprefix(prefix) or key)
            axes.set(title=f"{mode}: {title}", xlabel="optimiser step", yscale=scale)
            axes.grid(alpha=0.3)
            axes.legend(fontsize=6, ncol=2)
    return save_png(figure, path)


def ratios(
    t: float, r: float, reference: dict[str, tuple[float, float]], untrained: tuple[float, float]
) -> dict[str, float]:
    """``(t, r)`` over the better of identity and constant velocity, over the alignment alone and over the untrained
    net."""
    best = [min(reference[name][i] for name in ("identity", "constant velocity")) for i in (0, 1)]
    aligned = reference["alignment alone"]
    return {
        "t_ratio": t / best[0],
        "r_ratio": r / best[1],
        "t_vs_alignment": t / aligned[0],
        "r_vs_alignment": r / aligned[1],
        "t_vs_untrained": t / untrained[0],
        "r_vs_untrained": r / untrained[1],
    }


def print_table(record: dict) -> None:
    click.echo(
        f"\nheld-out drive 01, mean per-pair error after {record['steps']} steps of batch 8 (recipe "
        f"{record['recipe']} {record.get('train_args', '')}); ratios to the better of identity and constant velocity "
        "(baseline), to the alignment "
        "alone and to the same network untrained (step 0); gain: slope of the predicted on the true forward motion "
        "and yaw"
    )
    click.echo(
        f"{'seed':>4s} {'method':22s} {'t err (m)':>10s} {'r err (deg)':>11s} {'t/base':>7s} {'r/base':>7s} "
        f"{'t/align':>7s} {'r/align':>7s} {'t/untr':>7s} {'r/untr':>7s} {'fwd gain':>8s} {'yaw gain':>8s}"
    )
    for seed, result in record["results"].items():
        reference = result["controls"]
        for mode, curve in result["curves"].items():
            if curve[-1]["step"] != record["steps"]:
                continue
            untrained = (curve[0]["held_out_t"], curve[0]["held_out_r"])
            for name, point in ((f"DeepLO {mode}", curve[-1]), (f"DeepLO {mode} untrained", curve[0])):
                t, r = point["held_out_t"], point["held_out_r"]
                x = ratios(t, r, reference, untrained)
                forward, yaw = (
                    result.get("gains", {}).get(mode, (np.nan, np.nan)) if "untrained" not in name else (np.nan,) * 2
                )
                click.echo(
                    f"{seed:>4s} {name:22s} {t:10.4f} {r:11.4f} {x['t_ratio']:7.2f} {x['r_ratio']:7.2f} "
                    f"{x['t_vs_alignment']:7.2f} {x['r_vs_alignment']:7.2f} {x['t_vs_untrained']:7.2f} "
                    f"{x['r_vs_untrained']:7.2f} {forward:8.2f} {yaw:8.2f}"
                )
        for name, (t, r) in reference.items():
            x = ratios(t, r, reference, (np.nan, np.nan))
            click.echo(
                f"{seed:>4s} {name:22s} {t:10.4f} {r:11.4f} {x['t_ratio']:7.2f} {x['r_ratio']:7.2f} "
                f"{x['t_vs_alignment']:7.2f} {x['r_vs_alignment']:7.2f}"
            )


@click.command()
@click.option("--seeds", default="11,12,13", show_default=True, help="Drive seeds (00: S, held-out 01: S+1).")
@click.option("--modes", default="sup,uns", show_default=True)
@click.option("--steps", default=1000, show_default=True)
@click.option("--every", default=1000, show_default=True, help="Measure both drives every this many steps (the curve).")
@click.option("--recipe", default="quick", show_default=True)
@click.option(
    "--train-args", default="", help="More `pipe train` flags over the recipe, e.g. '--no-align --no-align-level'."
)
@click.option("--train-frames", default=600, show_default=True)
@click.option("--held-out-frames", default=300, show_default=True)
@click.option("--sensor", type=click.Choice(["ideal", "kitti"]), default="ideal", show_default=True)
@click.option("--threads", default=2, show_default=True, help="Torch intra-op threads.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("learn"), show_default=True)
@click.option("--rescore", is_flag=True, help="Re-measure OUT's record from its kept networks, and train nothing.")
def benchmark(
    seeds: str,
    modes: str,
    steps: int,
    every: int,
    recipe: str,
    train_args: str,
    train_frames: int,
    held_out_frames: int,
    sensor: str,
    threads: int,
    out: Path,
    rescore: bool,
) -> None:
    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "learn.json"
    record = json.loads(path.read_text()) if path.exists() else {"results": {}, "sensor": sensor}
    if rescore:
        remeasure(record, out)
        path.write_text(json.dumps(record, indent=1))
        print_table(record)
        return
    held = record.get("recipe", recipe), record.get("train_args", train_args), record.get("sensor", "ideal")
    if held != (recipe, train_args, sensor):
        raise click.ClickException(f"{path} holds recipe, train args and sensor {held}: use another --out")
    record |= {"recipe": recipe, "train_args": train_args, "sensor": sensor, "steps": steps}

    def save() -> None:
        path.write_text(json.dumps(record, indent=1))

    for seed in seeds.split(","):
        work = out / f"seed_{seed}"
        url = make_store(work, int(seed), train_frames, held_out_frames, sensor)
        result = record["results"].setdefault(seed, {"curves": {}, "gains": {}})
        result.setdefault("controls", controls(url, HELD_OUT))
        save()
        for mode in modes.split(","):
            started = time.perf_counter()

            def keep(curve: list[dict], mode: str = mode, result: dict = result) -> None:
                result["curves"][mode] = curve
                save()

            learning_curve(
                url,
                work / mode,
                mode,
                steps,
                every,
                recipe,
                tuple(shlex.split(train_args)),
                curve=result["curves"].get(mode),
                on_point=keep,
            )
            result["gains"][mode] = gains(url, work / mode / "last.pt", HELD_OUT)
            save()
            click.echo(f"seed {seed} {mode}: {time.perf_counter() - started:.0f} s")
            shutil.copyfile(work / mode / "last.pt", out / f"{mode}_{seed}.pt")  # for benchmarks/real_kitti.py
        plot_curves(out / f"learning_curve_{seed}.png", int(seed), result["curves"], result["controls"])
        plot_diagnostics(out / f"training_{seed}.png", {mode: work / mode for mode in modes.split(",")})
    print_table(record)
    click.echo(f"curves: {out}/learning_curve_*.png")


if __name__ == "__main__":
    benchmark()
