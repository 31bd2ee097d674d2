"""What each of deeplo's changes buys: the paper's method, then deeplo's changes one at a time, on the learning check.

    python benchmarks/ablate.py [--seeds 61,71,81] [--modes sup,uns] [--steps 1000] [--form add|remove]
                                [--rows paper,quick] [--threads 1] [--out ablate]
    python benchmarks/ablate.py --report ablate/ablate.json [--report other/ablate.json]   # the table of what (partial,
                                                                 # or per-seed) runs measured

The protocol of `benchmarks/learn.py` (its drives, store and training command): per seed S, generated drives 00
(seed S, 600 frames) and 01 (seed S+1, 300 frames, held out); every row trains on 00 with ``pipe train --seed 1
--batch-size 8 --device cpu --max-steps STEPS`` in each mode and is scored on 01 alone: the mean per-pair
translation and rotation error, and the same for the row's network untrained (``--max-steps 0``, the same
initialisation). Ratios: to the better of the identity and the constant velocity of 01, to the alignment alone
(no network) and to the row's untrained network. Nothing is chosen here: the default seeds (61, 71, 81) are none of
those the recipes were tuned on.

Rows (``--form add``): ``paper`` (``--recipe paper``), ``paper + CHANGE`` for each of `CHANGES` (its flags over
the paper recipe, in the modes where it changes anything) and ``quick`` (deeplo's recipe at this budget, every
change on). ``--form remove``: ``quick``, ``quick - REMOVAL`` for each of `REMOVALS` (deeplo's changes in groups:
the alignment, the plane step, the turn from the alignment, the extra inputs, the split heads, mirroring with frame
skipping, the truncated ICP mean), and ``paper``. ``--rows`` runs only the named rows. Runs go row by row, each
over every mode and seed, so a stopped run has the first rows complete; ``OUT/ablate.json`` is rewritten after every
run and a rerun with the same ``--out`` skips what it holds. The stores stay in ``OUT/seed_S``. The table gives each
row's mean and sample standard deviation over the seeds.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np
import torch

from learn import HELD_OUT, controls, learning_curve, make_store, ratios  # benchmarks/learn.py, next to this file

MODES = ("sup", "uns")


@dataclass(frozen=True)
class Change:
    """One of deeplo's changes: the ``pipe train`` flags that turn it on over the paper recipe and off in ``quick``."""

    name: str
    on: tuple[str, ...]
    off: tuple[str, ...]
    modes: tuple[str, ...] = MODES  # the modes in which adding it to the paper recipe changes anything
    removal_modes: tuple[str, ...] = MODES  # ... and removing it from quick


CHANGES = (
    Change("validity masks", ("--validity",), ("--no-validity",)),
    Change("frame difference", ("--difference",), ("--no-difference",)),
    Change("column matches", ("--match-columns", "12"), ("--match-columns", "0")),  # also ends quick's alignment
    Change("split heads", ("--heads", "split"), ("--heads", "shared")),
    Change("circular padding", ("--wrap",), ("--no-wrap",)),
    Change("truncated ICP mean", ("--icp-truncate",), ("--no-icp-truncate",), modes=("uns",)),  # quick sup: --geometry
    Change("gated fov term", ("--fov-loss", "gated"), ("--fov-loss", "step"), modes=("uns",)),
    Change("far-pixel alignment", ("--match-columns", "12", "--align", "--align-far", "20"), ("--no-align",)),
    Change(
        "quick's lr schedule",
        ("--lr", "3e-4", "--schedule", "cosine", "--lr-warmup-steps", "50"),
        ("--lr", "1e-4", "--schedule", "step", "--lr-warmup-steps", "0"),
    ),
    Change("frame skipping", ("--skip", "2"), ("--skip", "1")),
    Change("mirroring", ("--mirror",), ("--no-mirror",)),
    Change("geometry on sup", ("--geometry",), ("--no-geometry",), modes=("sup",), removal_modes=("sup",)),
)


