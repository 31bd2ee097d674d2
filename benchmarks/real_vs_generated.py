"""What separates generated drives from real KITTI scans: map statistics side by side, and the network's gains.

    python benchmarks/real_vs_generated.py [--seed 5] [--checkpoint learn/uns_11.pt] [--png real_vs_generated.png]
        [--sample-args "--sensor kitti"]

Real: KITTI 00 frames 11-40, the adaptation and development frames of `real_kitti.ADAPT` (never the scored ones).
Generated: ``pipe make-sample --frames 90 --seed S`` (plus ``--sample-args``), frames 30-89 (after the slow start).
Per set: the share of pixels by range, the occupancy of each image row, the direction of the normals (|n_z|: 1 on
the ground, 0 on walls), the column-match curve of consecutive frames (the mean `column_matches` score per valid
pixel at each column shift, what the model's alignment picks the turn from), the share of pixels that change
between consecutive frames (occupied in one only, or the range differs by over 5 %) and the forward motion per pair;
with ``--checkpoint``, the network's per-pair error, forward and yaw gains and forward scale on both (on all 90
generated frames).
"""

from __future__ import annotations

import shlex
import tempfile
from pathlib import Path

import click
import numpy as np
import torch
from matplotlib.figure import Figure

from deeplo.evaluate.plots import save_png
from deeplo.io import store
from deeplo.network.alignment import column_matches
from learn import pipe
from real_kitti import ADAPT, real_store, scores

SHIFTS = tuple(range(-12, 13))
RANGE_BINS = np.arange(0.0, 82.5, 2.5)
NZ_BINS = np.linspace(0.0, 1.0, 11)


def map_statistics(url: str, frames: slice = slice(None)) -> dict[str, np.ndarray]:
    """The statistics of the module docstring for frames ``frames`` of ``url:00``."""
    group = store.open_group(url, "00")
    vertex, normal = group["vertex"][frames], group["normal"][frames]
    rho = np.linalg.norm(vertex, axis=1)
    valid = rho > 0
    has_normal = valid & (np.abs(normal).sum(axis=1) > 0)
    ranges = torch.from_numpy(rho)
    matches = (
        column_matches(ranges[:-1], ranges[1:], SHIFTS, 0.02).sum(dim=(2, 3)) / valid[:-1].sum(axis=(1, 2))[:, None]
    )
    relative = np.abs(rho[1:] - rho[:-1]) / np.maximum(rho[:-1], 1e-6)
    either, both = valid[1:] | valid[:-1], valid[1:] & valid[:-1]
    changed = (either & ~both) | (both & (relative > 0.05))
    pose = group["pose"][frames]
    forward = np.einsum("nji,nj->ni", pose[:-1, :3, :3], pose[1:, :3, 3] - pose[:-1, :3, 3])[:, 0]
    return {
        "occupied": valid.mean(),
        "range": np.histogram(rho[valid], RANGE_BINS)[0] / valid.size,
        "rows": valid.mean(axis=(0, 2)),
        "nz": np.histogram(np.abs(normal[:, 2][has_normal]), NZ_BINS)[0] / max(has_normal.sum(), 1),
        "with_normal": has_normal.sum() / max(valid.sum(), 1),
        "match": matches.mean(dim=0).numpy(),
        "changed": changed.sum(axis=(1, 2)).mean() / either.sum(axis=(1, 2)).mean(),
        "forward": forward,
    }


def summary(stats: dict[str, np.ndarray]) -> dict[str, float]:
    """A few numbers per set for the printed table."""
    centres = (RANGE_BINS[1:] + RANGE_BINS[:-1]) / 2
    share = stats["range"] / stats["range"].sum()
    match = stats["match"]
    zero = SHIFTS.index(0)
    return {
        "occupied pixels": stats["occupied"],
        "mean range (m)": float((share * centres).sum()),
        "pixels beyond 40 m": float(share[centres > 40].sum()),
        "pixels within 10 m": float(share[centres < 10].sum()),
        "rows 0-7 occupied": float(stats["rows"][:8].mean()),
        "rows 44-51 occupied": float(stats["rows"][-8:].mean()),
        "normals |n_z|>0.9 (ground)": float(stats["nz"][-1]),
        "normals |n_z|<0.2 (walls)": float(stats["nz"][:2].sum()),
        "valid pixels with a normal": float(stats["with_normal"]),
        "column match at shift 0": float(match[zero]),
        "match at +-2 / at 0": float((match[zero - 2] + match[zero + 2]) / 2 / match[zero]),
        "match at +-8 / at 0": float((match[zero - 8] + match[zero + 8]) / 2 / match[zero]),
        "pixels changed per pair": float(stats["changed"]),
        "forward motion per pair (m)": float(stats["forward"].mean()),
    }


