"""The README's Oxford RobotCar command sequence (KITTI training, `--init-from` transfer, inference, Table II) runs as
written on generated data: only the data names and the training budget are the test's."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from click.testing import CliRunner

from deeplo.synth.sample import HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL
from pipelines.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"
NAMES = {"TRAIN": "00", "LONG": ROBOTCAR_TRAVERSAL, "TESTS": HELD_OUT_TRAVERSAL}  # the generated sample's
BUDGET = ["--max-steps", "1", "--batch-size", "2", "--width", "8", "--device", "cpu"]


def block_commands(heading: str) -> list[list[str]]:
    """The `pipe` commands of the README's first bash block under ``heading``, variables set to the generated names."""
    section = README.read_text().split(heading, 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.DOTALL).group(1).replace("\\\n", " ")
    commands = []
    for line in block.splitlines():
        if line.startswith("pipe "):
            for name, value in NAMES.items():
                line = line.replace(f"${name}", value)
            commands.append(shlex.split(line, comments=True)[1:])
    return commands


def oxford_commands() -> list[list[str]]:
    """The KITTI block's ingest and training (in both modes, as the README says) and then the Oxford block."""
    kitti = {c[0]: c for c in block_commands("## KITTI") if c[0] in ("ingest-kitti", "train")}
    for command in kitti.values():
        command[command.index("--sequences") + 1] = NAMES["TRAIN"]  # the sample holds 00 alone
    unsupervised = [{"sup": "uns", "runs/kitti-sup": "runs/kitti-uns"}.get(a, a) for a in kitti["train"]]
    return [kitti["ingest-kitti"], kitti["train"], unsupervised, *block_commands("## Oxford RobotCar")]


def test_readme_oxford_sequence_runs_as_written(tmp_path, monkeypatch):
    commands = oxford_commands()
    assert [c[0] for c in commands] == [
        "ingest-kitti",
        "train",
        "train",
        "build-oxford-submaps",
        "train",
        "train",
        "infer",
        "infer",
        "infer",
        "infer",
        "evaluate",
    ]
    assert all("--allow-other-maps" not in c for c in commands)
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(
        main,
        [
            "make-sample",
            "--out",
            "sample",
            "--frames",
            6,
            "--held-out-frames",
            0,
            "--robotcar-length",
            100,
            "--held-out-robotcar-length",
            100,
            "--seed",
            2,
        ],
    )
    assert result.exit_code == 0, result.output
    Path("data/kitti").mkdir(parents=True)
    Path("sample/kitti").rename("data/kitti/dataset")
    Path("sample/robotcar").rename("data/robotcar")
    for command in commands:
        result = runner.invoke(main, [str(a) for a in command + (BUDGET if command[0] == "train" else [])])
        assert result.exit_code == 0, f"pipe {shlex.join(command)}:\n{result.output[-2000:]}"
        if "--init-from" in command:
            assert (
                "init_from: " in result.output
                and "its weights start the training on the new projection" in result.output
            )
    assert f"| {HELD_OUT_TRAVERSAL} |" in Path("eval/oxford/table.md").read_text()
