"""Frame-pair loading (`deeplo.training.data.FramePairs`): pairs, ground truth, worker processes."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from deeplo.geometry.se3 import relative
from deeplo.io import store
from deeplo.maps.projection import ProjectionParams
from deeplo.training.data import FramePairs
from deeplo.training.schedule import EpochSampler
from tests.helpers.training import SMALL, random_drive, write_group

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_pairs_carry_frames_and_ground_truth_relative_pose(pairs_store):
    data = FramePairs([(pairs_store, "00")], skips=(1, 2))
    assert len(data) == 16 + 15 and data.projection == SMALL
    poses = store.open_group(pairs_store, "00")["pose"][:]
    sample = data[20]  # a skip-2 pair
    g, t, t1 = data.pairs[20]
    assert t1 - t == 2
    np.testing.assert_allclose(sample["pose"].numpy(), relative(poses[t], poses[t1]), atol=1e-5)
    vertex = store.open_group(pairs_store, "00")["vertex"][t]
    assert sample["frame_t"].shape == (6, 13, 180) and sample["has_gt"]
    np.testing.assert_array_equal(sample["frame_t"][:3].numpy(), vertex)
    no_gt = FramePairs([(pairs_store, "nogt")])
    assert len(no_gt) == 8 and not no_gt.has_gt.any() and not no_gt[0]["has_gt"]


def test_mixing_projection_parameters_is_refused(pairs_store, tmp_path):
    other = str(tmp_path / "other.zarr")
    write_group(other, "00", random_drive(3, seed=3), ProjectionParams(res_h=3.0, res_v=2.0), seed=3)
    with pytest.raises(ValueError, match="different projection parameters"):
        FramePairs([(pairs_store, "00"), (other, "00")])


def test_dataset_pickles_paths_only_and_reopens_per_process(pairs_store):
    data = FramePairs([(pairs_store, "00")])
    data[0]  # opens the arrays in this process
    clone = pickle.loads(pickle.dumps(data))
    assert clone._arrays is None
    torch.testing.assert_close(clone[3], data[3])


def test_two_workers_yield_the_same_batches_as_none(pairs_store):
    data = FramePairs([(pairs_store, "00"), (pairs_store, "nogt")], skips=(1, 2))
    data[0]  # arrays already open in the parent: forked workers must not reuse them
    batches = {}
    for workers in (0, 2):
        sampler = EpochSampler(len(data), batch_size=5, seed=0)
        sampler.set_epoch(3)
        batches[workers] = list(DataLoader(data, batch_size=5, sampler=sampler, num_workers=workers))
    assert len(batches[0]) == len(batches[2]) == 10  # 46 pairs
    for a, b in zip(batches[0], batches[2], strict=True):
        torch.testing.assert_close(a, b, equal_nan=True)
