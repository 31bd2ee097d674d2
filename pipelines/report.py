"""The demo's ``report.md``: the verdicts, the tables, training, speeds, figures and step times, with links."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from deeplo.synth.sample import HELD_OUT_SEQUENCE, HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL

if TYPE_CHECKING:
    from pipelines.demo_outputs import DemoOutputs, DemoSize


class Report:
    """The report of a finished demo: ``recipe`` trained its models, ``refine`` iterations refined the Oxford ones, and
    ``baselines`` (method name -> baseline) are what DeepLO is measured against."""

    def __init__(
        self,
        demo: DemoOutputs,
        recipe: str,
        refine: int,
        baselines: Mapping[str, str],
        controls: tuple[str, str],
        refined: str,
    ) -> None:
        """``controls``: the names of the alignment alone and of the untrained network; ``refined``: the suffix of a
        method refined at test time."""
        self.out, self.size_name, self.size = demo.out, demo.size_name, demo.size
        self.runs, self.evaluations, self.figures = demo.runs, demo.evaluations, demo.figures
        self.timings, self.speeds, self.methods = demo.timings, demo.speeds, demo.methods
        self.recipe, self.refine, self.baselines = recipe, refine, baselines
        (self.alignment, self.untrained), self.refined = controls, refined

    def write(self) -> Path:
        """``report.md``: the verdict, the tables, training, speeds, figures and step times, with links."""
        lines = [
            "# deeplo demo report",
            "",
            f"Generated data (`pipe make-sample`), size `{self.size_name}` ({_fields(self.size)}); "
            f"total {sum(self.timings.values()):.0f} s on this machine. Training recipe `{self.recipe}` "
            f"(`data_catalog.yaml`), {self.size.steps} steps of batch {self.size.batch_size} per KITTI model, "
            f"{self.size.finetune_steps} to fine-tune on Oxford; no validation set, the models are their last weights.",
            "",
        ]
        lines += self._verdict_section() + self._oxford_verdict_section()
        lines += self._evaluation_section(
            "kitti", f"KITTI-format held-out sequence {HELD_OUT_SEQUENCE} (camera-0 frame)"
        )
        lines += self._oxford_section()
        lines += self._training_section() + self._figures_section()
        lines += [
            "## Steps",
            "",
            "| Step | Seconds |",
            "| --- | ---: |",
            *(f"| {name} | {seconds:.1f} |" for name, seconds in self.timings.items()),
            "",
        ]
        report = self.out / "report.md"
        report.write_text("\n".join(lines))
        return report

    def _verdict_section(self) -> list[str]:
        """Whether each DeepLO model is ahead of its controls and of the better baseline on 01, in t_rel and per-pair
        errors."""
        methods = json.loads((self.evaluations / "kitti" / "metrics.json").read_text())["methods"]
        scores = {method: _scores(numbers["sequences"][HELD_OUT_SEQUENCE]) for method, numbers in methods.items()}
        lines = [
            f"## Does the trained network add to what it is given, on the held-out sequence {HELD_OUT_SEQUENCE}?",
            "",
            f"Sequence {HELD_OUT_SEQUENCE} is another seed than the training drive. {self._controls_text()} Each "
            '"ahead" column: yes when the model\'s error is lower in all three scores.',
            "",
            "| Method | " + " | ".join(SCORES.values()) + " | " + " | ".join(self._verdict_heads()) + " |",
            "| --- |" + " ---: |" * (len(SCORES) + 3),
        ]
        verdicts = {}
        for method, score in scores.items():
            if self._trained(method):
                verdicts[method] = self._verdicts(method, {m: [s[k] for k in SCORES] for m, s in scores.items()})
            cells = [f"{score[k]:.3f}" for k in SCORES] + (
                ["yes" if v else "no" for v in verdicts[method]] if method in verdicts else ["-"] * 3
            )
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        return lines + ["", self._verdict_text(verdicts), ""]

    def _oxford_verdict_section(self) -> list[str]:
        """Whether DeepLO-S and DeepLO-U are ahead of their controls, of the better of identity and constant velocity,
        and of StereoVO, in ATE on the held-out traversal; with the relative translation and heading errors."""
        traversal = json.loads((self.evaluations / "oxford" / "metrics.json").read_text())["traversals"][
            HELD_OUT_TRAVERSAL
        ]
        methods = traversal["methods"]
        ate = {method: numbers["absolute_errors"]["trans_m"]["rmse"] for method, numbers in methods.items()}
        lengths = " / ".join(f"{float(length):.0f}" for length in next(iter(methods.values()))["subtraj_lengths_m"])
        lines = [
            f"## Does the trained network add to what it is given, on the held-out traversal {HELD_OUT_TRAVERSAL}?",
            "",
            "ATE RMSE (m) after SE(3) alignment; relative errors: the median per sub-trajectory length "
            f'({lengths} m). {self._controls_text()} "{self.refined.strip()}": that start refined at test time '
            f"(`pipe infer --refine {self.refine}`), and compared with the controls refined the same way.",
            "",
            "| Method | ATE RMSE (m) | Translation error (%) | Heading error (deg) | "
            + " | ".join(self._verdict_heads())
            + " | Ahead of StereoVO |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        verdicts = {}
        for method, numbers in methods.items():
            medians = {
                metric: " / ".join(
                    f"{errors[metric]['median']:.{digits}f}" for errors in numbers["relative_errors"].values()
                )
                for metric, digits in (("trans_perc", 1), ("yaw", 2))
            }
            cells = ["-"] * 4
            if self._trained(method):
                verdicts[method] = self._verdicts(method, {m: [value] for m, value in ate.items()})
                cells = ["yes" if v else "no" for v in (*verdicts[method], ate[method] < ate["StereoVO"])]
            lines.append(
                f"| {method} | {ate[method]:.2f} | {medians['trans_perc']} | {medians['yaw']} | "
                + " | ".join(cells)
                + " |"
            )
        return lines + ["", self._verdict_text(verdicts), ""]

    def _controls_text(self) -> str:
        return (
            f'The controls on the same pairs: "{self.alignment}" is the turn, forward step and tilt the '
            f"`{self.recipe}` "
            f"recipe's alignment reads from the maps before any network (`pipe infer --baseline alignment`); "
            f'"{self.untrained}" is the same network as initialised (`pipe train --max-steps 0`), with that '
            "alignment; the baselines are identity and constant velocity (the mean ground-truth motion)."
        )

    def _verdict_heads(self) -> list[str]:
        return [
            f"Ahead of {self.alignment.lower()}",
            f"Ahead of {self.untrained.replace('DeepLO', 'the network')}",
            "Ahead of identity and constant velocity",
        ]

    def _trained(self, method: str) -> bool:
        return method.startswith("DeepLO") and not method.startswith(self.untrained)

    def _verdicts(self, method: str, errors: Mapping[str, list[float]]) -> tuple[bool, bool, bool]:
        """Whether ``method``'s errors are all below the alignment alone's, the untrained network's and the better
        baseline's (the controls refined as ``method`` is, where it is)."""
        suffix = self.refined if method.endswith(self.refined) else ""

        def ahead(*others: str) -> bool:
            present = [errors[o] for o in others if o in errors]
            return bool(present) and all(mine < min(o[i] for o in present) for i, mine in enumerate(errors[method]))

        baselines = [b + suffix if b + suffix in errors else b for b in self.baselines]
        return ahead(self.alignment + suffix), ahead(self.untrained + suffix), ahead(*baselines)

    def _verdict_text(self, verdicts: Mapping[str, tuple[bool, bool, bool]]) -> str:
        ahead = [method for method, (aligned, *_) in verdicts.items() if aligned]
        behind = [method for method in verdicts if method not in ahead]
        text = (
            f"Ahead of {self.alignment.lower()}: {', '.join(ahead) or 'none'}. "
            f"Not ahead of it: {', '.join(behind) or 'none'}"
        )
        if behind:
            text += (
                f" (at this size: {self.size.steps} steps a KITTI model, {self.size.finetune_steps} fine-tune steps); "
                "docs/results.md gives the held-out checks at larger budgets with the same controls"
            )
        return text + "."

    def _evaluation_section(self, dataset: str, title: str) -> list[str]:
        folder = self.evaluations / dataset
        plots = sorted(folder.glob("*.png"))
        return [
            f"## {title}",
            "",
            "KITTI devkit metric (Table I layout): t_rel in %, r_rel in deg/100 m; "
            "n/a where the sequence is shorter than the shortest segment (100 m).",
            "",
            (folder / "table.md").read_text(),
            KISS_NOTE if "KISS-ICP" in self.methods[dataset] else NO_KISS_NOTE,
            "",
            "ATE and RPE after SE(3) alignment:",
            "",
            (folder / "ate_rpe.md").read_text(),
            f"Numbers: [metrics.json]({self._link(folder / 'metrics.json')}), "
            f"[table.csv]({self._link(folder / 'table.csv')}). "
            f"Inference speed: {self._speeds(dataset)}.",
            "",
            *(f"![{p.stem}]({self._link(p)})" for p in plots if not p.stem.startswith("frame_errors")),
            "",
            "Per-frame errors: "
            + ", ".join(f"[{p.stem}]({self._link(p)})" for p in plots if p.stem.startswith("frame_errors")),
            "",
        ]

    def _oxford_section(self) -> list[str]:
        folder = self.evaluations / "oxford"
        return [
            f"## RobotCar-format held-out traversal {HELD_OUT_TRAVERSAL}: Table II and Fig. 7",
            "",
            f"80 m submaps; DeepLO-S and DeepLO-U are the KITTI models fine-tuned on traversal {ROBOTCAR_TRAVERSAL} "
            '(supervised on its INS poses / unsupervised); "+ refine": each pair\'s predicted motion refined by '
            "test-time "
            f"refinement on the pair's submaps (`pipe infer --refine {self.refine}`). StereoVO is the traversal's own "
            "`vo/vo.csv`. Metrics of the "
            "trajectory-evaluation tutorial (Zhang & Scaramuzza), SE(3) alignment.",
            "",
            (folder / "table.md").read_text(),
            f"Numbers: [metrics.json]({self._link(folder / 'metrics.json')}). Inference speed: "
            f"{self._speeds('oxford')}.",
            "",
            *(f"![{p.stem}]({self._link(p)})" for p in sorted(folder.glob("*.png"))),
            "",
        ]

    def _speeds(self, dataset: str) -> str:
        return ", ".join(f"{m} {s:.1f} frames/s" for m, s in self.speeds[dataset].items() if s is not None)

    def _training_section(self) -> list[str]:
        lines = [
            "## Training",
            "",
            "| Run | Steps | Last loss (balanced) | Terms of the last logged batch |",
            "| --- | ---: | ---: | --- |",
        ]
        for run in sorted(self.runs.iterdir()):
            records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
            loss = next((r for r in reversed(records) if "loss" in r), {})
            terms = ", ".join(f"{k} {loss[k]:.3f}" for k in ("t", "r", "icp", "fov") if k in loss)
            lines.append(
                f"| [{run.name}]({self._link(run / 'config.json')}) | {loss.get('step', '-')} | "
                f"{_number(loss, 'loss', 3)} | {terms} |"
            )
        return lines + [
            "",
            "Why a balanced loss goes negative: each term L adds L * exp(-s) + s, with a learned log-weight "
            "s that starts at -3; that is below zero whenever L * exp(-s) < -s (s < 0 and a small loss), "
            "so a negative total is expected. The terms beside it are the losses before weighting.",
            "",
        ]

    def _figures_section(self) -> list[str]:
        landscape = json.loads(next(self.figures.glob("landscape_*.json")).read_text())
        minimum = ", ".join(f"{axis} {value:+.3g}" for axis, value in landscape["minimum"].items())
        return [
            "## Figures",
            "",
            "Fig. 2, input maps (range-coloured vertex map, normal map as RGB):",
            "",
            f"![KITTI maps]({self._link(self.figures / 'kitti_maps.png')})",
            "",
            f"![Oxford submap]({self._link(self.figures / 'oxford_submap.png')})",
            "",
            f"Fig. 5, unsupervised loss around the ground truth of pair {landscape['pair']}: minimum per axis at "
            f"{minimum} "
            "(m, deg) from the ground truth (the open circles); the dashed lines and crosses are the identity and the "
            "supervised "
            "model's prediction.",
            "",
            *(f"![loss landscape]({self._link(p)})" for p in sorted(self.figures.glob("landscape_*.png"))),
            "",
            "Fig. 1, the map accumulated along the supervised model's trajectory, coloured by time "
            f"([PLY]({self._link(next(self.figures.glob('map_*.ply')))})):",
            "",
            *(f"![map]({self._link(p)})" for p in sorted(self.figures.glob("map_*.png"))),
            "",
        ]

    def _link(self, path: Path) -> str:
        return str(Path(path).relative_to(self.out))


KISS_NOTE = (
    "KISS-ICP runs as `kiss_icp_pipeline --dataloader kitti` does: its default configuration (max range "
    "100 m, voxel 1 m, deskew on), its KITTI scan correction, and no per-point timestamps (so no deskewing)."
)
NO_KISS_NOTE = "KISS-ICP is not in the table: it needs the `kiss` extra (`pip install 'deeplo[kiss]'`)."
SCORES = {"t_rel": "t_rel (%)", "t_pair": "per-pair t err (m)", "r_pair": "per-pair r err (deg)"}


def _scores(numbers: dict) -> dict[str, float]:
    """t_rel and the mean per-pair (RPE over one frame) errors of a method's numbers on one sequence."""
    return {
        "t_rel": numbers["t_rel"],
        "t_pair": numbers["rpe"]["translation"]["mean"],
        "r_pair": numbers["rpe"]["rotation"]["mean"],
    }


def _number(record: dict, key: str, digits: int) -> str:
    """A logged value for a table cell ("-" when it was not logged, e.g. no epoch completed)."""
    return f"{record[key]:.{digits}f}" if key in record else "-"


def _fields(size: DemoSize) -> str:
    return ", ".join(f"{key} {value}" for key, value in asdict(size).items())
