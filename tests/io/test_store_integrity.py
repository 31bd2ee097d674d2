"""Store integrity: map chunks carry crc32c; a missing or damaged chunk of a done frame is found by `pipe verify`,
by every reader (one line naming store, group and frame) and by the rerun of the ingest, which rewrites its block."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from torch.utils.data import DataLoader

from deeplo.config.model import ModelConfig
from deeplo.io import store
from deeplo.network.model import DeepLO
from deeplo.synth.kitti import write_kitti_sequence
from deeplo.training.data import FramePairs
from pipelines.cli import main
from tests.helpers import changed_catalog, tree_digest

TINY = ModelConfig(width=8, feature=32, hidden=16)


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def error_line(result) -> str:
    """The one line a refusing command ends with (exit 1, no traceback)."""
    assert result.exit_code == 1, (result.output, result.exception)
    assert "Traceback" not in result.output, result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    return line


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A generated sequence of 8 scans, ingested in blocks of 4, its catalog and a checkpoint for its maps."""
    folder = tmp_path_factory.mktemp("integrity")
    root = folder / "dataset"
    write_kitti_sequence(root, "00", n_frames=8, seed=5)
    catalog = changed_catalog(lambda data: data["kitti"]["store"].update(frames_per_block=4), folder, "catalog.yaml")
    url = folder / "kitti.zarr"
    result = invoke(
        "--catalog", catalog, "ingest-kitti", "--root", root, "--sequences", "00", "--out", url, "--dask-workers", 1
    )
    assert result.exit_code == 0, result.output
    layout = store.read_layout(store.open_group(str(url), "00"))
    checkpoint = folder / "model.pt"
    torch.save(
        {
            "model": DeepLO(TINY).state_dict(),
            "architecture": TINY.as_dict(),
            "projection": layout.projection.as_dict(),
            "normals": layout.normals.as_dict(),
        },
        checkpoint,
    )
    return {"root": root, "catalog": catalog, "url": url, "checkpoint": checkpoint}


@pytest.fixture
def damaged_copy(built, tmp_path) -> Path:
    copy = tmp_path / "kitti.zarr"
    shutil.copytree(built["url"], copy)
    return copy


def reingest(built, url: Path, *extra):
    return invoke(
        "--catalog",
        built["catalog"],
        "ingest-kitti",
        "--root",
        built["root"],
        "--sequences",
        "00",
        "--out",
        url,
        "--dask-workers",
        1,
        *extra,
    )


def test_map_chunks_carry_a_crc32c_checksum_and_the_store_verifies(built):
    group = store.open_group(str(built["url"]), "00")
    for name in store.MAP_ARRAYS:
        assert "crc32c" in [codec.to_dict()["name"] for codec in group[name].compressors]
    result = invoke("verify", "--data", built["url"])
    assert (
        result.exit_code == 0 and "8 done frames of 8, every chunk of every array present and intact" in result.output
    )


def test_a_deleted_chunk_is_found_by_verify_readers_and_the_rerun(built, damaged_copy, tmp_path):
    before = tree_digest(damaged_copy)
    (damaged_copy / "00/vertex/c/5/0/0/0").unlink()
    result = invoke("verify", "--data", damaged_copy, "--sequences", "00")
    assert result.exit_code == 1 and f"{damaged_copy}/00: frame 5 vertex: chunk missing" in result.output
    with pytest.raises(
        store.StoreError, match=r"00: 1 damaged map chunk\(s\) of done frames: frame 5 vertex: chunk missing"
    ):
        FramePairs([(str(damaged_copy), "00")])
    line = error_line(
        invoke(
            "train",
            "--data",
            f"{damaged_copy}:00",
            "--out",
            tmp_path / "run",
            "--mode",
            "sup",
            "--max-steps",
            1,
            "--loader-workers",
            0,
            "--device",
            "cpu",
            "--width",
            8,
        )
    )
    assert f"{damaged_copy}/00" in line and "frame 5 vertex: chunk missing" in line
    line = error_line(
        invoke(
            "infer",
            "--checkpoint",
            built["checkpoint"],
            "--data",
            damaged_copy,
            "--sequences",
            "00",
            "--out",
            tmp_path / "pred",
            "--device",
            "cpu",
        )
    )
    assert f"{damaged_copy}/00" in line and "frame 5 vertex: chunk missing" in line
    result = reingest(built, damaged_copy)
    assert result.exit_code == 0, result.output
    assert "frame 5 vertex: chunk missing; rewriting their blocks" in result.output and "4 to do" in result.output
    assert tree_digest(damaged_copy) == before
    assert invoke("verify", "--data", damaged_copy).exit_code == 0


