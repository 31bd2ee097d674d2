"""Every input value is checked where it enters: poses, calibration, timestamps, scan names, sequence lists,
traversal names, scans that cannot be read; each is one line naming the file."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import click
import numpy as np
import pytest

from tests.helpers.faults import last_line, pipe

POSES = "poses/00.txt"


def edit_line(path: Path, number: int, change) -> None:
    """Replace line ``number`` (1-based) of a text file by ``change(fields)``."""
    lines = path.read_text().splitlines()
    lines[number - 1] = " ".join(change(lines[number - 1].split()))
    path.write_text("\n".join(lines) + "\n")


def scaled(fields: list[str]) -> list[str]:
    pose = np.reshape([float(f) for f in fields], (3, 4))
    pose[:, :3] *= 2
    return [f"{v:.6e}" for v in pose.ravel()]


def sheared(fields: list[str]) -> list[str]:
    pose = np.reshape([float(f) for f in fields], (3, 4))
    pose[0, 1] += 0.2
    return [f"{v:.6e}" for v in pose.ravel()]


def every_reader(catalog: Path, root: Path, tmp_path: Path, evaluate: bool = True) -> dict:
    """ingest-kitti, odometry and (where the poses are what is damaged) evaluate of the same files."""
    results = {
        "ingest": pipe(
            "--catalog", catalog, "ingest-kitti", "--root", root, "--sequences", "00", "--out", tmp_path / "s.zarr"
        ),
        "odometry": pipe(
            "--catalog", catalog, "odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "o"
        ),
    }
    if evaluate:
        results["evaluate"] = pipe(
            "evaluate", "--pred", root / "poses", "--data", root / "poses", "--sequences", "00", "--out", tmp_path / "e"
        )
    return results


def assert_one_line(results: dict, expected: str) -> None:
    for name, result in results.items():
        assert result.exit_code == 1 and "Traceback" not in result.output, (name, result.output)
        assert last_line(result) == expected, (name, last_line(result))


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (scaled, "rotation is not orthonormal (R^T R differs from I by 3, more than 0.001; determinant 8)"),
        (sheared, "rotation is not orthonormal"),
    ],
)
def test_a_pose_whose_rotation_is_scaled_or_sheared_is_refused_in_every_reader(
    catalog, root, tmp_path, change, problem
):
    edit_line(root / POSES, 4, change)
    results = every_reader(catalog, root, tmp_path)
    for name, result in results.items():
        assert result.exit_code == 1 and "Traceback" not in result.output, (name, result.output)
        assert last_line(result).startswith(f"Error: {root / POSES}:4: pose of frame 3: {problem}"), (
            name,
            last_line(result),
        )
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize(
    ("tr", "problem"),
    [
        ("nan " * 12, "{calib}:5: non-finite number (nan or inf) in 'Tr'"),
        (
            "0 " * 12,
            "{calib}: 'Tr' (Velodyne to camera 0) is no rigid motion: its rotation is singular (determinant 0)",
        ),
    ],
)
def test_a_non_finite_or_singular_calibration_is_one_line_naming_the_file(catalog, root, tmp_path, tr, problem):
    calib = root / "sequences/00/calib.txt"
    lines = [line if not line.startswith("Tr") else f"Tr: {tr}" for line in calib.read_text().splitlines()]
    calib.write_text("\n".join(lines) + "\n")
    assert_one_line(every_reader(catalog, root, tmp_path, evaluate=False), "Error: " + problem.format(calib=calib))


@pytest.mark.parametrize(("disorder", "line"), [("swapped", 4), ("repeated", 4)])
def test_timestamps_out_of_order_are_refused_naming_the_line(catalog, root, tmp_path, disorder, line):
    times = root / "sequences/00/times.txt"
    lines = times.read_text().splitlines()
    if disorder == "swapped":
        lines[2], lines[3] = lines[3], lines[2]
    else:
        lines[3] = lines[2]
    times.write_text("\n".join(lines) + "\n")
    previous, late = float(lines[line - 2]), float(lines[line - 1])
    assert_one_line(
        every_reader(catalog, root, tmp_path, evaluate=False),
        f"Error: {times}:{line}: timestamp {late!r} is not after the previous line's {previous!r} "
        "(times must strictly increase)",
    )


def test_a_scan_not_named_by_six_digits_is_refused(catalog, root, tmp_path):
    scan = root / "sequences/00/velodyne/000003.bin"
    shutil.copy(scan, scan.with_name("3.bin"))  # a second file for frame 3
    assert_one_line(
        every_reader(catalog, root, tmp_path, evaluate=False),
        f"Error: {scan.with_name('3.bin')}: scan name is not a six-digit frame number NNNNNN.bin",
    )


def test_an_empty_sequence_list_is_refused_not_read_as_none_given(catalog, root, tmp_path):
    for command in ("ingest-kitti", "odometry"):
        result = pipe("--catalog", catalog, command, "--root", root, "--sequences", "", "--out", tmp_path / command)
        assert result.exit_code == 2 and "Invalid value for --sequences: no sequence given" in result.output, (
            result.output
        )
        assert not (tmp_path / command).exists()


def test_sequence_ranges_are_checked_against_what_exists_and_repeats_are_used_once(kitti_root, catalog, done_store):
    from pipelines.options import parse_sequences

    started = time.perf_counter()
    result = pipe("verify", "--data", done_store, "--sequences", "00-99999999")
    assert result.exit_code == 2 and "01 of '00-99999999' is not there (there are 1: 00)" in result.output
    result = pipe(
        "--catalog",
        catalog,
        "ingest-kitti",
        "--root",
        kitti_root,
        "--sequences",
        "00-99999999",
        "--out",
        done_store.parent / "never.zarr",
    )
    assert result.exit_code == 2 and "01 of '00-99999999' is not there (there are 1: 00)" in result.output
    assert time.perf_counter() - started < 20 and not (done_store.parent / "never.zarr").exists()
    with pytest.raises(click.BadParameter, match="names 100000000 sequences, more than 10000"):
        parse_sequences("00-99999999")
    assert parse_sequences("00,00,00-01,01") == ["00", "01"]
    verified = pipe("verify", "--data", done_store, "--sequences", "00,00")
    assert verified.exit_code == 0 and len(verified.output.strip().splitlines()) == 1


def test_a_traversal_outside_the_root_is_refused_and_nothing_is_written(tmp_path):
    (tmp_path / "robotcar").mkdir()
    (tmp_path / "elsewhere" / "NAME").mkdir(parents=True)
    result = pipe(
        "build-oxford-submaps",
        "--root",
        tmp_path / "robotcar",
        "--sequences",
        "../elsewhere/NAME",
        "--out",
        tmp_path / "o.zarr",
    )
    assert result.exit_code == 1 and last_line(result) == (
        f"Error: {tmp_path / 'robotcar'}: traversal '../elsewhere/NAME' is not a folder name: traversals are folders "
        "of "
        "--root itself, never paths outside it"
    )
    assert not (tmp_path / "o.zarr").exists()


def test_a_self_looping_symbolic_link_as_a_scan_is_one_line(kitti_root, catalog, tmp_path):
    root = tmp_path / "dataset"
    subprocess.run(["cp", "-r", str(kitti_root), str(root)], check=True)
    scan = root / "sequences/00/velodyne/000003.bin"
    scan.unlink()
    scan.symlink_to(scan)
    for command in (["odometry", "--out", tmp_path / "o"], ["ingest-kitti", "--out", tmp_path / "s.zarr"]):
        result = pipe("--catalog", catalog, *command, "--root", root, "--sequences", "00")
        assert (
            result.exit_code == 1
            and last_line(result) == f"Error: {scan}: cannot be read (Too many levels of symbolic links)"
        )