REMOVALS = (
    Change("alignment", (), ("--no-align", "--no-align-level", "--no-align-turn", "--no-plane-step")),
    Change("plane step", (), ("--no-plane-step",)),  # the network's translation and turn after the alignment's alone
    Change("turn from the alignment", (), ("--no-align-turn",)),  # the network predicts the rotation too
    Change(
        "extra inputs", (), ("--no-validity", "--no-difference")
    ),  # the column matches stay: the alignment reads them
    Change("split heads", (), ("--heads", "shared")),
    Change("mirroring and frame skipping", (), ("--no-mirror", "--skip", "1")),
    Change("truncated ICP mean", (), ("--no-icp-truncate",)),  # quick sup trains on the ICP loss too (--geometry)
)


def rows(form: str, mode: str) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(row, recipe, flags)`` of the ablation's rows in ``mode``."""
    if form == "add":
        changed = [(f"paper + {c.name}", "paper", c.on) for c in CHANGES if mode in c.modes]
        return [("paper", "paper", ()), *changed, ("quick", "quick", ())]
    changed = [(f"quick - {c.name}", "quick", c.off) for c in REMOVALS if mode in c.removal_modes]
    return [("quick", "quick", ()), *changed, ("paper", "paper", ())]


RATIOS = ("t_ratio", "r_ratio", "t_vs_alignment", "r_vs_alignment", "t_vs_untrained", "r_vs_untrained")


def summary(results: list[dict]) -> list[tuple]:
    """Per (row, mode), in first-measured order: the seeds, then the mean and sample std of each of `RATIOS`."""
    keys = list(dict.fromkeys((r["row"], r["mode"]) for r in results))
    table = []
    for row, mode in keys:
        values = np.array(
            [[r.get(name, np.nan) for name in RATIOS] for r in results if (r["row"], r["mode"]) == (row, mode)]
        )
        spread = values.std(axis=0, ddof=1) if len(values) > 1 else np.full(len(RATIOS), np.nan)
        table.append(
            (row, mode, len(values), *(x for pair in zip(values.mean(axis=0), spread, strict=True) for x in pair))
        )
    return table


def merged(records: list[dict]) -> dict:
    """One record of the results of several runs at the same budget (e.g. one a seed, run side by side)."""
    budgets = {(r["form"], r["steps"], r["train_frames"], r["held_out_frames"]) for r in records}
    if len(budgets) > 1:
        raise click.ClickException(f"the reports were measured at different budgets {sorted(budgets)}")
    return {
        **records[0],
        "seeds": ",".join(r["seeds"] for r in records),
        "results": [x for r in records for x in r["results"]],
    }


def print_table(record: dict) -> None:
    click.echo(
        f"\nheld-out drive 01 after {record['steps']} steps of batch 8, seeds {record['seeds']}; mean per-pair error "
        "over the better of identity and constant velocity (/base), over the alignment alone (/align) and over the "
        "row's network untrained (/untr); mean +- sample std over seeds"
    )
    heads = " ".join(f"{name:>13s}" for name in ("t/base", "r/base", "t/align", "r/align", "t/untr", "r/untr"))
    click.echo(f"{'row':36s} {'mode':4s} {'seeds':>5s} {heads}")
    for row, mode, n, *values in summary(record["results"]):
        cells = " ".join(f"{mean:6.2f} +- {std:4.2f}" for mean, std in zip(values[::2], values[1::2], strict=True))
        click.echo(f"{row:36s} {mode:4s} {n:5d} {cells}")


