"""The loader's batches: each frame read once and bit for bit as zarr reads it, on threads as in DataLoader worker
processes;
a damaged chunk is one error naming its frame."""

from __future__ import annotations

import subprocess
import sys

import google_crc32c
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from deeplo.io import store
from deeplo.io.formats import kitti
from deeplo.io.store import FrameTable, GroupLayout, MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.maps.scan import scan_maps
from deeplo.training.data import Batches, FramePairs

WORKERS_AFTER_MAIN_READS = """
import sys, numpy as np, torch
from torch.utils.data import DataLoader
from deeplo.training.data import FramePairs
data = FramePairs([(sys.argv[1], "00")])
first = data[0]  # the main process reads maps first, then forks the workers
loader = DataLoader(data, batch_size=2, shuffle=False, num_workers=2)
for batch in loader:
    for row, index in enumerate(batch["index"].tolist()):
        assert torch.equal(batch["frame_t"][row], data[index]["frame_t"]), index
        assert torch.equal(batch["frame_t1"][row], data[index]["frame_t1"]), index
print("ok", len(data))
"""


def write_store(url: str, maps: list, frames: FrameTable, **layout_options) -> str:
    layout = GroupLayout(
        ProjectionParams(), NormalParams(), **{"codec": MapCodec(), "frames_per_block": 6, **layout_options}
    )
    store.prepare_group(url, "00", layout, frames, {})
    store.write_block(
        url, "00", 0, {"vertex": np.stack([m[0] for m in maps]), "normal": np.stack([m[1] for m in maps])}
    )
    store.finalize(url)
    return url


@pytest.fixture(scope="module")
def real_maps(real_kitti_root):
    sequence = kitti.open_sequence(real_kitti_root, "00")
    maps = [scan_maps(kitti.read_scan(path).points, ProjectionParams(), NormalParams()) for path in sequence.scan_paths]
    return maps, FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices)


@pytest.fixture(scope="module")
def real_store(real_maps, tmp_path_factory):
    return write_store(str(tmp_path_factory.mktemp("loader") / "real.zarr"), *real_maps)


def assert_holds_the_stored_frames(data: FramePairs, batch: dict, group) -> None:
    """Each pair's maps are zarr-python's values of its frames, bit for bit."""
    for b, index in enumerate(batch["index"].tolist()):
        _, t, t1 = data.pairs[index]
        for key, row in (("frame_t", t), ("frame_t1", t1)):
            np.testing.assert_array_equal(batch[key][b, :3].numpy(), group["vertex"][row])
            np.testing.assert_array_equal(batch[key][b, 3:].numpy(), group["normal"][row].astype(np.float32))
        assert batch["has_gt"][b] == data.has_gt[index]
        torch.testing.assert_close(batch["pose"][b], torch.from_numpy(data.poses[index]), equal_nan=True)


def test_a_batch_holds_each_frame_read_once_as_zarr_reads_it(real_store, monkeypatch):
    data = FramePairs([(real_store, "00")], skips=(1, 2))
    reads = []
    original = store.FrameChunks.read
    monkeypatch.setattr(
        store.FrameChunks,
        "read",
        lambda self, rows, out: (reads.append((self.name, list(rows))), original(self, rows, out)),
    )
    batch = data.batch([0, 5, 1])  # pairs (0, 1), (0, 2), (1, 2): frames 0, 1, 2 twice each
    assert reads == [("vertex", [0, 1, 2]), ("normal", [0, 1, 2])]
    assert all(reader.direct for reader in data._open()[0].values())  # the layout deeplo writes is read without zarr
    assert (
        batch["frame_t"].shape == (3, 6, data.projection.height, data.projection.width)
        and batch["frame_t"].dtype == torch.float32
    )
    assert_holds_the_stored_frames(data, batch, store.open_group(real_store, "00"))


@pytest.mark.parametrize(
    ("options", "direct"),
    [
        ({"sharded": True}, {"vertex": False, "normal": False}),
        (
            {"codec": MapCodec(vertex_step=0.003)},
            {"vertex": False, "normal": True},
        ),  # float32 of stored * step would not be exact
        ({"codec": MapCodec(name="lossless")}, {"vertex": True, "normal": True}),
    ],
    ids=["sharded", "step-not-a-power-of-two", "lossless"],
)
def test_other_layouts_read_the_same_values_as_zarr(real_maps, tmp_path, options, direct):
    url = write_store(str(tmp_path / "other.zarr"), *real_maps, **options)
    data = FramePairs([(url, "00")], skips=(1, 3))
    assert {name: reader.direct for name, reader in data._open()[0].items()} == direct
    assert_holds_the_stored_frames(data, data.batch(list(range(len(data)))), store.open_group(url, "00"))


def test_threads_yield_the_dataloaders_batches_in_the_samplers_order(real_store):
    data = FramePairs([(real_store, "00")], skips=(1, 2))
    order = [6, 2, 0, 8, 3, 1, 7, 5, 4]
    expected = list(DataLoader(data, batch_size=4, sampler=order))
    for workers in (0, 2):
        batches = Batches(data, order, batch_size=4, workers=workers, prefetch=1)
        assert len(batches) == 3
        got = list(batches)
        assert [len(b["index"]) for b in got] == [4, 4, 1]
        for a, b in zip(got, expected, strict=True):
            torch.testing.assert_close(a, b, equal_nan=True)


@pytest.mark.parametrize("damage", ["flipped byte", "deleted", "blosc header"])
def test_a_damaged_chunk_read_on_a_thread_is_one_error_naming_its_frame(real_maps, tmp_path, damage):
    url = write_store(str(tmp_path / "damaged.zarr"), *real_maps)
    data = FramePairs([(url, "00")])  # the chunk is damaged after the dataset was made
    chunk = tmp_path / "damaged.zarr/00/vertex/c/3/0/0/0"
    content = bytearray(chunk.read_bytes())
    if damage == "deleted":
        chunk.unlink()
    else:
        content[100 if damage == "flipped byte" else 4] ^= 1  # a byte of the payload, or the header's decoded size
        if damage == "blosc header":  # with a checksum that matches: a writer's bug, not a disk's
            content[-4:] = google_crc32c.value(bytes(content[:-4])).to_bytes(4, "little")
        chunk.write_bytes(content)
    problem = {
        "flipped byte": r"chunk does not decode \(crc32c checksum mismatch\)",
        "deleted": "chunk missing",
        "blosc header": r"chunk does not decode \(blosc frame",
    }[damage]
    with pytest.raises(store.StoreError, match=rf"^{url}/00: frame 3 vertex: {problem}.*rerun the stage"):
        list(Batches(data, range(len(data)), batch_size=2, workers=2))


def test_workers_read_the_same_frames_after_the_main_process_has_read(real_store):
    # zarrs' thread pool must not run in a process that forks loader workers: they would hang
    result = subprocess.run(
        [sys.executable, "-c", WORKERS_AFTER_MAIN_READS, real_store], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.startswith("ok 5")
