"""The loader's batches: each frame read once, the same in worker processes (zarrs there) as in the main process."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from deeplo import store
from deeplo.data import FramePairs
from deeplo.formats import kitti
from deeplo.scan_maps import maps as scan_maps
from deeplo.normals import NormalParams
from deeplo.projection import ProjectionParams
from deeplo.store import FrameTable, GroupLayout, MapCodec

WORKERS_AFTER_MAIN_READS = """
import sys, numpy as np, torch
from torch.utils.data import DataLoader
from deeplo.data import FramePairs
data = FramePairs([(sys.argv[1], "00")])
first = data[0]  # the main process reads maps first, then forks the workers
loader = DataLoader(data, batch_size=2, shuffle=False, num_workers=2)
for batch in loader:
    for row, index in enumerate(batch["index"].tolist()):
        assert torch.equal(batch["frame_t"][row], data[index]["frame_t"]), index
        assert torch.equal(batch["frame_t1"][row], data[index]["frame_t1"]), index
print("ok", len(data))
"""


@pytest.fixture(scope="module")
def real_store(real_kitti_root, tmp_path_factory):
    layout = GroupLayout(ProjectionParams(), NormalParams(), MapCodec(), frames_per_block=6)
    sequence = kitti.open_sequence(real_kitti_root, "00")
    maps = [scan_maps(kitti.read_scan(path).points, layout.projection, layout.normals) for path in sequence.scan_paths]
    url = str(tmp_path_factory.mktemp("loader") / "real.zarr")
    store.prepare_group(url, "00", layout, FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices), {})
    store.write_block(url, "00", 0, {"vertex": np.stack([m[0] for m in maps]), "normal": np.stack([m[1] for m in maps])})
    store.finalize(url)
    return url


def test_a_batch_holds_vertex_and_normal_of_each_frame(real_store):
    data = FramePairs([(real_store, "00")], skips=(1, 2))
    group = store.open_group(real_store, "00")
    batch = data.__getitems__([0, 5, 1])  # pairs (0, 1), (0, 2), (1, 2): each frame twice, read once
    for sample in batch:
        _, t, t1 = data.pairs[sample["index"]]
        for key, row in (("frame_t", t), ("frame_t1", t1)):
            np.testing.assert_array_equal(sample[key][:3].numpy(), group["vertex"][row])
            np.testing.assert_array_equal(sample[key][3:].numpy(), group["normal"][row].astype(np.float32))
    assert batch[0]["frame_t1"].data_ptr() == batch[2]["frame_t"].data_ptr()  # frame 1: one read, one tensor


def test_workers_read_the_same_frames_after_the_main_process_has_read(real_store):
    # zarrs' thread pool must not run in a process that forks loader workers: they would hang
    result = subprocess.run([sys.executable, "-c", WORKERS_AFTER_MAIN_READS, real_store],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.startswith("ok 5")
