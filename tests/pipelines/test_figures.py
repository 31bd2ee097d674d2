"""`pipe loss-landscape`, `pipe show` and `pipe map` on a small generated sample."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from deeplo.config.model import ModelConfig
from deeplo.evaluate.trajectories import group_poses, write_trajectory
from deeplo.figures.cloud import voxel_subsample
from deeplo.network.model import DeepLO
from pipelines import figures
from pipelines.cli import main
from tests.helpers.cli import run
from tests.helpers.figures import read_ply

for figure_command in figures.commands:  # until pipelines/cli.py registers them
    if figure_command.name not in main.commands:
        main.add_command(figure_command)

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def sample_store(tmp_path_factory) -> str:
    folder = tmp_path_factory.mktemp("sample")
    run("make-sample", "--out", folder, "--frames", 30, "--held-out-frames", 0)
    url = str(folder / "kitti.zarr")
    run("ingest-kitti", "--root", folder / "kitti", "--sequences", "00", "--out", url, "--dask-workers", 1)
    return url


def test_landscape_minimum_is_at_the_ground_truth(sample_store, tmp_path):
    pair = 25  # moving at speed
    run(
        "loss-landscape",
        "--data",
        sample_store,
        "--sequences",
        "00",
        "--pair",
        pair,
        "--around",
        "gt",
        "--range",
        "0.2,1.0",
        "--step",
        "0.01,0.05",
        "--slice-points",
        7,
        "--out",
        tmp_path,
    )
    stem = tmp_path / f"landscape_00_{pair:06d}"
    rows = list(csv.DictReader(stem.with_suffix(".csv").open()))
    assert list(rows[0])[:7] == ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "loss"]
    assert len(rows) == 3 * 41 + 3 * 41 + 2 * 7 * 7
    for k, axis in enumerate(["dx", "dy", "dz", "droll", "dpitch", "dyaw"]):
        sweep = [r for r in rows if r["kind"] == axis]
        best = min(sweep, key=lambda r: float(r["loss"]))
        assert abs(float(best[axis])) <= (0.03 if k < 3 else 0.1), (axis, best)
    summary = json.loads(stem.with_suffix(".json").read_text())
    assert set(summary["minimum"]) == {"dx", "dy", "dz", "droll", "dpitch", "dyaw"}
    assert "identity" in summary["marks"]
    assert stem.with_suffix(".png").read_bytes()[:8] == PNG


def test_landscape_around_a_prediction(sample_store, tmp_path):
    config = ModelConfig(width=8, feature=32, hidden=16)
    torch.save({"model": DeepLO(config).state_dict(), "architecture": config.as_dict()}, tmp_path / "model.pt")
    run(
        "loss-landscape",
        "--data",
        sample_store,
        "--sequences",
        "00",
        "--pair",
        3,
        "--checkpoint",
        tmp_path / "model.pt",
        "--around",
        "pred",
        "--range",
        "0.1,0.5",
        "--step",
        "0.05,0.25",
        "--slices",
        "",
        "--device",
        "cpu",
        "--out",
        tmp_path,
    )
    summary = json.loads((tmp_path / "landscape_00_000003.json").read_text())
    assert summary["around"] == "pred" and set(summary["marks"]) == {"gt", "identity"}


def test_show_writes_png(sample_store, tmp_path):
    run("show", "--data", sample_store, "--sequences", "00", "--frame", 5, "--out", tmp_path / "maps.png")
    assert (tmp_path / "maps.png").read_bytes()[:8] == PNG


def test_map_writes_ply_and_png(sample_store, tmp_path):
    group = group_poses(sample_store, "00")
    write_trajectory(tmp_path / "gt", group, np.linalg.inv(group.ground_truth[0]) @ group.ground_truth)
    run(
        "map",
        "--pred",
        tmp_path / "gt",
        "--data",
        sample_store,
        "--sequences",
        "00",
        "--every",
        3,  # DIR: its 00.txt
        "--voxel",
        0.3,
        "--out",
        tmp_path / "map",
    )
    header, vertices = read_ply(tmp_path / "map" / "map_00.ply")
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    count = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    assert count == len(vertices) > 1000
    assert np.isfinite(vertices["x"]).all() and vertices["z"].min() < 0.0  # the ground, below the sensor
    colours = np.column_stack([vertices["red"], vertices["green"], vertices["blue"]])
    assert len(np.unique(colours, axis=0)) > 3  # coloured by time
    points = np.column_stack([vertices["x"], vertices["y"], vertices["z"]]).astype(np.float64)
    assert len(voxel_subsample(points, 0.3)) > 0.95 * len(points)  # about one point per voxel
    assert (tmp_path / "map" / "map_00.png").read_bytes()[:8] == PNG
