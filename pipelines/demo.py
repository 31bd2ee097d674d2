"""`pipe demo`: every stage once, on generated data, on CPU in a few minutes; ends with DIR/report.md.

The steps (each a `pipe` command, called in-process):

1. ``make-sample``: KITTI-format sequences 00 (train) and 01 (held out), a RobotCar-format traversal;
2. ``ingest-kitti`` and ``build-oxford-submaps``: the Zarr stores;
3. ``train`` (its function, `deeplo.train.train`): supervised and unsupervised on KITTI 00
   (validated on 01), then the supervised weights fine-tuned on the RobotCar traversal with the
   unsupervised loss (``init_from``, without the warm-up towards a fixed motion);
4. ``infer``: both KITTI models and the baselines (identity, constant velocity, KISS-ICP when
   installed) on 01; the KITTI model before and after fine-tuning, and the baselines, on the traversal;
5. ``evaluate``: Table I, ATE / RPE and plots for each dataset;
6. figures: ``show`` (Fig. 2), ``loss-landscape`` (Fig. 5), ``map`` (Fig. 1);
7. ``report.md``: every number and figure, with links.

There is one synthetic traversal, so the fine-tuned model is evaluated on the traversal it was
fine-tuned on; the fine-tuning uses no ground truth (unsupervised), so this is test-time
adaptation, not a held-out result.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import click

from deeplo.baselines import kiss_icp_available
from deeplo.model import ModelConfig
from deeplo.train import TrainConfig
from deeplo.train import train as train_run
from pipelines import build_oxford_submaps, evaluate, figures, infer, ingest_kitti, make_sample
from pipelines.make_sample import HELD_OUT_SEQUENCE, ROBOTCAR_TRAVERSAL, TRAIN_SEQUENCE


@dataclass(frozen=True)
class DemoSize:
    """How much data and training the demo uses."""

    train_frames: int  # KITTI 00
    held_out_frames: int  # KITTI 01: > ~200 frames (100 m) for the devkit's shortest segment
    robotcar_length_m: float
    steps: int  # optimiser steps of each KITTI run
    finetune_steps: int
    batch_size: int
    width: int  # channels of the network's first stage
    landscape_range: str  # --range of loss-landscape (m, deg)
    landscape_step: str
    slice_points: int


SIZES = {
    "full": DemoSize(200, 300, 300.0, 40, 20, 8, 8, "0.5,2", "0.01,0.05", 31),
    "small": DemoSize(40, 220, 300.0, 12, 6, 4, 8, "0.3,1.5", "0.02,0.1", 9),
}


class Demo:
    """The demo's steps, in order; each one is timed and its outputs recorded for the report."""

    def __init__(self, ctx: click.Context, out: Path, size: str) -> None:
        self.ctx, self.out, self.size_name, self.size = ctx, out, size, SIZES[size]
        self.sample, self.kitti, self.oxford = out / "sample", str(out / "kitti.zarr"), str(out / "oxford.zarr")
        self.runs, self.predictions, self.evaluations, self.figures = out / "runs", out / "predictions", out / "evaluation", out / "figures"
        self.timings: dict[str, float] = {}
        self.speeds: dict[str, dict[str, float | None]] = {"kitti": {}, "oxford": {}}
        self.methods: dict[str, dict[str, Path]] = {"kitti": {}, "oxford": {}}

    def run(self) -> Path:
        """All steps; returns the report's path."""
        self._step("make sample data", self.make_sample)
        self._step("ingest KITTI", self.ingest_kitti)
        self._step("build Oxford submaps", self.build_oxford_submaps)
        self._step("train supervised (KITTI)", lambda: self.train("kitti-sup", "sup", self.kitti_train, self.size.steps))
        self._step("train unsupervised (KITTI)", lambda: self.train("kitti-uns", "uns", self.kitti_train, self.size.steps))
        self._step("fine-tune KITTI -> Oxford (unsupervised)", self.finetune)
        self._step("infer", self.infer)
        self._step("evaluate", self.evaluate)
        self._step("figures", self.make_figures)
        return self.write_report()

    # --- steps ---------------------------------------------------------------------------------

    def make_sample(self) -> None:
        self.ctx.invoke(make_sample.command, out=self.sample, frames=self.size.train_frames,
                        held_out_frames=self.size.held_out_frames, robotcar_length=self.size.robotcar_length_m, seed=0)

    def ingest_kitti(self) -> None:
        self.ctx.invoke(ingest_kitti.command, root=self.sample / "kitti", sequences=f"{TRAIN_SEQUENCE},{HELD_OUT_SEQUENCE}",
                        out=self.kitti, workers=1)

    def build_oxford_submaps(self) -> None:
        self.ctx.invoke(build_oxford_submaps.command, root=self.sample / "robotcar", traversals=ROBOTCAR_TRAVERSAL,
                        out=self.oxford, workers=1)

    @property
    def kitti_train(self) -> list[tuple[str, str]]:
        return [(self.kitti, TRAIN_SEQUENCE)]

    def train(self, name: str, mode: str, groups: list[tuple[str, str]], steps: int, **options) -> None:
        """`pipe train`'s function: ``steps`` optimiser steps (validated on KITTI 01 unless ``val`` is given)."""
        options.setdefault("val", [(self.kitti, HELD_OUT_SEQUENCE)])
        config = TrainConfig(train=groups, out=str(self.runs / name), mode=mode,
                             epochs=10_000, max_steps=steps, batch_size=self.size.batch_size, workers=0,
                             log_every=max(1, steps // 4), model=ModelConfig(width=self.size.width), **options)
        result = train_run(config)
        click.echo(f"train: {name}: {result['step']} steps" + "".join(f", {k} {v:.4g}" for k, v in result.items() if k != "step"))

    def finetune(self) -> None:
        """Unsupervised, from the supervised KITTI weights (the trainer skips the warm-up with ``init_from``)."""
        self.train("kitti-to-oxford", "uns", [(self.oxford, ROBOTCAR_TRAVERSAL)], self.size.finetune_steps,
                   val=[(self.oxford, ROBOTCAR_TRAVERSAL)], init_from=str(self.runs / "kitti-sup" / "last.pt"),
                   allow_other_maps=True)  # KITTI's projection -> the submaps'

    def infer(self) -> None:
        kitti_models = {"DeepLO (sup)": "kitti-sup", "DeepLO (uns)": "kitti-uns"}
        oxford_models = {"DeepLO (KITTI sup)": "kitti-sup", "DeepLO (KITTI -> Oxford)": "kitti-to-oxford"}
        baselines = {"Identity": "identity", "Constant velocity": "constant-velocity"}
        for dataset, data, group, models in (("kitti", self.kitti, HELD_OUT_SEQUENCE, kitti_models),
                                             ("oxford", self.oxford, ROBOTCAR_TRAVERSAL, oxford_models)):
            runs = {method: {"checkpoint": self.runs / run / "last.pt", "allow_other_maps": dataset == "oxford"}
                    for method, run in models.items()}
            runs |= {method: {"baseline": baseline} for method, baseline in baselines.items()}
            if dataset == "kitti" and kiss_icp_available():
                runs["KISS-ICP"] = {"baseline": "kiss-icp"}
            for method, source in runs.items():
                folder = self.predictions / dataset / evaluate.slug(method)
                speeds = infer.infer_groups(data, [group], folder, batch_size=self.size.batch_size, **source)
                self.methods[dataset][method] = folder
                self.speeds[dataset][method] = speeds[group]

    def evaluate(self) -> None:
        for dataset, data, group in (("kitti", self.kitti, HELD_OUT_SEQUENCE), ("oxford", self.oxford, ROBOTCAR_TRAVERSAL)):
            evaluate.evaluate_methods(self.methods[dataset], data, [group], self.evaluations / dataset, alignment="se3")

    def make_figures(self) -> None:
        self.ctx.invoke(figures.show_command, data=self.kitti, group=HELD_OUT_SEQUENCE, frame=self.size.held_out_frames // 2,
                        out=self.figures / "kitti_maps.png")
        self.ctx.invoke(figures.show_command, data=self.oxford, group=ROBOTCAR_TRAVERSAL, frame=0, out=self.figures / "oxford_submap.png")
        self.ctx.invoke(figures.loss_landscape_command, data=self.kitti, group=HELD_OUT_SEQUENCE, pair=self.size.held_out_frames // 2,
                        checkpoint=self.runs / "kitti-sup" / "last.pt", around="gt", extent=self.size.landscape_range,
                        step=self.size.landscape_step, slice_points=self.size.slice_points, out=self.figures)
        prediction = self.methods["kitti"]["DeepLO (sup)"] / f"{HELD_OUT_SEQUENCE}.txt"
        self.ctx.invoke(figures.map_command, pred=prediction, data=self.kitti, group=HELD_OUT_SEQUENCE, out=self.figures)

    # --- report --------------------------------------------------------------------------------

    def write_report(self) -> Path:
        """``report.md``: the tables, training results, speeds, figures and step times, with links."""
        lines = ["# deeplo demo report", "",
                 f"Generated data (`pipe make-sample`), size `{self.size_name}` ({_fields(self.size)}); "
                 f"total {sum(self.timings.values()):.0f} s on this machine.", "",
                 f"The networks train for {self.size.steps} steps ({self.size.finetune_steps} to fine-tune) on CPU: the DeepLO "
                 "rows show that every stage runs, not the method's accuracy (the paper trains for about 100 epochs).", ""]
        lines += self._evaluation_section("kitti", f"KITTI-format held-out sequence {HELD_OUT_SEQUENCE} (camera-0 frame)")
        lines += self._evaluation_section("oxford", f"RobotCar-format traversal {ROBOTCAR_TRAVERSAL}, 80 m submaps (sensor frame; "
                                                    "the fine-tuned model saw this traversal without ground truth)")
        lines += self._training_section() + self._figures_section()
        lines += ["## Steps", "", "| Step | Seconds |", "| --- | ---: |",
                  *(f"| {name} | {seconds:.1f} |" for name, seconds in self.timings.items()), ""]
        report = self.out / "report.md"
        report.write_text("\n".join(lines))
        return report

    def _evaluation_section(self, dataset: str, title: str) -> list[str]:
        folder = self.evaluations / dataset
        speeds = ", ".join(f"{m} {s:.1f} frames/s" for m, s in self.speeds[dataset].items() if s is not None)
        plots = sorted(folder.glob("*.png"))
        return [
            f"## {title}", "",
            "KITTI devkit metric (Table I layout): t_rel in %, r_rel in deg/100 m; "
            "nan where the sequence is shorter than the shortest segment (100 m).", "",
            (folder / "table.md").read_text(), "ATE and RPE after SE(3) alignment:", "", (folder / "ate_rpe.md").read_text(),
            f"Numbers: [metrics.json]({self._link(folder / 'metrics.json')}), [table.csv]({self._link(folder / 'table.csv')}). "
            f"Inference speed: {speeds}.", "",
            *(f"![{p.stem}]({self._link(p)})" for p in plots if not p.stem.startswith("frame_errors")), "",
            "Per-frame errors: " + ", ".join(f"[{p.stem}]({self._link(p)})" for p in plots if p.stem.startswith("frame_errors")), "",
        ]

    def _training_section(self) -> list[str]:
        lines = ["## Training", "", "| Run | Steps | Last validation t err (m/pair) | r err (deg/pair) | Last loss (balanced) |",
                 "| --- | ---: | ---: | ---: | ---: |"]
        for run in sorted(self.runs.iterdir()):
            records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
            val = next((r for r in reversed(records) if "val_t_err" in r), {})
            loss = next((r for r in reversed(records) if "loss" in r), {})
            cells = [str(loss.get("step", "-")), _number(val, "val_t_err", 4), _number(val, "val_r_err", 3), _number(loss, "loss", 3)]
            lines.append(f"| [{run.name}]({self._link(run / 'config.json')}) | " + " | ".join(cells) + " |")
        return lines + [""]

    def _figures_section(self) -> list[str]:
        landscape = json.loads(next(self.figures.glob("landscape_*.json")).read_text())
        minimum = ", ".join(f"{axis} {value:+.3g}" for axis, value in landscape["minimum"].items())
        return [
            "## Figures", "", "Fig. 2, input maps (range-coloured vertex map, normal map as RGB):", "",
            f"![KITTI maps]({self._link(self.figures / 'kitti_maps.png')})", "",
            f"![Oxford submap]({self._link(self.figures / 'oxford_submap.png')})", "",
            f"Fig. 5, unsupervised loss around the ground truth of pair {landscape['pair']}: minimum per axis at {minimum} "
            "(m, deg) from the ground truth; the dashed marks are the identity and the supervised model's prediction.", "",
            *(f"![loss landscape]({self._link(p)})" for p in sorted(self.figures.glob("landscape_*.png"))), "",
            "Fig. 1, the map accumulated along the supervised model's trajectory, coloured by time "
            f"([PLY]({self._link(next(self.figures.glob('map_*.ply')))})):", "",
            *(f"![map]({self._link(p)})" for p in sorted(self.figures.glob("map_*.png"))), "",
        ]

    # --- helpers -------------------------------------------------------------------------------

    def _step(self, name: str, function: Callable[[], None]) -> None:
        click.secho(f"\n== demo: {name}", bold=True)
        started = time.perf_counter()
        function()
        self.timings[name] = time.perf_counter() - started

    def _link(self, path: Path) -> str:
        return str(Path(path).relative_to(self.out))


def _number(record: dict, key: str, digits: int) -> str:
    """A logged value for a table cell ("-" when it was not logged, e.g. no epoch completed)."""
    return f"{record[key]:.{digits}f}" if key in record else "-"


def _fields(size: DemoSize) -> str:
    return ", ".join(f"{key} {value}" for key, value in asdict(size).items())


@click.command("demo")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("demo"), show_default=True, help="Output folder.")
@click.option("--small", is_flag=True, help="A reduced size for CI (about 2 minutes on 2 cores).")
@click.pass_context
def command(ctx: click.Context, out: Path, small: bool) -> None:
    """Run every stage on generated data: sample, stores, training, inference, evaluation, figures, report."""
    out.mkdir(parents=True, exist_ok=True)
    report = Demo(ctx, out.resolve(), "small" if small else "full").run()
    click.secho(f"\ndemo: report in {report}", bold=True)
