"""Damage anywhere in a store is named: metadata out of what deeplo writes, a damaged or missing chunk, a
group replaced by a file, a damaged metadata file; by `pipe verify` and by every reader."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import zarr

from tests.helpers.faults import infer, ingest, last_line, pipe, train


def damage_metadata(store: Path, array: str, **changes) -> None:
    """Edit an array's ``zarr.json`` (shape, chunk grid) and consolidate the store's metadata again."""
    path = store / "00" / array / "zarr.json"
    metadata = json.loads(path.read_text())
    if "shape" in changes:
        metadata["shape"] = changes["shape"]
    if "chunks" in changes:
        metadata["chunk_grid"]["configuration"]["chunk_shape"] = changes["chunks"]
    path.write_text(json.dumps(metadata))
    zarr.consolidate_metadata(str(store))


@pytest.mark.parametrize(
    ("array", "changes", "problem", "rebuild"),
    [
        ("done", {"shape": [10**12]}, "metadata claim 1000000000000 frames", True),
        (
            "vertex",
            {"chunks": [10**9, 3, 13, 180]},
            "vertex: shape (12, 3, 13, 180) in chunks (1000000000, 3, 13, 180) is not",
            False,
        ),
        (
            "pose",
            {"shape": [10**6, 4, 4]},
            "pose: shape (1000000, 4, 4) in chunks (12, 4, 4) is not what deeplo writes",
            False,
        ),
    ],
)
def test_store_metadata_out_of_what_deeplo_writes_are_one_line_in_every_stage(
    kitti_root, catalog, scheduler, done_store, tmp_path, array, changes, problem, rebuild
):
    store = tmp_path / "damaged.zarr"
    subprocess.run(["cp", "-r", str(done_store), str(store)], check=True)
    damage_metadata(store, array, **changes)
    results = {
        "verify": pipe("verify", "--data", store),
        "train": train("--data", f"{store}:00", "--out", tmp_path / "run", "--max-steps", 1),
        "infer": pipe("infer", "--baseline", "identity", "--data", f"{store}:00", "--out", tmp_path / "p"),
    }
    if rebuild:
        results["ingest"] = ingest(catalog, kitti_root, store, scheduler)
    for name, result in results.items():
        assert result.exit_code == 1 and "Traceback" not in result.output, (name, result.output)
        assert last_line(result).startswith(f"Error: {store}/00") and problem in last_line(result), (
            name,
            last_line(result),
        )
        assert last_line(result).endswith("the store's metadata are damaged: rebuild the group (--overwrite)")
    if rebuild:  # the ingest refused to resume such a group; --overwrite rebuilds it
        assert ingest(catalog, kitti_root, store, scheduler, "--overwrite").exit_code == 0
        assert pipe("verify", "--data", store).exit_code == 0


def test_verify_and_readers_name_a_damaged_pose_chunk_and_every_missing_chunk(store, tmp_path):
    pose = store / "00/pose/c/0/0/0"
    damaged = bytearray(pose.read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    pose.write_bytes(bytes(damaged))
    for array in ("timestamp", "source_index"):
        (store / "00" / array / "c" / "0").unlink()
    (store / "00/occupied/c/1").unlink()
    (store / "stray.txt").write_text("not a group")
    result = pipe("verify", "--data", store)
    assert result.exit_code == 1
    for line in (
        "frames 0-11 pose: chunk does not decode (crc32c checksum mismatch)",
        "frames 0-11 timestamp: chunk missing",
        "frames 0-11 source_index: chunk missing",
        "frames 4-7 occupied: chunk missing",
        f"{store / 'stray.txt'}: not part of the store",
    ):
        assert line in result.output, (line, result.output)
    expected = (
        f"Error: {store}/00: frames 0-11 pose: chunk does not decode (crc32c checksum mismatch); rebuild the group"
    )
    for reader in (
        infer(store, tmp_path / "p"),
        pipe("evaluate", "--pred", tmp_path, "--data", f"{store}:00", "--out", tmp_path / "e"),
    ):
        assert reader.exit_code == 1 and "Traceback" not in reader.output and last_line(reader).startswith(expected)


def test_a_group_replaced_by_a_file_is_found_by_verify_and_refused_by_readers(store, tmp_path):
    shutil.rmtree(store / "00")
    (store / "00").write_text("not a group")
    verified = pipe("verify", "--data", store)
    assert verified.exit_code == 1 and "summary metadata: 00 is listed but not in the store" in verified.output
    result = infer(store, tmp_path / "p")
    assert result.exit_code == 1 and last_line(result).startswith(
        f"Error: {store}/00: the store's summary metadata list this group, but its zarr.json is gone"
    )
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("metadata", ["00/zarr.json", "00/pose/zarr.json"])
def test_a_damaged_metadata_file_is_named(catalog, kitti_root, scheduler, store, metadata):
    path = store / metadata
    path.write_text(path.read_text()[:40])
    for result in (pipe("verify", "--data", store), ingest(catalog, kitti_root, store, scheduler)):
        assert result.exit_code == 1 and last_line(result).startswith(f"Error: {path}: damaged metadata file (not JSON")
