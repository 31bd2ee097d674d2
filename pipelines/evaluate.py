"""`pipe evaluate`: predicted trajectories against ground truth: Table I (`deeplo.evaluate.methods`, the default) or,
with ``--protocol oxford``, Table II and Fig. 7 (`deeplo.evaluate.traversals`); numbers (JSON) and PNG plots."""

from __future__ import annotations

from pathlib import Path

import click

from deeplo.config.choices import ALIGNMENTS
from deeplo.runtime.errors import one_line
from pipelines import options


@click.command("evaluate", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--protocol",
    type=click.Choice(["kitti", "oxford"]),
    default="kitti",
    show_default=True,
    help="kitti: the devkit metric, ATE and RPE (Table I); oxford: rpg's ATE and relative errors (Table II).",
)
@click.option(
    "--pred",
    "preds",
    type=click.Path(exists=True, path_type=Path),
    multiple=True,
    required=True,
    help="Predictions: a folder of <seq>.txt (kitti) / <seq>.tum (oxford), or (oxford) one TUM file; "
    "repeat for several methods.",
)
@click.option(
    "--method", "methods", multiple=True, help="Name of each --pred, in order. Default: the folder or file name."
)
@click.option(
    "--data",
    "gt",
    required=True,
    metavar="GT[:SEQ,...]",
    help="Ground truth: a store, a KITTI poses folder or (oxford) a TUM file or folder. GT:09,10 means --sequences "
    "09,10.",
)
@click.option(
    "--sequences",
    metavar="SEQ[,SEQ...]",
    help="Sequences (store groups), e.g. 09,10. Default: every group of a --data store; oxford with a TUM file: its "
    "name.",
)
@click.option(
    "--align",
    "alignment",
    type=click.Choice(ALIGNMENTS),
    default="se3",
    show_default=True,
    help="Alignment of each prediction before the metrics (sim3: kitti-odom-eval's 7dof; posyaw: oxford only).",
)
@click.option(
    "--rpe-delta",
    type=click.FloatRange(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="kitti: path distance (m) of the RPE over distances.",
)
@click.option(
    "--align-frames",
    type=int,
    default=-1,
    show_default=True,
    help="oxford: the number of first poses the alignment uses (-1: all).",
)
@click.option(
    "--max-time-diff",
    type=click.FloatRange(min=0, min_open=True),
    default=0.02,
    show_default=True,
    help="oxford: the largest stamp difference (s) of an estimate and its ground truth.",
)
@click.option(
    "--time-offset", type=float, default=0.0, show_default=True, help="oxford: added to the ground-truth stamps (s)."
)
@click.option(
    "--distances",
    help="oxford: sub-trajectory lengths in metres, e.g. 100,200,400. "
    "Default: 10, 20, 30, 40 and 50 % of each traversal's ground-truth length.",
)
@click.option(
    "--allow-partial",
    is_flag=True,
    help="kitti: score a prediction on the frames it shares with the ground truth (default: refused).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Output folder (never inside a store). Default: <first --pred>/evaluation.",
)
@options.storage_options
@click.pass_context
def command(
    ctx: click.Context,
    protocol: str,
    preds: tuple[Path, ...],
    methods: tuple[str, ...],
    gt: str,
    sequences: str | None,
    alignment: str,
    rpe_delta: float,
    align_frames: int,
    max_time_diff: float,
    time_offset: float,
    distances: str | None,
    allow_partial: bool,
    out: Path | None,
) -> None:
    """Score trajectories: Table I (KITTI devkit metric, ATE, RPE) or Table II and Fig. 7 (the tutorial's metrics);
    JSON and plots."""
    names = _method_names(preds, methods)
    out = options.outside_stores(ctx, None, out or (preds[0] if preds[0].is_dir() else preds[0].parent) / "evaluation")
    predictions = dict(zip(names, preds, strict=True))
    gt, groups = _ground_truth(protocol, gt, sequences, preds, alignment)
    lengths = _distances(distances) if protocol == "oxford" else None
    _check_replaceable(out)
    from deeplo.evaluate.methods import evaluate_methods
    from deeplo.evaluate.traversals import evaluate_traversals
    from deeplo.runtime import atomic

    try:
        with atomic.replaced_folder(out) as folder:  # the tables, numbers and plots of one evaluation together
            if protocol == "kitti":
                evaluate_methods(predictions, gt, groups, folder, alignment, rpe_delta, allow_partial)
            else:
                evaluate_traversals(
                    predictions,
                    gt,
                    groups,
                    folder,
                    _traversal_types(ctx),
                    alignment,
                    align_frames,
                    max_time_diff,
                    time_offset,
                    lengths,
                )
        tables = ("table.md", "ate_rpe.md") if protocol == "kitti" else ("table.md",)
        click.echo("\n".join((out / name).read_text() for name in tables))
    except (OSError, KeyError, ValueError) as error:
        raise click.ClickException(one_line(error)) from None
    click.echo(f"evaluate: tables, metrics.json and plots in {out}")


def _method_names(preds: tuple[Path, ...], methods: tuple[str, ...]) -> list[str]:
    """The name of each --pred: its --method, else its folder or file name; they must be as many and differ."""
    if methods and len(methods) != len(preds):
        raise click.BadParameter(f"{len(methods)} --method names for {len(preds)} --pred paths", param_hint="--method")
    names = list(methods) or [p.resolve().stem if p.is_file() else p.resolve().name for p in preds]
    if len(set(names)) != len(names):
        raise click.BadParameter(
            f"method names must differ, got {names}; name them with --method", param_hint="--method"
        )
    return names


def _ground_truth(
    protocol: str, gt: str, sequences: str | None, preds: tuple[Path, ...], alignment: str
) -> tuple[str, list[str]]:
    """The ground truth and its sequences from ``--data`` and ``--sequences`` (oxford: a TUM file is one sequence, of
    its own name); predictions or an alignment the protocol does not take are refused."""
    if protocol == "kitti":
        if alignment == "posyaw" or any(p.is_file() for p in preds):
            raise click.UsageError(
                "the kitti protocol reads --pred folders of <seq>.txt and aligns none, se3 or sim3; "
                "TUM files and posyaw go with --protocol oxford"
            )
        return options.data_groups(gt, sequences, stores_only=False)
    named = sequences is not None or options.split_data(gt)[1] is not None
    gt, groups = (
        (gt, [Path(gt).stem])
        if not named and Path(gt).is_file()
        else options.data_groups(gt, sequences, stores_only=False)
    )
    if len(groups) > 1 and any(p.is_file() for p in preds):
        raise click.UsageError("give one sequence (--sequences) when a --pred is a file")
    return gt, groups


def _check_replaceable(out: Path) -> None:
    """Refuse an ``--out`` folder that holds something other than an evaluation (the evaluation replaces it whole)."""
    if out.is_dir() and any(out.iterdir()) and not (out / "metrics.json").is_file():
        raise click.ClickException(
            f"{out}: a non-empty folder that is no evaluation (no metrics.json); the evaluation "
            "replaces its --out folder whole: give a new, empty or evaluation folder"
        )


def _distances(text: str | None) -> list[float] | None:
    """``--distances`` as positive metres (None: the default percentages)."""
    if text is None:
        return None
    try:
        lengths = [float(part) for part in options.parse_names(text)]
    except ValueError:
        raise click.BadParameter(
            f"{text!r} is not a comma-separated list of metres", param_hint="--distances"
        ) from None
    if not all(length > 0 for length in lengths):
        raise click.BadParameter("sub-trajectory lengths must be positive", param_hint="--distances")
    return lengths


def _traversal_types(ctx: click.Context) -> dict[str, str]:
    """The catalog's Oxford traversal types, where a catalog is found (stores record their own)."""
    try:
        return options.catalog(ctx).get("oxford", {}).get("types", {})
    except click.ClickException:
        return {}
