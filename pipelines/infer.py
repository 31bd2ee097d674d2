"""`pipe infer`: trajectories of store groups from a trained DeepLO (or a baseline), as KITTI, TUM and .npy files."""

from __future__ import annotations

from pathlib import Path

import click

from deeplo.config.choices import BASELINES
from deeplo.runtime.errors import one_line
from pipelines import options
from pipelines.threads import threads_option


@click.command("infer", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False, path_type=Path),
    callback=options.checkpoint_option,
    help="Trained model (RUN_DIR/last.pt, or best.pt of a run with validation groups); 'default': the checkpoint "
    "shipped with the package.",
)
@click.option(
    "--baseline",
    type=click.Choice(BASELINES),
    help="Instead of a model: a reference (stereo-vo: vo/vo.csv; kiss-icp: the kiss extra; alignment: quick's).",
)
@options.data_options
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    callback=options.outside_stores,
    help="Output folder (never inside a store).",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True, help="Pairs per forward pass.")
@options.device_option("the network")
@click.option(
    "--loader-workers",
    "workers",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Threads reading the pairs ahead of the network (0: each batch when it is needed).",
)
@options.mirror_average_option
@click.option(
    "--allow-other-maps",
    is_flag=True,
    help="Run a checkpoint on maps of other projection or normal parameters than it was trained on (e.g. KITTI -> "
    "Oxford).",
)
@click.option(
    "--root",
    "raw_root",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    help="Baselines on raw data read ROOT/<group>/, not the source the store records.",
)
@click.option(
    "--refine",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Test-time refinement: at most this many Gauss-Newton iterations a pair from the predicted motion (0: none).",
)
@options.storage_options
@threads_option
def command(
    checkpoint: Path | None,
    baseline: str | None,
    data: str,
    sequences: str | None,
    out: Path,
    batch_size: int,
    device: str,
    workers: int,
    mirror_average: bool | None,
    allow_other_maps: bool,
    raw_root: Path | None,
    refine: int,
) -> None:
    """Predict each consecutive pair's motion, chain them (first frame = identity), write DIR/<seq>.txt/.frames.txt/.tum/.npy.

    <seq>.txt is KITTI format, 12 numbers a line (evo and the devkit read it as it is); <seq>.frames.txt
    holds the frame number of each line. KITTI groups are written in camera-0 coordinates (the store's
    velo_to_cam), others in the sensor frame; the .npy holds sensor-frame poses. Frames a baseline has
    no pose for (stereo-vo outside the VO's time range) are left out of the .txt, .frames.txt and .tum files.
    """  # noqa: E501 - docs/cli.md prints this help line by line, as it is
    if (checkpoint is None) == (baseline is None):
        raise click.UsageError("give exactly one of --checkpoint and --baseline")
    from deeplo.odometry.infer import infer_groups

    url, groups = options.data_groups(data, sequences)
    try:
        infer_groups(
            url,
            groups,
            out,
            checkpoint,
            baseline,
            batch_size,
            device,
            workers,
            allow_other_maps,
            raw_root,
            mirror_average,
            refine,
            notice=click.echo,
        )
    except (KeyError, ValueError, RuntimeError, OSError) as error:
        raise click.ClickException(one_line(error)) from None
