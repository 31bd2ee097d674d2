"""The alignment's turn against the true yaw, its forward step against the true one, its roll and pitch against the true
ones, and its time: the plain far match, the one moved by the forward step, and the levelling.

    python benchmarks/alignment.py --data out/oxford.zarr:2014-05-14-13-50-20 [--data out/kitti.zarr:00 --skip 2]

For every pair of each group (frames ``skip`` apart), the whole-column turn that ``align`` takes out before the
network, chosen as the recipe chooses it (``--recipe``, default ``quick``: pixels beyond ``align_far``, cos^2
of azimuth) by `best_shifts` (the far match) and by `best_motion` (the far points first moved by each
forward step up to +-``align_motion``, turns up to +-``align_columns``: `best_motion`). Prints the slope of each turn on
the true yaw (1: unbiased), the mean absolute difference (deg), the rounding floor (the true yaw rounded to whole
columns) and the milliseconds a batch of 8 pairs takes on this machine's torch threads; for the moved match also
the ratio of its steps' sum to the true forward motion's and their RMS error (m). With ``align_level`` (the ground
planes of `deeplo.geometry.ground`): the RMS of the true roll and pitch (deg) and of the levelled alignment's error in
them, and the milliseconds the whole alignment takes a batch.
"""

from __future__ import annotations

import time

import click
import numpy as np
import torch

from deeplo.geometry.rotations import matrix_to_euler
from deeplo.geometry.se3 import euler_from_pose
from deeplo.io.catalog import recipe_model_config
from deeplo.network.alignment import alignment, best_motion, best_shifts
from deeplo.network.model import DeepLO
from deeplo.training.data import FramePairs

BATCH = 8


def motions(data: FramePairs, choose) -> tuple[list[np.ndarray], float]:
    """The arrays ``choose(frame_t, frame_t1)`` gives each batch of pairs, joined over the pairs, and its milliseconds a
    batch."""
    parts, seconds = [], 0.0
    for start in range(0, len(data), BATCH):
        batch = data.batch(list(range(start, min(start + BATCH, len(data)))))
        began = time.perf_counter()
        parts.append([value.numpy() for value in choose(batch["frame_t"], batch["frame_t1"])])
        seconds += time.perf_counter() - began
    return [np.concatenate(column) for column in zip(*parts, strict=True)], 1e3 * seconds / -(-len(data) // BATCH)


def rms(values: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(values), axis=0))


@click.command()
@click.option(
    "--data", "groups", multiple=True, required=True, metavar="STORE:GROUP", help="A group's pairs (repeatable)."
)
@click.option("--skip", default=1, show_default=True, help="Frames between the two of a pair.")
@click.option("--recipe", default="quick", show_default=True, help="The recipe whose alignment settings to use.")
@click.option("--threads", default=2, show_default=True)
def benchmark(groups: tuple[str, ...], skip: int, recipe: str, threads: int) -> None:
    torch.set_num_threads(threads)
    config = recipe_model_config(recipe)
    network = DeepLO(config)
    plain = network.shifts

    def far_match(frame_t: torch.Tensor, frame_t1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shift = best_shifts(
            frame_t[:, :3].norm(dim=1), frame_t1[:, :3].norm(dim=1), plain, config.match_tolerance, config.align_far
        )
        return shift, torch.full(shift.shape, float("nan"))

    def moved(frame_t: torch.Tensor, frame_t1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return best_motion(frame_t, frame_t1, network.turns, config.match_tolerance, config.align_far, network.steps)

    def levelled(frame_t: torch.Tensor, frame_t1: torch.Tensor) -> tuple[torch.Tensor]:
        return (matrix_to_euler(alignment(frame_t, frame_t1, config)[1].double())[:, :2],)

    click.echo(
        f"recipe {recipe}: align_far {config.align_far} m, align_motion +-{config.align_motion} m, "
        f"turns +-{len(network.turns) // 2} columns (far match +-{len(plain) // 2}); {threads} threads"
    )
    click.echo(
        f"{'group':44s} {'pairs':>5s} {'mean|yaw|':>9s} {'rounding':>8s}   {'far match: gain / err / ms':>27s}   "
        f"{'moved: gain / err / ms':>23s}   {'step: sum ratio / rms':>21s}"
        + (f"   {'roll, pitch rms: true / err':>27s}   {'all ms':>6s}" if config.align_level else "")
    )
    for spec in groups:
        url, group = spec.rsplit(":", 1)
        data = FramePairs([(url, group)], skips=(skip,))
        poses = data.poses.astype(np.float64)
        roll_pitch, yaw = np.hsplit(np.degrees(euler_from_pose(poses)), [2])
        yaw, forward = yaw[:, 0], poses[:, 0, 3]
        column = 360.0 / data.projection.width
        cells = []
        for choose in (far_match, moved):
            (turn, step), ms = motions(data, choose)
            cells.append(
                f"{np.polyfit(yaw, turn * column, 1)[0]:.3f} / {np.abs(turn * column - yaw).mean():.3f} / {ms:4.0f}"
            )
        cells.append(f"{step.sum() / forward.sum():.4f} / {rms(step - forward):.3f}")
        if config.align_level:
            (tilt,), ms = motions(data, levelled)
            true, error = rms(roll_pitch), rms(np.degrees(tilt) - roll_pitch)
            cells += [f"{true[0]:.3f}, {true[1]:.3f} / {error[0]:.3f}, {error[1]:.3f}", f"{ms:4.0f}"]
        rounding = np.abs(np.round(yaw / column) * column - yaw).mean()
        click.echo(
            f"{spec[-44:]:44s} {len(yaw):5d} {np.abs(yaw).mean():9.3f} {rounding:8.3f}   {cells[0]:>27s}   "
            f"{cells[1]:>23s}   {cells[2]:>21s}"
            + "".join(f"   {cell:>{width}s}" for cell, width in zip(cells[3:], (27, 6), strict=False))
        )


if __name__ == "__main__":
    benchmark()
