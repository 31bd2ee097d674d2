"""The trainer's objective: which terms each mode and configuration adds, and their forms."""

from __future__ import annotations

import pytest
import torch

from deeplo.config.training import TrainConfig
from deeplo.geometry.rotations import pose_matrix
from deeplo.training.losses import LossBalance, unsupervised_terms
from deeplo.training.trainer import objective, with_targets
from tests.helpers.training import SMALL, random_pairs

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


@pytest.mark.parametrize(("truncate", "fov"), [(True, "gated"), (False, "step")])
def test_the_objective_takes_the_configs_icp_mean_and_field_of_view_form(truncate, fov):
    batch = random_pairs(has_gt=False)
    config = TrainConfig(train=[], mode="uns", warmup_steps=0, icp_truncate=truncate, fov_loss=fov, max_distance=0.5)
    t, q = torch.tensor([[0.3, 0.0, 0.0]]).repeat(2, 1), torch.tensor([[1.0, 0, 0, 0]]).repeat(2, 1)
    _, terms = objective(t, q, with_targets(batch, 0, config), config, LossBalance(), SMALL)
    frame_t, frame_t1 = batch["frame_t"], batch["frame_t1"]
    expected = {
        name: unsupervised_terms(
            frame_t[:, :3], frame_t[:, 3:], frame_t1[:, :3], pose_matrix(t, q), SMALL, 0.5, truncate=truncate, fov=fov
        )
        for name, (truncate, fov) in {
            "config": (truncate, fov),
            "other": (not truncate, "step" if fov == "gated" else "gated"),
        }.items()
    }
    assert {k: v.item() for k, v in terms.items()} == pytest.approx(
        {k: v.mean().item() for k, v in expected["config"].items()}
    )
    assert terms["icp"].item() != pytest.approx(expected["other"]["icp"].mean().item())
    assert terms["fov"].item() != pytest.approx(expected["other"]["fov"].mean().item())


@pytest.mark.parametrize(("init_from", "expected"), [(None, {"t", "r"}), ("pretrained.pt", {"icp", "fov"})])
def test_unsupervised_warm_up_runs_from_scratch_only(init_from, expected):
    batch = random_pairs(has_gt=False)
    config = TrainConfig(train=[], mode="uns", init_from=init_from)
    t, q = torch.zeros(2, 3), torch.tensor([[1.0, 0, 0, 0]]).repeat(2, 1)
    _, terms = objective(t, q, with_targets(batch, 0, config), config, LossBalance(), SMALL)
    assert set(terms) == expected
    if init_from is None:  # the target is 1 m forward, so a zero motion is 1 m off in translation
        assert terms["t"].item() == pytest.approx(1.0)


@pytest.mark.parametrize(("geometry", "expected"), [(False, {"t", "r"}), (True, {"t", "r", "icp", "fov"})])
def test_geometry_adds_the_unsupervised_terms_to_supervised_pairs(geometry, expected):
    batch = random_pairs(has_gt=True)
    config = TrainConfig(train=[], mode="sup", geometry=geometry)
    t, q = torch.zeros(2, 3, requires_grad=True), torch.tensor([[1.0, 0, 0, 0]]).repeat(2, 1)
    loss, terms = objective(t, q, with_targets(batch, 0, config), config, LossBalance(), SMALL)
    assert set(terms) == expected and terms["t"].item() == 0.0
    loss.backward()
    assert (t.grad.abs().sum() > 0) == geometry  # at the true pose only the geometry pulls