@click.command()
@click.option(
    "--seeds", default="61,71,81", show_default=True, help="Drive seeds (00: S, held-out 01: S+1); never tuned on."
)
@click.option("--modes", default="sup,uns", show_default=True)
@click.option("--steps", default=1000, show_default=True)
@click.option(
    "--form",
    type=click.Choice(["add", "remove"]),
    default="add",
    show_default=True,
    help="add: each change over the paper recipe; remove: each change taken out of quick.",
)
@click.option("--rows", "only", default="", help="Run only these rows (comma-separated names, e.g. paper,quick).")
@click.option("--train-frames", default=600, show_default=True)
@click.option("--held-out-frames", default=300, show_default=True)
@click.option("--threads", default=1, show_default=True, help="Torch intra-op threads.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("ablate"), show_default=True)
@click.option(
    "--report",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    multiple=True,
    help="Print the table of these ablate.json files (runs of other seeds, same budget) and exit.",
)
def benchmark(
    seeds: str,
    modes: str,
    steps: int,
    form: str,
    only: str,
    train_frames: int,
    held_out_frames: int,
    threads: int,
    out: Path,
    report: tuple[Path, ...],
) -> None:
    if report:
        print_table(merged([json.loads(path.read_text()) for path in report]))
        return
    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "ablate.json"
    budget = {"form": form, "steps": steps, "train_frames": train_frames, "held_out_frames": held_out_frames}
    record = (
        json.loads(path.read_text()) if path.exists() else {**budget, "seeds": seeds, "results": [], "controls": {}}
    )
    if {key: record[key] for key in budget} != budget:
        raise click.ClickException(
            f"{path} was measured at { ({key: record[key] for key in budget}) }: use another --out"
        )
    record["seeds"] = ",".join(dict.fromkeys(record["seeds"].split(",") + seeds.split(",")))
    done = {(r["seed"], r["mode"], r["row"]) for r in record["results"]}
    wanted = set(only.split(",")) - {""}
    stores = {}
    for seed in map(int, seeds.split(",")):
        stores[seed] = make_store(out / f"seed_{seed}", seed, train_frames, held_out_frames)
        record["controls"].setdefault(str(seed), controls(stores[seed], HELD_OUT))
        path.write_text(json.dumps(record, indent=1))
    names = list(dict.fromkeys(row for mode in modes.split(",") for row, _, _ in rows(form, mode)))
    for row in (name for name in names if not wanted or name in wanted):
        for mode in modes.split(","):
            settings = {name: (recipe, flags) for name, recipe, flags in rows(form, mode)}
            if row not in settings:
                continue
            recipe, flags = settings[row]
            for seed, url in stores.items():
                if (seed, mode, row) in done:
                    continue
                started = time.perf_counter()
                run = out / f"seed_{seed}" / "runs" / f"{mode}-{row.replace(' ', '_')}"
                curve = learning_curve(url, run, mode, steps, steps, recipe, flags, drives=(("held_out", HELD_OUT),))
                t, r = curve[-1]["held_out_t"], curve[-1]["held_out_r"]
                untrained = (curve[0]["held_out_t"], curve[0]["held_out_r"])
                x = ratios(t, r, record["controls"][str(seed)], untrained)
                record["results"].append(
                    {
                        "seed": seed,
                        "mode": mode,
                        "row": row,
                        "recipe": recipe,
                        "flags": list(flags),
                        "t": t,
                        "r": r,
                        "untrained_t": untrained[0],
                        "untrained_r": untrained[1],
                        **x,
                    }
                )
                path.write_text(json.dumps(record, indent=1))
                shutil.rmtree(run)  # its checkpoints are not needed again: keep the disk
                click.echo(
                    f"seed {seed} {mode} {row}: t {x['t_ratio']:.2f}x, r {x['r_ratio']:.2f}x the baseline, "
                    f"{x['t_vs_alignment']:.2f}x / {x['r_vs_alignment']:.2f}x the alignment, "
                    f"{x['t_vs_untrained']:.2f}x / {x['r_vs_untrained']:.2f}x untrained "
                    f"({time.perf_counter() - started:.0f} s)"
                )
    print_table(record)


if __name__ == "__main__":
    benchmark()
