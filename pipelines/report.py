"""The demo's ``report.md``: the verdicts, the tables, training, speeds, figures and step times, with links."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from deeplo.synth.sample import HELD_OUT_SEQUENCE, HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL

if TYPE_CHECKING:
    from pipelines.demo import Demo, DemoSize


class Report:
    """The report of a finished demo: ``recipe`` trained its models, ``refine`` iterations refined the Oxford ones, and
    ``baselines`` (method name -> baseline) are what DeepLO is measured against."""

    def __init__(self, demo: Demo, recipe: str, refine: int, baselines: Mapping[str, str]) -> None:
        self.out, self.size_name, self.size = demo.out, demo.size_name, demo.size
        self.runs, self.evaluations, self.figures = demo.runs, demo.evaluations, demo.figures
        self.timings, self.speeds, self.methods = demo.timings, demo.speeds, demo.methods
        self.recipe, self.refine, self.baselines = recipe, refine, baselines

    def write(self) -> Path:
        """``report.md``: the verdict, the tables, training, speeds, figures and step times, with links."""
        lines = ["# deeplo demo report", "",
                 f"Generated data (`pipe make-sample`), size `{self.size_name}` ({_fields(self.size)}); "
                 f"total {sum(self.timings.values()):.0f} s on this machine. Training recipe `{self.recipe}` "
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
        best = {key: min(scores[b][key] for b in self.baselines) for key in SCORES}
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
                      "`pipe demo --size large` trains 1000 steps on a 600-frame drive, the "
                      "budget of the held-out check in docs/results.md, where both modes are ahead of both baselines "
                      "in both per-pair errors.", ""]
        return lines

    def _oxford_verdict_section(self) -> list[str]:
        """Whether DeepLO-S and DeepLO-U beat the better of identity and constant velocity, and StereoVO, in ATE on the
        held-out traversal; with the relative translation and heading errors (median per sub-trajectory length)."""
        traversal = json.loads((self.evaluations / "oxford" / "metrics.json").read_text())["traversals"][HELD_OUT_TRAVERSAL]
        methods = traversal["methods"]
        ate = {method: numbers["absolute_errors"]["trans_m"]["rmse"] for method, numbers in methods.items()}
        best = min(ate[b] for b in self.baselines)
        lengths = " / ".join(f"{float(length):.0f}" for length in next(iter(methods.values()))["subtraj_lengths_m"])
        lines = [f"## Does DeepLO beat the baselines on the held-out traversal {HELD_OUT_TRAVERSAL}?", "",
                 "ATE RMSE (m) after SE(3) alignment; relative errors: the median per sub-trajectory length "
                 f"({lengths} m). Alignment alone: the turn and forward step the networks start from "
                 "(`pipe infer --baseline alignment`), no network.", "",
                 "| Method | ATE RMSE (m) | Translation error (%) | Heading error (deg) | Ahead of identity and constant "
                 "velocity | Ahead of StereoVO |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for method, numbers in methods.items():
            medians = {metric: " / ".join(f"{errors[metric]['median']:.{digits}f}" for errors in numbers["relative_errors"].values())
                       for metric, digits in (("trans_perc", 1), ("yaw", 2))}
            verdict = ([("yes" if ate[method] < best else "no"), ("yes" if ate[method] < ate["StereoVO"] else "no")]
                       if method.startswith("DeepLO") else ["-", "-"])
            lines.append(f"| {method} | {ate[method]:.2f} | {medians['trans_perc']} | {medians['yaw']} | " + " | ".join(verdict) + " |")
        behind = [m for m in ate if m.startswith("DeepLO") and ate[m] >= best]
        if behind:
            lines += ["", f"At this size ({self.size.finetune_steps} fine-tune steps on a {self.size.robotcar_length_m:.0f} m "
                      f"traversal) {', '.join(behind)} {'is' if len(behind) == 1 else 'are'} not ahead of constant velocity "
                      f"({best:.2f} m). docs/robotcar.md gives the transfer protocol's budget (1000-step KITTI models, 500 "
                      "fine-tune steps on a 1000 m traversal, `python benchmarks/robotcar.py`) and what it measured."]
        return lines + [""]

    def _evaluation_section(self, dataset: str, title: str) -> list[str]:
        folder = self.evaluations / dataset
        plots = sorted(folder.glob("*.png"))
        return [
            f"## {title}", "",
            "KITTI devkit metric (Table I layout): t_rel in %, r_rel in deg/100 m; "
            "nan where the sequence is shorter than the shortest segment (100 m).", "",
            (folder / "table.md").read_text(), KISS_NOTE if "KISS-ICP" in self.methods[dataset] else NO_KISS_NOTE, "",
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
            f"refinement on the pair's submaps (`pipe infer --refine {self.refine}`). StereoVO is the traversal's own `vo/vo.csv`. Metrics of the "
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
        return lines + ["", "Why a balanced loss goes negative: each term L adds L * exp(-s) + s, with a learned log-weight "
                            "s that starts at -3; that is below zero whenever L * exp(-s) < -s (s < 0 and a small loss), "
                            "so a negative total is expected. The terms beside it are the losses before weighting.", ""]

    def _figures_section(self) -> list[str]:
        landscape = json.loads(next(self.figures.glob("landscape_*.json")).read_text())
        minimum = ", ".join(f"{axis} {value:+.3g}" for axis, value in landscape["minimum"].items())
        return [
            "## Figures", "", "Fig. 2, input maps (range-coloured vertex map, normal map as RGB):", "",
            f"![KITTI maps]({self._link(self.figures / 'kitti_maps.png')})", "",
            f"![Oxford submap]({self._link(self.figures / 'oxford_submap.png')})", "",
            f"Fig. 5, unsupervised loss around the ground truth of pair {landscape['pair']}: minimum per axis at {minimum} "
            "(m, deg) from the ground truth (the open circles); the dashed lines and crosses are the identity and the supervised "
            "model's prediction.", "",
            *(f"![loss landscape]({self._link(p)})" for p in sorted(self.figures.glob("landscape_*.png"))), "",
            "Fig. 1, the map accumulated along the supervised model's trajectory, coloured by time "
            f"([PLY]({self._link(next(self.figures.glob('map_*.ply')))})):", "",
            *(f"![map]({self._link(p)})" for p in sorted(self.figures.glob("map_*.png"))), "",
        ]

    def _link(self, path: Path) -> str:
        return str(Path(path).relative_to(self.out))


KISS_NOTE = ("KISS-ICP runs as `kiss_icp_pipeline --dataloader kitti` does: its default configuration (max range "
             "100 m, voxel 1 m, deskew on), its KITTI scan correction, and no per-point timestamps (so no deskewing).")
NO_KISS_NOTE = "KISS-ICP is not in the table: it needs the `kiss` extra (`pip install 'deeplo[kiss]'`)."
SCORES = {"t_rel": "t_rel (%)", "t_pair": "per-pair t err (m)", "r_pair": "per-pair r err (deg)"}


def _scores(numbers: dict) -> dict[str, float]:
    """t_rel and the mean per-pair (RPE over one frame) errors of a method's numbers on one sequence."""
    return {"t_rel": numbers["t_rel"], "t_pair": numbers["rpe"]["translation"]["mean"], "r_pair": numbers["rpe"]["rotation"]["mean"]}


def _number(record: dict, key: str, digits: int) -> str:
    """A logged value for a table cell ("-" when it was not logged, e.g. no epoch completed)."""
    return f"{record[key]:.{digits}f}" if key in record else "-"


def _fields(size: DemoSize) -> str:
    return ", ".join(f"{key} {value}" for key, value in asdict(size).items())
