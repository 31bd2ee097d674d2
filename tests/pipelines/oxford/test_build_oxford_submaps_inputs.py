"""`pipe build-oxford-submaps` on bad input: each is one clear error and the store is untouched."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from deeplo.io.catalog import load_catalog
from tests.helpers import changed_catalog, tree_digest
from tests.helpers.robotcar import NAME, SHIPPED_EXTRINSICS, build


def truncate_scan(folder: Path) -> Path:
    path = sorted((folder / "lms_front").glob("*.bin"))[40]
    path.write_bytes(path.read_bytes()[:-5])
    return path


def remove_scan(folder: Path) -> Path:
    path = sorted((folder / "lms_front").glob("*.bin"))[40]
    path.unlink()
    return path


def _edit_line(path: Path, number: int, edit) -> Path:
    lines = path.read_text().splitlines()
    lines[number - 1] = edit(lines[number - 1])
    path.write_text("\n".join(lines) + "\n")
    return path


def malformed_ins_row(folder: Path) -> Path:
    return _edit_line(folder / "gps/ins.csv", 30, lambda line: line.replace(",", ",x", 6))


def short_ins_row(folder: Path) -> Path:
    return _edit_line(folder / "gps/ins.csv", 30, lambda line: ",".join(line.split(",")[:9]))


def missing_ins_column(folder: Path) -> Path:
    return _edit_line(folder / "gps/ins.csv", 1, lambda line: line.replace(",yaw", ",heading"))


def scan_times_out_of_order(folder: Path) -> Path:
    path = folder / "lms_front.timestamps"
    lines = path.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    path.write_text("\n".join(lines) + "\n")
    return path


def short_ins(folder: Path) -> Path:
    path = folder / "gps/ins.csv"
    path.write_text("\n".join(path.read_text().splitlines()[:200]) + "\n")  # 4 s: too short for a submap
    return path


def missing_traversal(folder: Path) -> Path:
    shutil.rmtree(folder)
    return folder


@pytest.mark.parametrize(
    ("corrupt", "problem"),
    [
        (truncate_scan, "not a multiple of 24"),
        (remove_scan, "scan listed in"),
        (malformed_ins_row, ":30: "),
        (short_ins_row, ":30: expected 15 fields"),
        (missing_ins_column, ":1: missing column(s) yaw"),
        (scan_times_out_of_order, ":12: timestamp"),
        (short_ins, "too short for one 20 m submap"),
        (missing_traversal, "traversal folder not found"),
    ],
)
def test_bad_input_is_one_clear_error_and_the_store_is_untouched(corrupt, problem, root, catalog, one_worker, tmp_path):
    copy = tmp_path / "robotcar"
    shutil.copytree(root, copy)
    culprit = corrupt(copy / NAME)
    store = tmp_path / "kept.zarr"
    shutil.copytree(one_worker[0], store)
    before = tree_digest(store)
    result = build(catalog, copy, store, "--dask-workers", "1", "--overwrite")
    assert result.exit_code != 0
    message = result.output.strip().splitlines()[-1]
    assert str(culprit) in message and problem in message, message
    assert tree_digest(store) == before


def test_missing_extrinsics_are_named(root, catalog, tmp_path):
    (tmp_path / "extrinsics").mkdir()
    shutil.copy(SHIPPED_EXTRINSICS / "ins.txt", tmp_path / "extrinsics")
    result = build(catalog, root, tmp_path / "s.zarr", "--extrinsics", str(tmp_path / "extrinsics"))
    assert result.exit_code != 0 and str(tmp_path / "extrinsics" / "lms_front.txt") in result.output
    assert not (tmp_path / "s.zarr").exists()


def test_a_catalog_without_oxford_section_still_serves_kitti(root, tmp_path):
    path = changed_catalog(lambda data: data.pop("oxford"), tmp_path, "kitti-only.yaml")
    assert "kitti" in load_catalog(path) and "oxford" not in load_catalog(path)
    result = build(path, root, tmp_path / "s.zarr")
    assert result.exit_code != 0 and "no oxford section" in result.output
