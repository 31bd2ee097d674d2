"""`pipe demo --small` end to end: every stage runs and report.md holds the tables and links to the figures."""

from __future__ import annotations

import re

import pytest
from click.testing import CliRunner

from deeplo.odometry.baselines import kiss_icp_available
from pipelines import demo
from pipelines.cli import main
from pipelines.report import KISS_NOTE

if demo.command.name not in main.commands:  # until pipelines/cli.py registers it
    main.add_command(demo.command)


@pytest.mark.slow
def test_small_demo_writes_the_report(tmp_path):
    result = CliRunner().invoke(main, ["demo", "--out", str(tmp_path), "--small"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    report = (tmp_path / "report.md").read_text()
    assert f"demo: report in {tmp_path / 'report.md'}" in result.output
    for method in ("DeepLO (sup)", "DeepLO (uns)", "Identity", "Constant velocity"):
        assert re.search(rf"^\| {re.escape(method)} \| [\d.]+ \| [\d.]+ \|", report, re.MULTILINE), method
    assert "| Method | 01 t_rel | 01 r_rel | overall t_rel | overall r_rel |" in report
    verdict = re.findall(
        r"^\| (DeepLO \(\w+\)) \| [\d.]+ \| [\d.]+ \| [\d.]+ \|( (yes|no) \|){3}$", report, re.MULTILINE
    )
    assert [method for method, *_ in verdict] == ["DeepLO (sup)", "DeepLO (uns)"]
    for control in ("DeepLO untrained", "Alignment alone"):  # the controls of every DeepLO row, on both datasets
        assert re.search(rf"^\| {control} \| [\d.]+ \| [\d.]+ \| [\d.]+ \| - \| - \| - \|$", report, re.MULTILINE), (
            control
        )
    oxford = re.findall(
        r"^\| (DeepLO-[SU](?: \+ refine)?) \| [\d.]+ \| [\d./ ]+ \| [\d./ ]+ \|( (yes|no) \|){4}$", report, re.MULTILINE
    )
    assert [method for method, *_ in oxford] == ["DeepLO-S", "DeepLO-U", "DeepLO-S + refine", "DeepLO-U + refine"]
    starts = ("DeepLO untrained", "Alignment alone", "Constant velocity")
    for reference in ("StereoVO", "Identity", *starts, *(f"{start} \\+ refine" for start in starts)):
        assert re.search(rf"^\| {reference} \| [\d.]+ \| [\d./ ]+ \| [\d./ ]+ \|( - \|){{4}}$", report, re.MULTILINE), (
            reference
        )
    assert (
        "| Traversal | Type | StereoVO | DeepLO-S | DeepLO-U | DeepLO untrained | Alignment alone | Identity |"
        in report
    )
    assert re.search(r"^\| 2014-06-25-16-22-15 \| Short \|( [\d.]+ \|){12}$", report, re.MULTILINE)  # Table II
    links = re.findall(r"\]\(([^)]+)\)", report)
    assert sum(link.endswith(".png") for link in links) >= 10
    for link in links:
        assert (tmp_path / link).is_file(), link
    for figure in (
        "figures/kitti_maps.png",
        "figures/oxford_submap.png",
        "figures/map_01.png",
        "evaluation/kitti/trajectories_01.png",
        "evaluation/oxford/trajectories_2014-06-25-16-22-15.png",
        "evaluation/oxford/relative_errors_2014-06-25-16-22-15.png",
    ):
        assert figure in links
    assert any(link.startswith("figures/landscape_01_") and link.endswith(".png") for link in links)
    assert (KISS_NOTE in report) == kiss_icp_available()  # how the KISS-ICP reference ran, where it ran
