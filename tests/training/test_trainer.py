"""The trainer learns: overfitting, unsupervised training, mirroring, the loss weights' rate, amp and
tensorboard."""

from __future__ import annotations

import json

import pytest
import torch
from torch.utils.data import DataLoader

from deeplo.config.training import Augmentation, TrainConfig
from deeplo.geometry.rotations import pose_matrix
from deeplo.network.checkpoint import load_checkpoint, load_model
from deeplo.network.mirror import MirrorAverage
from deeplo.network.model import DeepLO
from deeplo.training.data import FramePairs
from deeplo.training.losses import unsupervised_terms
from deeplo.training.trainer import train
from tests.helpers.training import TINY, config, pair_errors

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_supervised_overfits_sixteen_pairs(pairs_store, tmp_path):
    torch.manual_seed(0)
    before = pair_errors(DeepLO(TINY), pairs_store)  # the trainer seeds the same initial weights
    train(config(pairs_store, tmp_path / "sup", max_steps=360, lr=1e-3, val=[]))
    after = pair_errors(load_model(tmp_path / "sup" / "last.pt"), pairs_store)
    assert after["val_t_err"] < before["val_t_err"] / 10, (before, after)
    assert after["val_r_err"] < before["val_r_err"] / 5, (
        before,
        after,
    )  # 1.6 -> 0.18-0.19 deg in 360 steps, whichever heads


def test_a_mirror_trained_network_predicts_as_the_average_with_the_mirrored_pair(pairs_store, tmp_path):
    for mirror in (False, True):
        train(
            config(pairs_store, tmp_path / str(mirror), max_steps=1, val=[], augmentation=Augmentation(mirror=mirror))
        )
    assert isinstance(load_model(tmp_path / "False" / "last.pt"), DeepLO)
    averaged = load_model(tmp_path / "True" / "last.pt")
    assert isinstance(averaged, MirrorAverage) and isinstance(
        load_model(tmp_path / "True" / "last.pt", mirror_average=False), DeepLO
    )
    plain_weights, averaged_weights = (
        load_model(tmp_path / "True" / "last.pt", mirror_average=False).state_dict(),
        averaged.network.state_dict(),
    )
    assert all(torch.equal(value, averaged_weights[name]) for name, value in plain_weights.items())


def test_tensorboard_groups_the_tags_and_records_the_config_as_hparams(pairs_store, tmp_path):
    accumulator = pytest.importorskip(
        "tensorboard.backend.event_processing.event_accumulator",
        reason="the optional tensorboard package is not installed",
    )
    train(config(pairs_store, tmp_path / "run", mode="auto", epochs=1, val=[(pairs_store, "held")]))
    events = accumulator.EventAccumulator(str(tmp_path / "run"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/loss", "train/lr", "train/t", "loss_weights/s_t", "val/t_err", "val/r_err"} <= tags, tags
    assert all(tag.split("/")[0] in ("train", "val", "loss_weights") for tag in tags), tags
    hparams = events.PluginTagToContent("hparams")
    assert {"_hparams_/experiment", "_hparams_/session_start_info"} <= set(hparams)
    start = hparams["_hparams_/session_start_info"]
    assert b"model.width" in start and b"mode" in start and b"batch_size" in start


def mean_icp(url: str, model: DeepLO | None = None) -> float:
    """Mean L_icp over the pairs of group 00 at the model's poses (the ground truth without a model)."""
    data = FramePairs([(url, "00")])
    batch = next(iter(DataLoader(data, batch_size=len(data))))
    f, f1 = batch["frame_t"], batch["frame_t1"]
    pose = batch["pose"]
    if model is not None:
        with torch.no_grad():
            pose = pose_matrix(*model(f, f1))
    return unsupervised_terms(f[:, :3], f[:, 3:], f1[:, :3], pose, data.projection)["icp"].mean().item()


def test_unsupervised_training_lowers_the_icp_term(pairs_store, tmp_path):
    run = tmp_path / "uns"
    warm = train(config(pairs_store, run, mode="uns", max_steps=20, val=[]))  # the 1 m forward start only
    start, start_errors = (
        mean_icp(pairs_store, load_model(run / "last.pt")),
        pair_errors(load_model(run / "last.pt"), pairs_store),
    )
    train(config(pairs_store, run, mode="uns", max_steps=270, resume=True, val=[]))
    end, truth = mean_icp(pairs_store, load_model(run / "last.pt")), mean_icp(pairs_store)
    end_errors = pair_errors(load_model(run / "last.pt"), pairs_store)
    assert warm["step"] == 20 and end < start - 0.2 * (start - truth), (start, end, truth)
    assert end_errors["val_t_err"] < start_errors["val_t_err"] / 2, (start_errors, end_errors)
    logged = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    steps = [r for r in logged if "loss" in r]
    assert {"t", "r"} <= set(steps[0]) and {"icp", "fov", "s_icp", "s_fov", "lr", "pairs_per_s"} <= set(steps[-1])


def test_amp_is_off_by_default_and_ignored_with_a_warning_on_cpu(pairs_store, tmp_path):
    assert TrainConfig(train=[]).amp is False
    with pytest.warns(UserWarning, match="amp is ignored on cpu"):
        train(config(pairs_store, tmp_path / "amp", max_steps=1, amp=True, device="cpu", val=[]))


def test_the_loss_weights_learn_at_their_own_rate(pairs_store, tmp_path):
    """The weights s move about their learning rate a step (Adam), the network's parameters by theirs."""
    moved = {}
    for name, rate in (("same", None), ("own", 1e-2)):
        train(config(pairs_store, tmp_path / name, max_steps=5, lr=1e-5, loss_weight_lr=rate, val=[]))
        s = load_checkpoint(tmp_path / name / "last.pt", TINY)["loss_weights"]
        moved[name] = max(abs(value.item() + 3.0) for value in s.values())
    assert moved["same"] < 1e-4 and 0.02 < moved["own"] < 0.06, moved