def plot(path: Path, sets: dict[str, dict[str, np.ndarray]]) -> Path:
    figure = Figure(figsize=(15, 8))
    axes = figure.subplots(2, 3).ravel()
    centres = (RANGE_BINS[1:] + RANGE_BINS[:-1]) / 2
    for name, stats in sets.items():
        axes[0].plot(centres, stats["range"], "o-", ms=3, label=name)
        axes[1].plot(stats["rows"], np.arange(len(stats["rows"])), "o-", ms=3, label=name)
        axes[2].plot((NZ_BINS[1:] + NZ_BINS[:-1]) / 2, stats["nz"], "o-", ms=3, label=name)
        axes[3].plot(np.array(SHIFTS) * 0.5, stats["match"], "o-", ms=3, label=name)
        axes[4].hist(stats["forward"], bins=np.arange(0, 1.6, 0.05), alpha=0.5, density=True, label=name)
    axes[5].bar(list(sets), [stats["changed"] for stats in sets.values()])
    axes[0].set(xlabel="range (m)", ylabel="share of all pixels", title="range histogram")
    axes[1].set(xlabel="occupied share", ylabel="image row (0: top, +2 deg)", title="occupancy per row")
    axes[1].invert_yaxis()
    axes[2].set(xlabel="|n_z| (1: ground, 0: wall)", ylabel="share of normals", title="normal directions")
    axes[3].set(
        xlabel="column shift (deg)", ylabel="mean match per valid pixel", title="column-match curve, consecutive frames"
    )
    axes[4].set(xlabel="forward motion per pair (m)", ylabel="density", title="speed profile")
    axes[5].set(ylabel="share of pixels", title="pixels changed between consecutive frames")
    for a in axes[:5]:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    figure.suptitle("real KITTI 00 frames 11-40 against generated drives")
    figure.tight_layout()
    return save_png(figure, path)


@click.command()
@click.option("--seed", "seeds", default="5", show_default=True, help="Generated drive seeds (comma-separated).")
@click.option(
    "--sample-args",
    "sample_args",
    multiple=True,
    metavar="ARGS",
    help="make-sample options of one more generated set, e.g. '--sensor kitti' (repeatable).",
)
@click.option("--checkpoint", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option(
    "--png",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("real_vs_generated.png"),
    show_default=True,
)
@click.option("--threads", default=2, show_default=True)
def benchmark(seeds: str, sample_args: tuple[str, ...], checkpoint: Path | None, png: Path, threads: int) -> None:
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        urls = {"real 11-40": (real_store(work, "real", ADAPT), slice(None))}
        for seed in seeds.split(","):
            for extra in ("", *sample_args):
                name = f"generated seed {seed} {extra}".strip()
                folder = work / name.replace(" ", "_")
                pipe(
                    "make-sample",
                    "--out",
                    folder,
                    "--frames",
                    90,
                    "--held-out-frames",
                    0,
                    "--robotcar-length",
                    0,
                    "--held-out-robotcar-length",
                    0,
                    "--seed",
                    seed,
                    *shlex.split(extra),
                )
                url = str(folder / "kitti.zarr")
                pipe("ingest-kitti", "--root", folder / "kitti", "--sequences", "00", "--out", url, "--dask-workers", 1)
                urls[name] = (url, slice(30, 90))
        sets = {name: map_statistics(url, frames) for name, (url, frames) in urls.items()}
        table = {name: summary(stats) for name, stats in sets.items()}
        if checkpoint is not None:
            for name, (url, _) in urls.items():  # generated: all 90 frames, the slow start included
                t, r, forward, yaw, scale = scores(url, checkpoint)
                table[name] |= {
                    "network t err (m)": t,
                    "network r err (deg)": r,
                    "network forward gain": forward,
                    "network yaw gain": yaw,
                    "network forward scale": scale,
                }
    names = list(table)
    click.echo(f"{'statistic':30s}" + "".join(f"{name:>34s}" for name in names))
    for key in table[names[0]]:
        click.echo(f"{key:30s}" + "".join(f"{table[name].get(key, np.nan):34.3f}" for name in names))
    click.echo("rows (every 4th, top first):")
    for name, stats in sets.items():
        click.echo(f"  {name:34s} " + " ".join(f"{v:.2f}" for v in stats["rows"][::4]))
    click.echo(f"plot: {plot(png, sets)}")


if __name__ == "__main__":
    benchmark()