def test_a_truncated_chunk_is_found_by_verify_readers_and_the_rerun(built, damaged_copy, tmp_path):
    before = tree_digest(damaged_copy)
    chunk = damaged_copy / "00/normal/c/2/0/0/0"
    chunk.write_bytes(chunk.read_bytes()[:-100])
    result = invoke("verify", "--data", damaged_copy)
    assert result.exit_code == 1 and "frame 2 normal: chunk does not decode (crc32c checksum mismatch)" in result.output
    pairs = FramePairs([(str(damaged_copy), "00")])
    with pytest.raises(store.StoreError, match="00: frame 2 normal: chunk does not decode"):
        next(iter(DataLoader(pairs, batch_size=8, num_workers=0)))
    line = error_line(
        invoke(
            "infer",
            "--checkpoint",
            built["checkpoint"],
            "--data",
            damaged_copy,
            "--sequences",
            "00",
            "--out",
            tmp_path / "pred",
            "--device",
            "cpu",
            "--loader-workers",
            1,
        )
    )  # read on a loader thread
    assert line == (
        f"Error: {damaged_copy}/00: frame 2 normal: chunk does not decode (crc32c checksum mismatch); "
        "rerun the stage that built the store to rewrite it"
    )
    result = reingest(built, damaged_copy)
    assert result.exit_code == 0 and "frame 2 normal: chunk does not decode" in result.output
    assert tree_digest(damaged_copy) == before


def test_missing_stores_and_groups_are_one_line_in_every_command(built, tmp_path):
    missing = tmp_path / "nowhere.zarr"
    checkpoint, url = built["checkpoint"], built["url"]
    commands = {
        "verify": ("verify", "--data", missing),
        "infer": ("infer", "--checkpoint", checkpoint, "--data", missing, "--sequences", "00", "--out", tmp_path / "p"),
        "train": ("train", "--data", f"{missing}:00", "--out", tmp_path / "r"),
        "evaluate": ("evaluate", "--pred", tmp_path, "--data", missing, "--sequences", "00", "--out", tmp_path / "e"),
        "show": ("show", "--data", missing, "--sequences", "00", "--out", tmp_path / "s.png"),
        "map": ("map", "--pred", checkpoint, "--data", missing, "--sequences", "00", "--out", tmp_path / "m"),
        "loss-landscape": (
            "loss-landscape",
            "--data",
            missing,
            "--sequences",
            "00",
            "--pair",
            0,
            "--out",
            tmp_path / "l",
        ),
    }
    for name, args in commands.items():
        assert error_line(invoke(*args)) == f"Error: {missing}: no zarr store there", name
    no_group = f"Error: {url}: no group '42' (has ['00'])"
    assert error_line(invoke("verify", "--data", url, "--sequences", "42")) == no_group
    assert error_line(invoke("show", "--data", url, "--sequences", "42", "--out", tmp_path / "s.png")) == no_group
    assert (
        error_line(
            invoke("infer", "--checkpoint", checkpoint, "--data", url, "--sequences", "42", "--out", tmp_path / "p")
        )
        == no_group
    )
    assert error_line(invoke("train", "--data", f"{url}:42", "--out", tmp_path / "r")) == no_group


