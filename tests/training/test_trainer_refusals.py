"""The refusals that keep a run honest: supervision without ground truth, a non-finite loss, a
checkpoint of other maps (`--init-from`)."""

from __future__ import annotations

import pytest
import torch

from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.network.checkpoint import load_checkpoint
from deeplo.training.trainer import train
from tests.helpers.training import (
    NAN_FRAME,
    SMALL,
    config,
    error_line,
    random_drive,
    train_cli,
    write_group,
)

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_supervised_training_refuses_pairs_without_ground_truth(pairs_store, tmp_path):
    with pytest.raises(
        ValueError, match=r"mode sup needs ground truth, which these groups lack: .*:nogt \(8 of 8 pairs\)"
    ):
        train(config(pairs_store, tmp_path / "sup", groups=("00", "nogt"), mode="sup", max_steps=1))
    assert not (tmp_path / "sup").exists()  # refused before the first step
    line = error_line(train_cli("--data", f"{pairs_store}:00,nogt", "--out", tmp_path / "cli", "--width", 8))
    assert (
        line
        == f"Error: mode sup needs ground truth, which these groups lack: {pairs_store}:nogt (8 of 8 pairs) (use mode "
        "uns or auto)"
    )


def test_a_non_finite_loss_stops_training_and_keeps_last_pt(pairs_store, tmp_path):
    seed = next(
        s
        for s in range(10)
        if torch.randperm(NAN_FRAME, generator=torch.Generator().manual_seed(s))[0] != NAN_FRAME - 1
    )
    order = torch.randperm(NAN_FRAME, generator=torch.Generator().manual_seed(seed)).tolist()
    poisoned_step = order.index(NAN_FRAME - 1) + 1  # batch size 1: pair i is (i, i+1)
    out = tmp_path / "run"
    first = train_cli(
        "--data",
        f"{pairs_store}:nanmap",
        "--out",
        out,
        "--batch-size",
        1,
        "--width",
        8,
        "--max-steps",
        1,
        "--seed",
        seed,
    )
    assert first.exit_code == 0, first.output
    saved = (out / "last.pt").read_bytes()
    line = error_line(train_cli("--out", out, "--resume", "--max-steps", NAN_FRAME))
    assert line.startswith(
        f"Error: step {poisoned_step}: non-finite loss in t, r on pairs (group, t, t+k) (nanmap, 7, 8)"
    ), line
    assert (out / "last.pt").read_bytes() == saved


def test_init_from_states_a_change_of_projection_and_refuses_other_normals(pairs_store, tmp_path, capsys):
    train(config(pairs_store, tmp_path / "a", max_steps=1, val=[]))
    last = tmp_path / "a" / "last.pt"
    other = str(tmp_path / "other.zarr")
    coarse = ProjectionParams(fov_h=360.0, fov_up=2.0, fov_down=24.0, res_h=3.0, res_v=2.0)
    write_group(other, "00", random_drive(3, seed=3), coarse, seed=3)
    capsys.readouterr()
    result = train(config(other, tmp_path / "b", max_steps=1, init_from=str(last), val=[]))  # the transfer: no flag
    assert (
        f"init_from: {last} was trained on projection {SMALL.as_dict()}; {other}:00 has projection {coarse.as_dict()}"
        in capsys.readouterr().out
    )
    assert result["step"] == 1 and load_checkpoint(tmp_path / "b" / "last.pt")["projection"] == coarse.as_dict()
    unusual = str(tmp_path / "unusual.zarr")
    write_group(unusual, "00", random_drive(3, seed=3), coarse, seed=3, normals=NormalParams(window_rows=3))
    with pytest.raises(ValueError) as refused:
        train(config(unusual, tmp_path / "c", max_steps=1, init_from=str(last), val=[]))
    assert str(refused.value).startswith(
        f"{unusual}:00 has projection {coarse.as_dict()} and normals "
        f"{NormalParams(window_rows=3).as_dict()}, but {last} was trained on projection"
    )
    result = train(config(unusual, tmp_path / "c", max_steps=1, init_from=str(last), val=[], allow_other_maps=True))
    assert (
        result["step"] == 1
        and load_checkpoint(tmp_path / "c" / "last.pt")["normals"] == NormalParams(window_rows=3).as_dict()
    )
