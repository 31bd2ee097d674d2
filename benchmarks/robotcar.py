"""Does DeepLO transfer from KITTI to RobotCar submaps? The paper's protocol (Table II) in small, on generated data.

    python benchmarks/robotcar.py [--seeds 41,43,45] [--steps 500] [--recipe quick] [--kitti learn] [--out robotcar]

Per seed S, as a user would:

1. ``pipe make-sample --frames 2 --held-out-frames 0 --robotcar-length 1000 --held-out-robotcar-length 400
   --seed S`` (the training traversal 2014-05-14-13-50-20 of seed S, the held-out 2014-06-25-16-22-15 of
   seed S+1) and ``pipe build-oxford-submaps`` on both;
2. the KITTI-format models of the learning check (``benchmarks/learn.py``: ``--recipe quick``, 1000 steps,
   sup and uns, on drive 00 of seed S): ``KITTI/<mode>_S.pt`` when there, else trained here as learn.py does;
3. ``pipe train --data STORE:2014-05-14-13-50-20 --mode sup|uns --init-from KITTI_CKPT --max-steps N
   --batch-size 8 --device cpu --seed 1 --recipe R`` (DeepLO-S, DeepLO-U; nothing is chosen on the held-out
   traversal, and the unsupervised run sees no INS pose);
4. ``pipe infer`` on 2014-06-25-16-22-15: DeepLO-S, DeepLO-U, the KITTI models as they are (no fine-tuning), the
   controls of the networks, the same network untrained (``pipe train --max-steps 0`` on the training traversal: as
   initialised, with the same alignment) and the alignment alone (``--baseline alignment``: the turn, step and tilt
   the networks start from), StereoVO, identity and constant velocity (the traversal's mean ground-truth motion); every
   start but the identity and StereoVO also with ``--refine 10`` (test-time refinement of each pair on its submaps),
   then ``pipe evaluate --protocol oxford``.

Prints per seed and method the ATE RMSE (m, SE(3) alignment), its ratio to the better of identity and constant
velocity, to the alignment alone (refined as the method is) and to StereoVO, the relative translation (%) and
heading (deg) errors (median per sub-trajectory length) and the forward and yaw gains on the held-out pairs
(`learn.gains`); writes ``OUT/robotcar.json`` and each seed's evaluation (Table II, Fig. 7) to ``OUT/S/``.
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

from benchmarks.learn import gains, learning_curve, make_store, pipe
from deeplo.runtime.names import slug
from deeplo.synth.sample import HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL

KITTI_STEPS = 1000  # the learning check's budget and recipe
KITTI_RECIPE = "quick"
BASELINES = {
    "StereoVO": "stereo-vo",
    "Alignment alone": "alignment",
    "Identity": "identity",
    "Constant velocity": "constant-velocity",
}
MODES = {"DeepLO-S": "sup", "DeepLO-U": "uns"}
UNTRAINED = "DeepLO untrained"
REFINED = (*MODES, UNTRAINED)  # ... and every baseline but StereoVO and the identity
REFINE = 10  # Gauss-Newton iterations a pair of the refined rows


def make_traversals(work: Path, seed: int, length: float, held_out_length: float) -> str:
    """The two generated traversals' submaps in one store; returns its path."""
    pipe(
        "make-sample",
        "--out",
        work / "sample",
        "--frames",
        2,
        "--held-out-frames",
        0,
        "--robotcar-length",
        length,
        "--held-out-robotcar-length",
        held_out_length,
        "--seed",
        seed,
    )
    url = str(work / "oxford.zarr")
    pipe(
        "build-oxford-submaps",
        "--root",
        work / "sample" / "robotcar",
        "--sequences",
        f"{ROBOTCAR_TRAVERSAL},{HELD_OUT_TRAVERSAL}",
        "--out",
        url,
        "--dask-workers",
        2,
    )
    return url


def kitti_checkpoint(kitti: Path, work: Path, seed: int, mode: str) -> Path:
    """The learning check's KITTI model of ``seed`` and ``mode``: ``kitti/<mode>_<seed>.pt``, else trained here."""
    path = kitti / f"{mode}_{seed}.pt"
    if not path.is_file():
        drive = work / "kitti"  # drive 00 of seed S, as learn.py makes it (01: two scans, unused)
        url = str(drive / "kitti.zarr") if (drive / "kitti.zarr").exists() else make_store(drive, seed, 600, 2)
        learning_curve(url, work / f"kitti-{mode}", mode, KITTI_STEPS, KITTI_STEPS, KITTI_RECIPE)
        kitti.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(work / f"kitti-{mode}" / "last.pt", path)
    return path


def score(url: str, checkpoints: dict[str, Path], work: Path, out: Path) -> dict[str, dict]:
    """Every method on the held-out traversal: `pipe infer`, then `pipe evaluate --protocol oxford` into ``out``.

    A KITTI model as it is runs on the submaps with ``--allow-other-maps``; the fine-tuned models and constant
    velocity also with test-time refinement (``--refine``), the last as the refinement's own reference."""
    data = f"{url}:{HELD_OUT_TRAVERSAL}"
    sources = {
        m: ["--checkpoint", c, *(["--allow-other-maps"] if m.startswith("KITTI") else [])]
        for m, c in checkpoints.items()
    }
    sources |= {m: ["--baseline", b] for m, b in BASELINES.items()}
    sources |= {
        f"{m} + refine": [*sources[m], "--refine", REFINE] for m in (*REFINED, "Alignment alone", "Constant velocity")
    }
    folders = {}
    for method, source in sources.items():
        folders[method] = work / "predictions" / slug(method)
        pipe("infer", "--data", data, "--out", folders[method], "--device", "cpu", *source)
    pipe(
        "evaluate",
        "--protocol",
        "oxford",
        "--data",
        data,
        "--out",
        out,
        *[arg for method, folder in folders.items() for arg in ("--pred", folder, "--method", method)],
    )
    methods = json.loads((out / "metrics.json").read_text())["traversals"][HELD_OUT_TRAVERSAL]["methods"]
    return {
        method: {
            "ate": numbers["absolute_errors"]["trans_m"]["rmse"],
            "lengths": [float(length) for length in numbers["subtraj_lengths_m"]],
            "trans_perc": [e["trans_perc"]["median"] for e in numbers["relative_errors"].values()],
            "yaw": [e["yaw"]["median"] for e in numbers["relative_errors"].values()],
        }
        for method, numbers in methods.items()
    }