def test_without_a_file_system_package_a_url_says_what_to_install(monkeypatch):
    import fsspec

    def unknown(scheme):
        raise ImportError(f"no {scheme}")

    monkeypatch.setattr(fsspec, "get_filesystem_class", unknown)
    with pytest.raises(
        store.StoreError,
        match=r"s3://bucket/k.zarr: s3:// stores need a package that is not installed: "
        r"pip install 'deeplo\[s3\]'",
    ):
        store.open_store("s3://bucket/k.zarr")
    assert error_line(invoke("verify", "--data", "s3://bucket/k.zarr")).endswith("pip install 'deeplo[s3]'")


def test_empty_or_truncated_checkpoints_are_one_line_with_the_path(built, tmp_path):
    data = f"{built['url']}:00"
    run = tmp_path / "run"
    assert (
        invoke(
            "train",
            "--data",
            data,
            "--out",
            run,
            "--mode",
            "sup",
            "--max-steps",
            1,
            "--batch-size",
            2,
            "--loader-workers",
            0,
            "--device",
            "cpu",
            "--width",
            8,
        ).exit_code
        == 0
    )
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    truncated = run / "last.pt"
    truncated.write_bytes(truncated.read_bytes()[:-1000])
    unreadable = "not a deeplo checkpoint (cannot be read: empty, truncated, corrupt or another kind of file"
    assert error_line(invoke("train", "--data", data, "--out", run, "--resume", "--max-steps", 2)).startswith(
        f"Error: {truncated}: {unreadable}"
    )
    assert error_line(
        invoke(
            "loss-landscape",
            "--data",
            built["url"],
            "--sequences",
            "00",
            "--pair",
            0,
            "--checkpoint",
            empty,
            "--out",
            tmp_path / "l",
        )
    ).startswith(f"Error: {empty}: {unreadable}")
    assert error_line(
        invoke("infer", "--checkpoint", empty, "--data", built["url"], "--sequences", "00", "--out", tmp_path / "p")
    ).startswith(f"Error: {empty}: {unreadable}")


def test_outputs_under_a_file_are_one_line_in_every_command(built, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    url = built["url"]
    assert (
        invoke("infer", "--baseline", "identity", "--data", url, "--sequences", "00", "--out", tmp_path / "p").exit_code
        == 0
    )
    commands = {
        "infer": ("infer", "--baseline", "identity", "--data", url, "--sequences", "00", "--out", afile / "p"),
        "train": (
            "train",
            "--data",
            f"{url}:00",
            "--out",
            afile / "run",
            "--max-steps",
            1,
            "--batch-size",
            2,
            "--loader-workers",
            0,
            "--device",
            "cpu",
            "--width",
            8,
        ),
        "evaluate": ("evaluate", "--pred", tmp_path / "p", "--data", url, "--sequences", "00", "--out", afile / "e"),
        "show": ("show", "--data", url, "--sequences", "00", "--out", afile / "s.png"),
    }
    for name, args in commands.items():
        line = error_line(invoke(*args))
        assert line.startswith(f"Error: {afile}") and "(a file is in the way of the folder)" in line, (name, line)


def test_the_figures_name_a_damaged_frame(built, damaged_copy, tmp_path):
    (damaged_copy / "00/vertex/c/4/0/0/0").unlink()
    chunk = damaged_copy / "00/normal/c/1/0/0/0"
    chunk.write_bytes(chunk.read_bytes()[:-50])
    assert error_line(
        invoke("show", "--data", damaged_copy, "--sequences", "00", "--frame", 4, "--out", tmp_path / "s.png")
    ) == (f"Error: {damaged_copy}/00: frame 4 vertex: chunk missing (zarr would read zeros)")
    assert error_line(
        invoke(
            "loss-landscape",
            "--data",
            damaged_copy,
            "--sequences",
            "00",
            "--pair",
            1,
            "--around",
            "identity",
            "--out",
            tmp_path / "l",
        )
    ) == (f"Error: {damaged_copy}/00: frame 1 normal: chunk does not decode (crc32c checksum mismatch)")
