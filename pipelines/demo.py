"""`pipe demo`: every stage once, on generated data, on CPU; ends with DIR/report.md.

The steps (each a `pipe` command or its function, called in-process):

1. ``make-sample``: KITTI-format sequences 00 (train) and 01 (held out, another seed), RobotCar-format
   traversals 2014-05-14-13-50-20 (train) and 2014-06-25-16-22-15 (held out, another seed);
2. ``ingest-kitti`` and ``build-oxford-submaps``: the Zarr stores;
3. ``train`` with the catalog's ``quick`` recipe, side by side: supervised and unsupervised on KITTI 00, without
   validation (nothing is chosen on held-out data, and the unsupervised run sees no ground truth);
   then each fine-tuned on the training traversal's submaps (``init_from``): DeepLO-S supervised on
   its INS poses, DeepLO-U unsupervised;
4. ``infer``: both KITTI models and the baselines (identity, constant velocity, KISS-ICP when
   installed) on 01; StereoVO, DeepLO-S, DeepLO-U (as they are and with test-time refinement) and the
   baselines on the held-out traversal;
5. ``evaluate``: Table I with ATE / RPE on 01; Table II and Fig. 7 (the tutorial's metrics) on the traversal;
6. figures: ``show`` (Fig. 2), ``loss-landscape`` (Fig. 5), ``map`` (Fig. 1);
7. ``report.md``: every number and figure, with links, and whether DeepLO beat the baselines.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import click

from deeplo.config import TrainConfig
from pipelines import build_oxford_submaps, common, evaluate, figures, infer, ingest_kitti, make_sample
from pipelines.make_sample import HELD_OUT_SEQUENCE, HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL, TRAIN_SEQUENCE
from pipelines.train import config_values, recipe_values

RECIPE = "quick"
REFINE = 10  # test-time refinement of the Oxford models' motions: Gauss-Newton iterations a pair, at most


@dataclass(frozen=True)
class DemoSize:
    """How much data and training the demo uses."""

    train_frames: int  # KITTI 00
    held_out_frames: int  # KITTI 01: > ~200 frames (100 m) for the devkit's shortest segment
    robotcar_length_m: float  # each traversal
    steps: int  # optimiser steps of each KITTI run
    finetune_steps: int
    batch_size: int
    width: int  # channels of the network's first stage
    landscape_range: str  # --range of loss-landscape (m, deg)
    landscape_step: str
    slice_points: int


SIZES = {
    "large": DemoSize(600, 300, 300.0, 1000, 100, 8, 32, "0.5,2", "0.01,0.05", 31),
    "default": DemoSize(200, 220, 150.0, 150, 16, 8, 32, "0.5,2", "0.04,0.2", 15),
    "small": DemoSize(40, 220, 120.0, 12, 4, 4, 8, "0.3,1.5", "0.02,0.1", 9),
}
BASELINES = {"Identity": "identity", "Constant velocity": "constant-velocity"}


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
        kitti_train, oxford_train = [(self.kitti, TRAIN_SEQUENCE)], [(self.oxford, ROBOTCAR_TRAVERSAL)]
        self._step("make sample data", self.make_sample)
        self._step("ingest KITTI", self.ingest_kitti)
        self._step("build Oxford submaps", self.build_oxford_submaps)
        self._step("train supervised and unsupervised (KITTI)", lambda: self.train(
            {f"kitti-{mode}": self.config(f"kitti-{mode}", mode, kitti_train, self.size.steps) for mode in ("sup", "uns")}))
        self._step("fine-tune on Oxford (DeepLO-S, DeepLO-U)", lambda: self.finetune(oxford_train))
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
                        out=self.kitti, workers=2)

    def build_oxford_submaps(self) -> None:
        self.ctx.invoke(build_oxford_submaps.command, root=self.sample / "robotcar",
                        traversals=f"{ROBOTCAR_TRAVERSAL},{HELD_OUT_TRAVERSAL}", out=self.oxford, workers=2)

    def config(self, name: str, mode: str, groups: list[tuple[str, str]], steps: int, **options) -> TrainConfig:
        """`pipe train --recipe quick`'s settings for ``steps`` optimiser steps, without validation."""
        recipe = config_values({**recipe_values(self.ctx, RECIPE, mode, "init_from" in options), "width": self.size.width})
        return TrainConfig(train=groups, out=str(self.runs / name), mode=mode, recipe=RECIPE, epochs=10_000,
                           max_steps=steps, batch_size=self.size.batch_size, workers=0, log_every=max(1, steps // 20),
                           **recipe, **options)

    def train(self, runs: dict[str, TrainConfig]) -> None:
        """The runs side by side, each in its own process on one thread (on 2 cores two such runs took 1.3x less
        time than one after the other on two threads each); one progress bar over the steps they have logged."""
        from tqdm import tqdm

        with common.side_by_side(len(runs)) as pool, \
                tqdm(total=sum(config.max_steps for config in runs.values()), unit="step", desc=" + ".join(runs)) as bar:
            futures = {name: pool.submit(train_alone, config) for name, config in runs.items()}
            while not all(future.done() for future in futures.values()):
                time.sleep(1.0)
                bar.update(sum(_logged_step(Path(config.out)) for config in runs.values()) - bar.n)
        for name, future in futures.items():
            click.echo(f"train: {name}: {future.result()['step']} steps (log: {Path(runs[name].out) / LOG})")

    def finetune(self, groups: list[tuple[str, str]]) -> None:
        """The KITTI models on the training traversal: DeepLO-S on its INS poses, DeepLO-U without them."""
        self.train({name: self.config(name, mode, groups, self.size.finetune_steps,
                                      init_from=str(self.runs / f"kitti-{mode}" / "last.pt"))  # stated: KITTI's projection -> the submaps'
                    for name, mode in (("oxford-sup", "sup"), ("oxford-uns", "uns"))})

    def infer(self) -> None:
        from deeplo.baselines import kiss_icp_available

        kitti = {"DeepLO (sup)": {"checkpoint": self.runs / "kitti-sup" / "last.pt"},
                 "DeepLO (uns)": {"checkpoint": self.runs / "kitti-uns" / "last.pt"}}
        oxford = {"StereoVO": {"baseline": "stereo-vo"},
                  **{f"DeepLO-{m}{suffix}": {"checkpoint": self.runs / f"oxford-{mode}" / "last.pt", "refine": refine}
                     for m, mode in (("S", "sup"), ("U", "uns")) for suffix, refine in (("", 0), (" + refine", REFINE))}}
        baselines = {method: {"baseline": baseline} for method, baseline in BASELINES.items()}
        if kiss_icp_available():
            kitti["KISS-ICP"] = {"baseline": "kiss-icp"}
        for dataset, data, group, runs in (("kitti", self.kitti, HELD_OUT_SEQUENCE, kitti | baselines),
                                           ("oxford", self.oxford, HELD_OUT_TRAVERSAL, oxford | baselines)):
            for method, source in runs.items():
                folder = self.predictions / dataset / evaluate.slug(method)
                speeds = infer.infer_groups(data, [group], folder, batch_size=self.size.batch_size, **source)
                self.methods[dataset][method] = folder
                self.speeds[dataset][method] = speeds[group]

    def evaluate(self) -> None:
        from pipelines import evaluate_oxford

        evaluate.evaluate_methods(self.methods["kitti"], self.kitti, [HELD_OUT_SEQUENCE], self.evaluations / "kitti", alignment="se3")
        evaluate_oxford.evaluate_traversals(self.methods["oxford"], self.oxford, [HELD_OUT_TRAVERSAL], self.evaluations / "oxford",
                                            alignment="se3")

    def make_figures(self) -> None:
        self.ctx.invoke(figures.show_command, data=self.kitti, sequences=HELD_OUT_SEQUENCE, frame=self.size.held_out_frames // 2,
                        out=self.figures / "kitti_maps.png")
        self.ctx.invoke(figures.show_command, data=self.oxford, sequences=ROBOTCAR_TRAVERSAL, frame=0, out=self.figures / "oxford_submap.png")
        self.ctx.invoke(figures.loss_landscape_command, data=self.kitti, sequences=HELD_OUT_SEQUENCE, pair=self.size.held_out_frames // 2,
                        checkpoint=self.runs / "kitti-sup" / "last.pt", around="gt", extent=self.size.landscape_range,
                        step=self.size.landscape_step, slice_points=self.size.slice_points, out=self.figures)
        prediction = self.methods["kitti"]["DeepLO (sup)"] / f"{HELD_OUT_SEQUENCE}.txt"
        self.ctx.invoke(figures.map_command, pred=prediction, data=self.kitti, sequences=HELD_OUT_SEQUENCE, out=self.figures)

    # --- report --------------------------------------------------------------------------------

    def write_report(self) -> Path:
        """``report.md``: the verdict, the tables, training, speeds, figures and step times, with links."""
        lines = ["# deeplo demo report", "",
                 f"Generated data (`pipe make-sample`), size `{self.size_name}` ({_fields(self.size)}); "
                 f"total {sum(self.timings.values()):.0f} s on this machine. Training recipe `{RECIPE}` "
                 f"(`data_catalog.yaml`), {self.size.steps} steps of batch {self.size.batch_size} per KITTI model, "
                 f"{self.size.finetune_steps} to fine-tune on Oxford; no validation set, the models are their last weights.", ""]
        lines += self._verdict_section() + self._oxford_verdict_section()
        lines += self._evaluation_section("kitti", f"KITTI-format held-out sequence {HELD_OUT_SEQUENCE} (camera-0 frame)")
        lines += self._oxford_section()
        lines += self._training_section() + self._figures_section()
        lines += ["## Steps", "", "| Step | Seconds |", "| --- | ---: |",
                  *(f"| {name} | {seconds:.1f} |" for name, seconds in self.timings.items()), ""]
        report = self.out / "report.md"
        report.write_text("\n".join(lines))
        return report

    def _verdict_section(self) -> list[str]:
        """Whether each DeepLO model beats the better baseline on 01, in t_rel and per-pair errors (measured here)."""
        methods = json.loads((self.evaluations / "kitti" / "metrics.json").read_text())["methods"]
        scores = {method: _scores(numbers["sequences"][HELD_OUT_SEQUENCE]) for method, numbers in methods.items()}
        best = {key: min(scores[b][key] for b in BASELINES) for key in SCORES}
        lines = ["## Does DeepLO beat the baselines on the held-out sequence?", "",
                 f"Sequence {HELD_OUT_SEQUENCE}, another seed than the training drive; better of identity and constant velocity "
                 "(the sequence's mean ground-truth motion) in each column.", "",
                 "| Method | " + " | ".join(SCORES.values()) + " | Ahead of both baselines in all |",
                 "| --- |" + " ---: |" * (len(SCORES) + 1)]
        for method, score in scores.items():
            ahead = "yes" if all(score[k] < best[k] for k in SCORES) else "no"
            cells = [f"{score[k]:.3f}" for k in SCORES] + ([ahead] if method.startswith("DeepLO") else ["-"])
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("")
        if not all(all(scores[m][k] < best[k] for k in SCORES) for m in scores if m.startswith("DeepLO")):
            lines += [f"At this size ({self.size.steps} steps) not every DeepLO model is ahead of both baselines. "
                      "`pipe demo --size large` trains 1000 steps on a 600-frame drive (about 23 minutes on 2 cores), the "
                      "budget of the held-out check in docs/results.md, where both modes are ahead of both baselines "
                      "in both per-pair errors.", ""]
        return lines

    def _oxford_verdict_section(self) -> list[str]:
        """Whether DeepLO-S and DeepLO-U beat the better of identity and constant velocity, and StereoVO, in ATE on the
        held-out traversal; with the relative translation and heading errors (median per sub-trajectory length)."""
        traversal = json.loads((self.evaluations / "oxford" / "metrics.json").read_text())["traversals"][HELD_OUT_TRAVERSAL]
        methods = traversal["methods"]
        ate = {method: numbers["absolute_errors"]["trans_m"]["rmse"] for method, numbers in methods.items()}
        best = min(ate[b] for b in BASELINES)
        lengths = " / ".join(f"{float(length):.0f}" for length in next(iter(methods.values()))["subtraj_lengths_m"])
        lines = [f"## Does DeepLO beat the baselines on the held-out traversal {HELD_OUT_TRAVERSAL}?", "",
                 "ATE RMSE (m) after SE(3) alignment; relative errors: the median per sub-trajectory length "
                 f"({lengths} m).", "",
                 "| Method | ATE RMSE (m) | Translation error (%) | Heading error (deg) | Ahead of identity and constant "
                 "velocity | Ahead of StereoVO |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for method, numbers in methods.items():
            medians = {metric: " / ".join(f"{errors[metric]['median']:.{digits}f}" for errors in numbers["relative_errors"].values())
                       for metric, digits in (("trans_perc", 1), ("yaw", 2))}
            verdict = ([("yes" if ate[method] < best else "no"), ("yes" if ate[method] < ate["StereoVO"] else "no")]
                       if method.startswith("DeepLO") else ["-", "-"])
            lines.append(f"| {method} | {ate[method]:.2f} | {medians['trans_perc']} | {medians['yaw']} | " + " | ".join(verdict) + " |")
        return lines + [""]

    def _evaluation_section(self, dataset: str, title: str) -> list[str]:
        folder = self.evaluations / dataset
        plots = sorted(folder.glob("*.png"))
        return [
            f"## {title}", "",
            "KITTI devkit metric (Table I layout): t_rel in %, r_rel in deg/100 m; "
            "nan where the sequence is shorter than the shortest segment (100 m).", "",
            (folder / "table.md").read_text(), *([KISS_NOTE, ""] if "KISS-ICP" in self.methods[dataset] else []),
            "ATE and RPE after SE(3) alignment:", "", (folder / "ate_rpe.md").read_text(),
            f"Numbers: [metrics.json]({self._link(folder / 'metrics.json')}), [table.csv]({self._link(folder / 'table.csv')}). "
            f"Inference speed: {self._speeds(dataset)}.", "",
            *(f"![{p.stem}]({self._link(p)})" for p in plots if not p.stem.startswith("frame_errors")), "",
            "Per-frame errors: " + ", ".join(f"[{p.stem}]({self._link(p)})" for p in plots if p.stem.startswith("frame_errors")), "",
        ]

    def _oxford_section(self) -> list[str]:
        folder = self.evaluations / "oxford"
        return [
            f"## RobotCar-format held-out traversal {HELD_OUT_TRAVERSAL}: Table II and Fig. 7", "",
            f"80 m submaps; DeepLO-S and DeepLO-U are the KITTI models fine-tuned on traversal {ROBOTCAR_TRAVERSAL} "
            "(supervised on its INS poses / unsupervised); \"+ refine\": each pair's predicted motion refined by test-time "
            f"refinement on the pair's submaps (`pipe infer --refine {REFINE}`). StereoVO is the traversal's own `vo/vo.csv`. Metrics of the "
            "trajectory-evaluation tutorial (Zhang & Scaramuzza), SE(3) alignment.", "",
            (folder / "table.md").read_text(),
            f"Numbers: [metrics.json]({self._link(folder / 'metrics.json')}). Inference speed: {self._speeds('oxford')}.", "",
            *(f"![{p.stem}]({self._link(p)})" for p in sorted(folder.glob("*.png"))), "",
        ]

    def _speeds(self, dataset: str) -> str:
        return ", ".join(f"{m} {s:.1f} frames/s" for m, s in self.speeds[dataset].items() if s is not None)

    def _training_section(self) -> list[str]:
        lines = ["## Training", "", "| Run | Steps | Last loss (balanced) | Terms of the last logged batch |", "| --- | ---: | ---: | --- |"]
        for run in sorted(self.runs.iterdir()):
            records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
            loss = next((r for r in reversed(records) if "loss" in r), {})
            terms = ", ".join(f"{k} {loss[k]:.3f}" for k in ("t", "r", "icp", "fov") if k in loss)
            lines.append(f"| [{run.name}]({self._link(run / 'config.json')}) | {loss.get('step', '-')} | "
                         f"{_number(loss, 'loss', 3)} | {terms} |")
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


KISS_NOTE = ("KISS-ICP runs as `kiss_icp_pipeline --dataloader kitti` does: its default configuration (max range "
             "100 m, voxel 1 m, deskew on), its KITTI scan correction, and no per-point timestamps (so no deskewing).")
SCORES = {"t_rel": "t_rel (%)", "t_pair": "per-pair t err (m)", "r_pair": "per-pair r err (deg)"}


def _scores(numbers: dict) -> dict[str, float]:
    """t_rel and the mean per-pair (RPE over one frame) errors of a method's numbers on one sequence."""
    return {"t_rel": numbers["t_rel"], "t_pair": numbers["rpe"]["translation"]["mean"], "r_pair": numbers["rpe"]["rotation"]["mean"]}


LOG = "train.log"


def train_alone(config: TrainConfig) -> dict:
    """`deeplo.train.train` on one thread, its output (progress bars, notes) to ``train.log`` in its run folder."""
    import torch

    from deeplo.train import train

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


def _number(record: dict, key: str, digits: int) -> str:
    """A logged value for a table cell ("-" when it was not logged, e.g. no epoch completed)."""
    return f"{record[key]:.{digits}f}" if key in record else "-"


def _fields(size: DemoSize) -> str:
    return ", ".join(f"{key} {value}" for key, value in asdict(size).items())


@click.command("demo")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("demo"), show_default=True, help="Output folder.")
@click.option("--size", type=click.Choice(list(SIZES)), default="default", show_default=True,
              help="default: under 5 minutes on 2 cores; large: enough training to learn (about 23 minutes); small: a smoke test of about a minute.")
@click.option("--small", is_flag=True, help="Same as --size small.")
@click.pass_context
def command(ctx: click.Context, out: Path, size: str, small: bool) -> None:
    """Run every stage on generated data: sample, stores, training, inference, evaluation, figures, report."""
    out.mkdir(parents=True, exist_ok=True)
    report = Demo(ctx, out.resolve(), "small" if small else size).run()
    click.secho(f"\ndemo: report in {report}", bold=True)
