"""`pipe make-sample`: synthetic data in the native KITTI (and RobotCar) formats."""

from __future__ import annotations

from pathlib import Path

import click

from deeplo.synth.sample import HELD_OUT_TRAVERSAL, SENSOR_NAMES, make_sample
from pipelines import errors, options


@click.command("make-sample", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--out", type=click.Path(file_okay=False, path_type=Path), help="Output folder. Default: catalog sample.out."
)
@click.option(
    "--frames", type=click.IntRange(min=2), help="Scans in the training sequence. Default: catalog sample.kitti_frames."
)
@click.option(
    "--held-out-frames",
    type=click.IntRange(min=0),
    help="Scans in the held-out sequence 01 (0: none). Default: half of --frames.",
)
@click.option(
    "--robotcar-length",
    type=click.FloatRange(min=0),
    help="Metres of driving in the RobotCar-format traversal (0: none). Default: catalog sample.robotcar_length_m.",
)
@click.option(
    "--held-out-robotcar-length",
    type=click.FloatRange(min=0),
    help=f"Metres of driving in the held-out RobotCar-format traversal {HELD_OUT_TRAVERSAL} (0: none). Default: "
    "--robotcar-length.",
)
@click.option(
    "--seed", type=int, help="Random seed; the same seed writes the same bytes. Default: catalog sample.seed."
)
@click.option(
    "--sensor",
    type=click.Choice(SENSOR_NAMES),
    default="ideal",
    show_default=True,
    help="KITTI-format scans: ideal (an instantaneous sweep) or kitti (KITTI's beam offset, a 0.1 s sweep, few "
    "grazing returns).",
)
@click.pass_context
@errors.one_line_errors
def command(
    ctx: click.Context,
    out: Path | None,
    frames: int | None,
    held_out_frames: int | None,
    robotcar_length: float | None,
    held_out_robotcar_length: float | None,
    seed: int | None,
    sensor: str,
) -> None:
    """Write synthetic streets in KITTI format, DIR/kitti/{sequences,poses} (00 to train, 01 held out), and
    in RobotCar format, DIR/robotcar/<datetime>/ (lms_front scans, gps/ins.csv, vo/vo.csv): 2014-05-14-13-50-20
    and the held-out 2014-06-25-16-22-15."""
    section = options.catalog(ctx)["sample"]
    frames = frames or section["kitti_frames"]
    robotcar_length = section["robotcar_length_m"] if robotcar_length is None else robotcar_length
    make_sample(
        out or Path(section["out"]),
        frames,
        frames // 2 if held_out_frames is None else held_out_frames,
        robotcar_length,
        robotcar_length if held_out_robotcar_length is None else held_out_robotcar_length,
        section["seed"] if seed is None else seed,
        sensor,
        notice=click.echo,
    )