def run_seed(seed: int, steps: int, recipe: str, kitti: Path, length: float, held_out_length: float, out: Path) -> dict:
    """One seed's fine-tunes and scores; the networks' forward and yaw gains on the held-out pairs."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        url = make_traversals(work, seed, length, held_out_length)
        checkpoints = {}
        for method, mode in MODES.items():
            start = kitti_checkpoint(kitti, work, seed, mode)
            started = time.perf_counter()
            pipe(
                "train",
                "--data",
                f"{url}:{ROBOTCAR_TRAVERSAL}",
                "--mode",
                mode,
                "--init-from",
                start,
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
                "--out",
                work / method,
                "--log-every",
                50,
            )
            click.echo(f"seed {seed} {method}: {steps} fine-tune steps in {time.perf_counter() - started:.0f} s")
            checkpoints[method] = work / method / "last.pt"
            checkpoints[f"KITTI {mode}, no fine-tune"] = start
        pipe(
            "train",
            "--data",
            f"{url}:{ROBOTCAR_TRAVERSAL}",
            "--mode",
            "sup",
            "--max-steps",
            0,
            "--batch-size",
            8,
            "--device",
            "cpu",
            "--seed",
            1,
            "--recipe",
            recipe,
            "--out",
            work / UNTRAINED,
        )
        checkpoints[UNTRAINED] = work / UNTRAINED / "last.pt"
        results = score(url, checkpoints, work, out / str(seed))
        for method, checkpoint in checkpoints.items():
            results[method]["gains"] = gains(url, checkpoint, HELD_OUT_TRAVERSAL)
    return results


def print_table(results: dict[int, dict[str, dict]], steps: int, recipe: str, development: set[int]) -> None:
    click.echo(
        f"\nheld-out traversal {HELD_OUT_TRAVERSAL} (seed S+1), ATE RMSE after SE(3) alignment; DeepLO: {steps} "
        f"fine-tune steps (recipe {recipe}) from the KITTI models; ratios: to the better of identity and constant "
        "velocity, to the alignment alone (refined as the method is), to StereoVO; relative errors: median per "
        "sub-trajectory length; gains: slope of the predicted "
        "on the true forward motion and yaw (1: unbiased)"
    )
    click.echo(
        f"{'seed':>9s} {'method':30s} {'ATE (m)':>8s} {'/best':>6s} {'/align':>6s} {'/VO':>6s}  "
        f"{'t err (%) per length':30s} "
        f"{'heading (deg) per length':30s} {'fwd':>5s} {'yaw':>5s}"
    )
    for seed, methods in results.items():
        best = min(methods[m]["ate"] for m in ("Identity", "Constant velocity"))
        label = f"{seed}{' (dev)' if seed in development else ''}"
        for method, r in methods.items():
            forward, yaw = r.get("gains", (np.nan, np.nan))
            aligned = methods["Alignment alone + refine" if method.endswith(" + refine") else "Alignment alone"]["ate"]
            click.echo(
                f"{label:>9s} {method:30s} {r['ate']:8.2f} {r['ate'] / best:6.2f} {r['ate'] / aligned:6.2f} "
                f"{r['ate'] / methods['StereoVO']['ate']:6.2f}  "
                f"{' / '.join(f'{v:.1f}' for v in r['trans_perc']):30s} {' / '.join(f'{v:.1f}' for v in r['yaw']):30s} "
                f"{forward:5.2f} {yaw:5.2f}"
            )


@click.command()
@click.option(
    "--seeds",
    default="41,43,45",
    show_default=True,
    help="Seeds (training traversal and KITTI drive: S; held out: S+1).",
)
@click.option("--development", default="", help="Seeds settings were chosen on (marked so in the table).")
@click.option("--steps", default=500, show_default=True, help="Fine-tune steps on the training traversal.")
@click.option("--recipe", default="quick", show_default=True, help="The fine-tune's recipe (data_catalog.yaml).")
@click.option("--length", default=1000.0, show_default=True, help="Metres of the training traversal.")
@click.option("--held-out-length", default=400.0, show_default=True, help="Metres of the held-out traversal.")
@click.option(
    "--kitti",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("learn"),
    show_default=True,
    help="benchmarks/learn.py's output: the KITTI models <mode>_<seed>.pt (trained, and saved there, when missing).",
)
@click.option("--threads", default=2, show_default=True, help="Torch intra-op threads.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("robotcar"), show_default=True)
def benchmark(
    seeds: str,
    development: str,
    steps: int,
    recipe: str,
    length: float,
    held_out_length: float,
    kitti: Path,
    threads: int,
    out: Path,
) -> None:
    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for seed in map(int, seeds.split(",")):
        results[seed] = run_seed(seed, steps, recipe, kitti, length, held_out_length, out)
        (out / "robotcar.json").write_text(json.dumps({"steps": steps, "recipe": recipe, "results": results}, indent=1))
    print_table(results, steps, recipe, {int(s) for s in development.split(",") if s})


if __name__ == "__main__":
    benchmark()
