"""`pipe demo`: every stage once, on generated data, on CPU; ends with DIR/report.md.

The steps (each the function behind a `pipe` command, called in-process; `pipelines.report` writes the report):

1. ``make-sample``: KITTI-format sequences 00 (train) and 01 (held out, another seed), RobotCar-format
   traversals 2014-05-14-13-50-20 (train) and 2014-06-25-16-22-15 (held out, another seed);
2. ``ingest-kitti`` and ``build-oxford-submaps``: the Zarr stores;
3. ``train`` with the catalog's ``quick`` recipe, side by side: supervised and unsupervised on KITTI 00, without
   validation (nothing is chosen on held-out data, and the unsupervised run sees no ground truth);
   then each fine-tuned on the training traversal's submaps (``init_from``): DeepLO-S supervised on
   its INS poses, DeepLO-U unsupervised;
4. ``infer``: both KITTI models, their controls and the baselines on 01; StereoVO, DeepLO-S, DeepLO-U, their controls
   and the baselines on the held-out traversal, each start also with test-time refinement. The controls: the same
   network untrained (``max_steps=0``: as initialised, with the same alignment) and the alignment alone (no network);
   the baselines: identity, constant velocity and KISS-ICP when installed;
5. ``evaluate``: Table I with ATE / RPE on 01; Table II and Fig. 7 (the tutorial's metrics) on the traversal;
6. figures: ``show`` (Fig. 2), ``loss-landscape`` (Fig. 5), ``map`` (Fig. 1);
7. ``report.md``: every number and figure, with links, and whether each DeepLO model is ahead of its controls and the
   baselines.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import click

from deeplo.config.choices import DEFAULT_RANGE, DEFAULT_STEP
from deeplo.config.training import TrainConfig
from deeplo.runtime.names import slug
from deeplo.runtime.processes import side_by_side
from deeplo.synth.sample import HELD_OUT_SEQUENCE, HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL, TRAIN_SEQUENCE, make_sample
from pipelines import figures, options
from pipelines.build_oxford_submaps import build_submaps
from pipelines.demo_outputs import SIZES, DemoOutputs
from pipelines.ingest_kitti import ingest_kitti
from pipelines.report import Report
from pipelines.threads import threads_option
from pipelines.train import config_values, recipe_values

RECIPE = "quick"
REFINE = 10  # test-time refinement of the Oxford models' motions: Gauss-Newton iterations a pair, at most


BASELINES = {"Identity": "identity", "Constant velocity": "constant-velocity"}
ALIGNMENT, UNTRAINED = "Alignment alone", "DeepLO untrained"  # the controls of every DeepLO row
REFINED = " + refine"


class Demo(DemoOutputs):
    """The demo's steps, in order; each one is timed and its outputs recorded for the report."""

    def __init__(self, ctx: click.Context, out: Path, size: str) -> None:
        super().__init__(out, size)
        self.ctx = ctx

    def run(self) -> Path:
        """All steps; returns the report's path."""
        kitti_train, oxford_train = [(self.kitti, TRAIN_SEQUENCE)], [(self.oxford, ROBOTCAR_TRAVERSAL)]
        self._step("make sample data", self.make_sample)
        self._step("ingest KITTI", self.ingest_kitti)
        self._step("build Oxford submaps", self.build_oxford_submaps)
        self._step(
            "train supervised and unsupervised (KITTI)",
            lambda: self.train(
                {
                    f"kitti-{mode}": self.config(f"kitti-{mode}", mode, kitti_train, self.size.steps)
                    for mode in ("sup", "uns")
                }
                | {
                    f"{dataset}-untrained": self.config(f"{dataset}-untrained", "sup", groups, 0)
                    for dataset, groups in (("kitti", kitti_train), ("oxford", oxford_train))
                }
            ),
        )
        self._step("fine-tune on Oxford (DeepLO-S, DeepLO-U)", lambda: self.finetune(oxford_train))
        self._step("infer", self.infer)
        self._step("evaluate", self.evaluate)
        self._step("figures", self.make_figures)
        return Report(self, RECIPE, REFINE, BASELINES, (ALIGNMENT, UNTRAINED), REFINED).write()

    # --- steps ---------------------------------------------------------------------------------

    def make_sample(self) -> None:
        make_sample(
            self.sample,
            self.size.train_frames,
            self.size.held_out_frames,
            self.size.robotcar_length_m,
            self.size.robotcar_length_m,
            seed=0,
            notice=click.echo,
        )

    def ingest_kitti(self) -> None:
        from deeplo.io.catalog import layout

        section = options.catalog(self.ctx)["kitti"]
        ingest_kitti(
            self.sample / "kitti",
            [TRAIN_SEQUENCE, HELD_OUT_SEQUENCE],
            self.kitti,
            layout(section),
            section["sensor"],
            workers=2,
        )

    def build_oxford_submaps(self) -> None:
        build_submaps(
            options.catalog(self.ctx)["oxford"],
            self.sample / "robotcar",
            [ROBOTCAR_TRAVERSAL, HELD_OUT_TRAVERSAL],
            self.oxford,
            workers=2,
        )

    def config(self, name: str, mode: str, groups: list[tuple[str, str]], steps: int, **options) -> TrainConfig:
        """`pipe train --recipe quick`'s settings for ``steps`` optimiser steps, without validation."""
        recipe = config_values(
            {**recipe_values(self.ctx, RECIPE, mode, "init_from" in options), "width": self.size.width}
        )
        return TrainConfig(
            train=groups,
            out=str(self.runs / name),
            mode=mode,
            recipe=RECIPE,
            epochs=10_000,
            max_steps=steps,
            batch_size=self.size.batch_size,
            workers=0,
            log_every=max(1, steps // 20),
            **recipe,
            **options,
        )

    def train(self, runs: dict[str, TrainConfig]) -> None:
        """The runs side by side, each in its own process on one thread (on 2 cores two such runs took 1.3x less
        time than one after the other on two threads each); one progress bar over the steps they have logged."""
        from tqdm import tqdm

        with (
            side_by_side(len(runs)) as pool,
            tqdm(total=sum(config.max_steps for config in runs.values()), unit="step", desc=" + ".join(runs)) as bar,
        ):
            futures = {name: pool.submit(train_alone, config) for name, config in runs.items()}
            while not all(future.done() for future in futures.values()):
                time.sleep(1.0)
                bar.update(sum(_logged_step(Path(config.out)) for config in runs.values()) - bar.n)
        for name, future in futures.items():
            click.echo(f"train: {name}: {future.result()['step']} steps (log: {Path(runs[name].out) / LOG})")

    def finetune(self, groups: list[tuple[str, str]]) -> None:
        """The KITTI models on the training traversal: DeepLO-S on its INS poses, DeepLO-U without them."""
        self.train(
            {
                name: self.config(
                    name, mode, groups, self.size.finetune_steps, init_from=str(self.runs / f"kitti-{mode}" / "last.pt")
                )  # stated: KITTI's projection -> the submaps'
                for name, mode in (("oxford-sup", "sup"), ("oxford-uns", "uns"))
            }
        )

    def infer(self) -> None:
        from deeplo.odometry.baselines import kiss_icp_available
        from deeplo.odometry.infer import infer_groups

        controls = {ALIGNMENT: {"baseline": "alignment"}} | {
            method: {"baseline": baseline} for method, baseline in BASELINES.items()
        }
        kitti = {
            "DeepLO (sup)": {"checkpoint": self.runs / "kitti-sup" / "last.pt"},
            "DeepLO (uns)": {"checkpoint": self.runs / "kitti-uns" / "last.pt"},
            UNTRAINED: {"checkpoint": self.runs / "kitti-untrained" / "last.pt"},
            **controls,
        }
        starts = {
            "DeepLO-S": {"checkpoint": self.runs / "oxford-sup" / "last.pt"},
            "DeepLO-U": {"checkpoint": self.runs / "oxford-uns" / "last.pt"},
            UNTRAINED: {"checkpoint": self.runs / "oxford-untrained" / "last.pt"},
            **controls,
        }
        oxford = {
            "StereoVO": {"baseline": "stereo-vo"},
            **starts,
            **{
                method + REFINED: source | {"refine": REFINE}
                for method, source in starts.items()
                if method != "Identity"
            },
        }
        if kiss_icp_available():
            kitti["KISS-ICP"] = {"baseline": "kiss-icp"}
        for dataset, data, group, runs in (
            ("kitti", self.kitti, HELD_OUT_SEQUENCE, kitti),
            ("oxford", self.oxford, HELD_OUT_TRAVERSAL, oxford),
        ):
            for method, source in runs.items():
                folder = self.predictions / dataset / slug(method)
                speeds = infer_groups(
                    data, [group], folder, batch_size=self.size.batch_size, notice=click.echo, **source
                )
                self.methods[dataset][method] = folder
                self.speeds[dataset][method] = speeds[group]

    def evaluate(self) -> None:
        from deeplo.evaluate.methods import evaluate_methods
        from deeplo.evaluate.traversals import evaluate_traversals

        evaluate_methods(
            self.methods["kitti"], self.kitti, [HELD_OUT_SEQUENCE], self.evaluations / "kitti", alignment="se3"
        )
        evaluate_traversals(
            self.methods["oxford"], self.oxford, [HELD_OUT_TRAVERSAL], self.evaluations / "oxford", alignment="se3"
        )

    def make_figures(self) -> None:
        from deeplo.figures.paper import landscape_figure, maps_figure, point_map_figure

        middle = self.size.held_out_frames // 2
        click.echo(f"show: {maps_figure(self.kitti, HELD_OUT_SEQUENCE, middle, self.figures / 'kitti_maps.png')}")
        click.echo(f"show: {maps_figure(self.oxford, ROBOTCAR_TRAVERSAL, 0, self.figures / 'oxford_submap.png')}")
        summary, stem = landscape_figure(
            self.kitti,
            HELD_OUT_SEQUENCE,
            middle,
            self.figures,
            self.runs / "kitti-sup" / "last.pt",
            extent=figures.per_axis(self.size.landscape_range, DEFAULT_RANGE, "--range"),
            step=figures.per_axis(self.size.landscape_step, DEFAULT_STEP, "--step"),
            slice_points=self.size.slice_points,
        )
        figures.say_landscape(summary, stem)
        prediction = self.methods["kitti"]["DeepLO (sup)"] / f"{HELD_OUT_SEQUENCE}.txt"
        figures.say_point_map(point_map_figure(prediction, self.kitti, HELD_OUT_SEQUENCE, self.figures))

    # --- helpers -------------------------------------------------------------------------------

    def _step(self, name: str, function: Callable[[], None]) -> None:
        click.secho(f"\n== demo: {name}", bold=True)
        started = time.perf_counter()
        function()
        self.timings[name] = time.perf_counter() - started


LOG = "train.log"


def train_alone(config: TrainConfig) -> dict:
    """`deeplo.training.trainer.train` on one thread, its output (progress bars, notes) to ``train.log`` in its run
    folder."""
    import torch

    from deeplo.training.trainer import train

    torch.set_num_threads(1)
    Path(config.out).mkdir(parents=True, exist_ok=True)
    with open(Path(config.out) / LOG, "w") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        return train(config)


def _logged_step(run: Path) -> int:
    """The last step a run has written to its ``metrics.jsonl`` (0 before the first)."""
    try:
        lines = (run / "metrics.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return 0
    steps = [json.loads(line).get("step", 0) for line in lines[-3:] if line.endswith("}")]
    return max(steps, default=0)


@click.command("demo", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("demo"),
    show_default=True,
    help="Output folder.",
)
@click.option(
    "--size",
    type=click.Choice(list(SIZES)),
    default="default",
    show_default=True,
    help="default: about 9 minutes on 2 cores; large: enough training to learn (1000 steps a KITTI model); small: a "
    "smoke test of about a minute.",
)
@click.option("--small", is_flag=True, help="Same as --size small.")
@threads_option
@click.pass_context
def command(ctx: click.Context, out: Path, size: str, small: bool) -> None:
    """Run every stage on generated data: sample, stores, training, inference, evaluation, figures, report."""
    out.mkdir(parents=True, exist_ok=True)
    report = Demo(ctx, out.resolve(), "small" if small else size).run()
    click.secho(f"\ndemo: report in {report}", bold=True)
