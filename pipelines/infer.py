"""`pipe infer`: trajectories of store groups from a trained DeepLO (or a baseline), as KITTI, TUM and .npy files."""

from __future__ import annotations

from pathlib import Path

import click

from deeplo.config import BASELINES
from pipelines import common


def infer_groups(
    data: str,
    groups: list[str],
    out: Path,
    checkpoint: Path | None = None,
    baseline: str | None = None,
    batch_size: int = 8,
    device: str = "auto",
    workers: int = 0,
    allow_other_maps: bool = False,
    raw_root: Path | None = None,
    mirror_average: bool | None = None,
    refine: int = 0,
) -> dict[str, float | None]:
    """Write ``out/<group>.{txt,frames.txt,tum,npy}`` for each group, from ``checkpoint`` or ``baseline``.

    A group whose maps have other projection or normal parameters than the checkpoint's
    training data is refused (before anything is written) unless ``allow_other_maps``.
    A baseline that reads raw data reads ``raw_root/<group>/`` when given, else the source the store records.
    ``mirror_average``: see `deeplo.train.build_model` (None: as the checkpoint was trained).
    ``refine`` > 0: each pair's motion (the network's or the baseline's) is refined by test-time refinement of at most
    that many Gauss-Newton iterations on the pair's own maps (`deeplo.infer.refine_motions`).
    Returns the network's frames/s per group (None for a baseline).
    """
    import numpy as np
    from tqdm import tqdm

    from deeplo.baselines import run_baseline
    from deeplo.geometry import relative
    from deeplo.infer import check_group, predict_motions, refine_motions, resolve_device
    from deeplo.refine import RefineParams
    from deeplo.train import build_model, load_checkpoint
    from deeplo.trajectories import chain, group_poses, write_trajectory

    if (checkpoint is None) == (baseline is None):
        raise ValueError("give exactly one of a checkpoint and a baseline")
    if checkpoint is not None:
        trained = load_checkpoint(checkpoint)
        if not allow_other_maps:
            for name in groups:
                check_group(trained, checkpoint, data, name)
        torch_device = resolve_device(device)
        model = build_model(trained, mirror_average).to(torch_device)
    speeds: dict[str, float | None] = {}
    for name in groups:
        group = group_poses(data, name)
        slow = checkpoint is not None or baseline == "kiss-icp"  # the others take no time to show
        with tqdm(total=len(group) - (checkpoint is not None), unit="frame", desc=f"infer {name}", leave=False,
                  disable=not slow) as bar:
            if checkpoint is not None:
                prediction = predict_motions(model, data, name, batch_size, torch_device, workers, progress=bar.update)
                poses, speeds[name] = chain(prediction.motions), prediction.frames_per_second
                how = f"{prediction.frames_per_second:.1f} frames/s on {torch_device}"
            else:
                source = None if raw_root is None else raw_root / name
                poses, speeds[name], how = run_baseline(baseline, group, source, progress=bar.update), None, baseline
                missing = int((~np.isfinite(poses).all(axis=(1, 2))).sum())
                how += f"; {missing} frames outside its data, left out" if missing else ""
        if refine:
            if not np.isfinite(poses).all():
                raise ValueError(f"{data}:{name}: refining needs a pose of every frame ({how})")
            with tqdm(total=len(poses) - 1, unit="pair", desc=f"refine {name}", leave=False) as bar:
                motions = refine_motions(data, name, relative(poses[:-1], poses[1:]), RefineParams(iterations=refine),
                                         progress=bar.update)
            poses, how = poses[0] @ chain(motions), f"{how}; refined, at most {refine} iterations a pair"
        paths = write_trajectory(out, group, poses)
        others = ", ".join(path.name for kind, path in paths.items() if kind != "txt")
        click.echo(f"infer: {name}: {len(group)} frames ({how}) -> {paths['txt']} (+ {others})")
    return speeds


@click.command("infer")
@click.option("--checkpoint", type=click.Path(dir_okay=False, path_type=Path), callback=common.checkpoint_option,
              help="Trained model (RUN_DIR/last.pt, or best.pt of a run with validation groups); 'default': the checkpoint "
                   "shipped with the package.")
@click.option("--baseline", type=click.Choice(BASELINES),
              help="Instead of a model: a reference trajectory (stereo-vo: RobotCar's vo/vo.csv; kiss-icp needs the kiss extra).")
@common.data_options
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Output folder.")
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True, help="Pairs per forward pass.")
@click.option("--device", default="auto", show_default=True, help="auto (CUDA when present), cpu, cuda, cuda:1, ...")
@click.option("--workers", type=click.IntRange(min=0), default=0, show_default=True, help="DataLoader worker processes.")
@common.mirror_average_option
@click.option("--allow-other-maps", is_flag=True,
              help="Run a checkpoint on maps of other projection or normal parameters than it was trained on (e.g. KITTI -> Oxford).")
@click.option("--raw-root", type=click.Path(file_okay=False, exists=True, path_type=Path),
              help="Baselines on raw data read ROOT/<group>/ instead of the source path the store records "
                   "(ROOT: the RobotCar folder of traversals, or KITTI's dataset/sequences).")
@click.option("--refine", type=click.IntRange(min=0), default=0, show_default=True,
              help="Test-time refinement: at most this many Gauss-Newton iterations per pair on its own maps, starting "
                   "from the network's (or the baseline's) motion (0: none).")
@common.storage_options
def command(checkpoint: Path | None, baseline: str | None, data: str, sequences: str | None, out: Path, batch_size: int,
            device: str, workers: int, mirror_average: bool | None, allow_other_maps: bool, raw_root: Path | None,
            refine: int) -> None:
    """Predict each consecutive pair's motion, chain them (first frame = identity), write DIR/<seq>.txt/.frames.txt/.tum/.npy.

    <seq>.txt is KITTI format, 12 numbers a line (evo and the devkit read it as it is); <seq>.frames.txt
    holds the frame number of each line. KITTI groups are written in camera-0 coordinates (the store's
    velo_to_cam), others in the sensor frame; the .npy holds sensor-frame poses. Frames a baseline has
    no pose for (stereo-vo outside the VO's time range) are left out of the .txt, .frames.txt and .tum files.
    """
    if (checkpoint is None) == (baseline is None):
        raise click.UsageError("give exactly one of --checkpoint and --baseline")
    url, groups = common.data_groups(data, sequences)
    try:
        infer_groups(url, groups, out, checkpoint, baseline, batch_size, device, workers, allow_other_maps, raw_root,
                     mirror_average, refine)
    except (KeyError, ValueError, RuntimeError, OSError) as error:
        raise click.ClickException(common.one_line(error)) from None
