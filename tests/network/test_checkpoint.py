"""Checkpoints (`deeplo.network.checkpoint`): foreign files, other architectures, the digest, weights-only
`--init-from`."""

from __future__ import annotations

import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from deeplo.config.model import ModelConfig
from deeplo.io.catalog import recipe_model_config
from deeplo.network.checkpoint import DIGEST, load_checkpoint, tensor_digest, with_digest
from deeplo.network.model import DeepLO
from deeplo.network.weights import shipped_checkpoint
from deeplo.training.trainer import train
from tests.helpers.training import config, error_line, train_cli

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def foreign_files(folder: Path, checkpoint: Path) -> dict[str, Path]:
    """Files that are not deeplo checkpoints, by kind."""
    good = checkpoint.read_bytes()
    files = {
        "empty": b"",
        "truncated": good[: len(good) // 2],
        "random": np.random.default_rng(0).bytes(4096),
        "text": b"hello world\n",
        "pickle": pickle.dumps({"model": 1, "architecture": 2}),
    }
    paths = {}
    for name, data in files.items():
        paths[name] = folder / f"{name}.pt"
        paths[name].write_bytes(data)
    saved = {
        "tensor": torch.zeros(3),
        "list": [1, 2],
        "keyless": {"weights": torch.zeros(3)},
        "odd": {"model": 1, "architecture": 2},
    }
    for name, value in saved.items():
        paths[name] = folder / f"{name}.pt"
        torch.save(value, paths[name])
    return paths


def test_unreadable_or_foreign_checkpoints_are_one_line_naming_the_file(pairs_store, tmp_path):
    train(config(pairs_store, tmp_path / "a", max_steps=1, val=[]))
    for kind, path in foreign_files(tmp_path, tmp_path / "a" / "last.pt").items():
        with pytest.raises(ValueError) as error:
            load_checkpoint(path)
        message = str(error.value)
        assert message.startswith(f"{path}: not a deeplo checkpoint") and "\n" not in message, (kind, message)
        assert "weights_only" not in message, kind
    line = error_line(
        train_cli("--data", f"{pairs_store}:00", "--out", tmp_path / "b", "--init-from", tmp_path / "random.pt")
    )
    assert line.startswith(f"Error: {tmp_path / 'random.pt'}: not a deeplo checkpoint")


def test_checkpoints_refuse_other_architectures_and_init_from_takes_weights_only(pairs_store, tmp_path):
    train(config(pairs_store, tmp_path / "a", max_steps=2))
    last = tmp_path / "a" / "last.pt"
    with pytest.raises(ValueError, match="do not fit"):
        train(
            config(
                pairs_store,
                tmp_path / "b",
                max_steps=1,
                init_from=str(last),
                model=ModelConfig(width=16, feature=128, hidden=128),
            )
        )
    with pytest.raises(ValueError, match="differs"):
        load_checkpoint(last, ModelConfig(width=8, feature=128, hidden=128, vertex_scale=5.0))

    broken = torch.load(last, weights_only=True)
    del broken["model"]["pose_net.translation.bias"]
    torch.save(broken, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match="differ from the digest"):  # changed on disk
        load_checkpoint(tmp_path / "broken.pt")
    torch.save(with_digest(broken), tmp_path / "broken.pt")
    with pytest.raises(ValueError, match="missing"):  # written so, with its digest
        load_checkpoint(tmp_path / "broken.pt")
    result = train(config(pairs_store, tmp_path / "c", max_steps=1, init_from=str(last), lr=1e-12))
    assert result["step"] == 1
    transferred = load_checkpoint(tmp_path / "c" / "last.pt")
    for name, value in load_checkpoint(last)["model"].items():
        if (
            "running_" not in name and "num_batches_tracked" not in name
        ):  # BatchNorm statistics move with any forward pass
            torch.testing.assert_close(transferred["model"][name], value, atol=1e-8, rtol=0)


def test_the_shipped_weights_carry_the_digest_of_their_tensors():
    state = torch.load(shipped_checkpoint("default"), map_location="cpu", weights_only=True)
    assert state[DIGEST] == tensor_digest(state)


def test_init_from_a_full_network_into_an_align_turn_one_leaves_out_normal_net_and_the_rotation_head(tmp_path):
    full = replace(recipe_model_config("quick"), align_turn=False, width=8, feature=64, hidden=32)
    torch.manual_seed(0)
    weights = DeepLO(full).state_dict()
    torch.save(with_digest({"model": weights, "architecture": full.as_dict()}), tmp_path / "full.pt")
    turn = replace(full, align_turn=True)
    start = load_checkpoint(tmp_path / "full.pt", turn, exact=False)
    assert start["left_out"] == ["normal_net", "pose_net.rotation", "pose_net.rotation_trunk"]
    DeepLO(turn).load_state_dict(start["model"])  # strict: every weight it needs, nothing else
    for name, value in start["model"].items():
        assert torch.equal(value, weights[name]), name
    with pytest.raises(ValueError, match="differs"):  # a resume needs the same network
        load_checkpoint(tmp_path / "full.pt", turn)
    with pytest.raises(ValueError, match="missing"):  # the other way round, weights would be missing
        torch.save(with_digest({"model": DeepLO(turn).state_dict(), "architecture": turn.as_dict()}), tmp_path / "t.pt")
        load_checkpoint(tmp_path / "t.pt", full, exact=False)


def test_init_from_a_network_without_the_plane_step_starts_weight_net_as_initialised(tmp_path):
    plain = replace(recipe_model_config("quick"), plane_step=False, width=8, feature=64, hidden=32)
    torch.save(with_digest({"model": DeepLO(plain).state_dict(), "architecture": plain.as_dict()}), tmp_path / "p.pt")
    start = load_checkpoint(tmp_path / "p.pt", replace(plain, plane_step=True), exact=False)
    assert start["fresh"] == ["weight_net"] and not start["left_out"]
    assert not any(key.startswith("weight_net.") for key in start["model"])
    weights = DeepLO(plain).state_dict()
    del weights["vertex_net.stem.0.weight"]  # a module it has, with a weight missing, is still refused
    torch.save(with_digest({"model": weights, "architecture": plain.as_dict()}), tmp_path / "m.pt")
    with pytest.raises(ValueError, match="missing"):
        load_checkpoint(tmp_path / "m.pt", replace(plain, plane_step=True), exact=False)
