"""The alignment's turn against the true yaw, its forward step against the true one, and its time: the plain far match and
the one moved by the forward step.

    python benchmarks/alignment.py --data out/oxford.zarr:2014-05-14-13-50-20 [--data out/kitti.zarr:00 --skip 2]

For every pair of each group (frames ``skip`` apart), the whole-column turn that ``align`` takes out before the
network, chosen as the recipe chooses it (``--recipe``, default ``quick``: pixels beyond ``align_far``, cos^2
of azimuth) by `best_shifts` (the far match) and by `best_moved_shifts` (the far points first moved by each
forward step up to +-``align_motion``, turns up to +-``align_columns``: `best_motion`). Prints the slope of each turn on
the true yaw (1: unbiased), the mean absolute difference (deg), the rounding floor (the true yaw rounded to whole
columns) and the milliseconds a batch of 8 pairs takes on this machine's torch threads; for the moved match also
the ratio of its steps' sum to the true forward motion's and their RMS error (m).
"""

from __future__ import annotations

import time

import click
import numpy as np
import torch

from deeplo.catalog import load_built_in_catalog
from deeplo.config import ModelConfig
from deeplo.data import FramePairs
from deeplo.geometry import euler_from_pose
from deeplo.model import DeepLO, best_motion, best_shifts

BATCH = 8


def motions(data: FramePairs, choose) -> tuple[np.ndarray, np.ndarray, float]:
    """(N,) the turn (deg) and (N,) the forward step (m) ``choose(frame_t, frame_t1)`` gives each pair, and its
    milliseconds a batch."""
    shifts, steps, seconds = [], [], 0.0
    for start in range(0, len(data), BATCH):
        batch = data.batch(list(range(start, min(start + BATCH, len(data)))))
        began = time.perf_counter()
        shift, step = choose(batch["frame_t"], batch["frame_t1"])
        seconds += time.perf_counter() - began
        shifts.append(shift.numpy())
        steps.append(step.numpy())
    width = batch["frame_t"].shape[-1]
    return np.concatenate(shifts) * 360.0 / width, np.concatenate(steps), 1e3 * seconds / -(-len(data) // BATCH)


@click.command()
@click.option("--data", "groups", multiple=True, required=True, metavar="STORE:GROUP", help="A group's pairs (repeatable).")
@click.option("--skip", default=1, show_default=True, help="Frames between the two of a pair.")
@click.option("--recipe", default="quick", show_default=True, help="The recipe whose alignment settings to use.")
@click.option("--threads", default=2, show_default=True)
def benchmark(groups: tuple[str, ...], skip: int, recipe: str, threads: int) -> None:
    torch.set_num_threads(threads)
    values = load_built_in_catalog()["recipes"][recipe]
    config = ModelConfig(**{key: value for key, value in values.items() if key in ModelConfig.__dataclass_fields__})
    network = DeepLO(config)
    plain = network.shifts

    def far_match(frame_t: torch.Tensor, frame_t1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shift = best_shifts(frame_t[:, :3].norm(dim=1), frame_t1[:, :3].norm(dim=1), plain, config.match_tolerance, config.align_far)
        return shift, torch.full(shift.shape, float("nan"))

    def moved(frame_t: torch.Tensor, frame_t1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return best_motion(frame_t[:, :3], frame_t1[:, :3], network.turns, config.match_tolerance,
                           config.align_far, network.steps)

    click.echo(f"recipe {recipe}: align_far {config.align_far} m, align_motion +-{config.align_motion} m, "
               f"turns +-{len(network.turns) // 2} columns (far match +-{len(plain) // 2}); {threads} threads")
    click.echo(f"{'group':44s} {'pairs':>5s} {'mean|yaw|':>9s} {'rounding':>8s}   {'far match: gain / err / ms':>27s}   "
               f"{'moved: gain / err / ms':>23s}   {'step: sum ratio / rms':>21s}")
    for spec in groups:
        url, group = spec.rsplit(":", 1)
        data = FramePairs([(url, group)], skips=(skip,))
        yaw = np.degrees(euler_from_pose(data.poses.astype(np.float64))[:, 2])
        forward = data.poses[:, 0, 3].astype(np.float64)
        column = 360.0 / data.projection.width
        cells = []
        for choose in (far_match, moved):
            turn, step, ms = motions(data, choose)
            cells.append(f"{np.polyfit(yaw, turn, 1)[0]:.3f} / {np.abs(turn - yaw).mean():.3f} / {ms:4.0f}")
        cells.append(f"{step.sum() / forward.sum():.4f} / {np.sqrt(np.mean((step - forward) ** 2)):.3f}")
        rounding = np.abs(np.round(yaw / column) * column - yaw).mean()
        click.echo(f"{spec[-44:]:44s} {len(yaw):5d} {np.abs(yaw).mean():9.3f} {rounding:8.3f}   {cells[0]:>27s}   {cells[1]:>23s}   {cells[2]:>21s}")


if __name__ == "__main__":
    benchmark()
