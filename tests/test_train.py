"""Frame-pair loading, the trainer (overfitting, unsupervised, resume, checkpoints), `pipe train`, torchrun, and the
refusals that keep a run honest (validation off the test set, resume as recorded, no silent NaN, checked maps)."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from torch.utils.data import DataLoader

from deeplo.config.training import Augmentation
from deeplo.geometry.rotations import pose_matrix
from deeplo.geometry.se3 import pose_from_euler, relative
from deeplo.io import store
from deeplo.io.catalog import CatalogError, load_catalog
from deeplo.io.store import FrameTable, GroupLayout, MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.maps.scan import scan_maps
from deeplo.network.checkpoint import load_checkpoint, load_model, with_digest
from deeplo.network.mirror import MirrorAverage
from deeplo.network.model import DeepLO, ModelConfig
from deeplo.synth.kitti import simulate_hdl64
from deeplo.synth.scene import build_street
from deeplo.training.data import FramePairs
from deeplo.training.losses import LossBalance, unsupervised_terms
from deeplo.training.trainer import EpochSampler, LearningRate, TrainConfig, objective, train, with_targets
from deeplo.training.validation import evaluate, pair_metrics
from pipelines.train import command, parse_data
from tests.helpers import REPO_CATALOG, changed_catalog

SMALL = ProjectionParams(fov_h=360.0, fov_up=2.0, fov_down=24.0, res_h=2.0, res_v=2.0)  # 13 x 180
TINY = ModelConfig(width=8, feature=128, hidden=128)
N_FRAMES = 17  # 16 pairs


def random_drive(n: int, seed: int) -> np.ndarray:
    """World poses of a drive whose every step differs: 0.3-1.2 m forward, +-3 deg yaw, small roll/pitch."""
    rng = np.random.default_rng(seed)
    m = n - 1
    translation = np.column_stack([rng.uniform(0.3, 1.2, m), rng.uniform(-0.05, 0.05, m), rng.uniform(-0.02, 0.02, m)])
    rotation = np.column_stack([rng.uniform(-0.3, 0.3, m), rng.uniform(-0.3, 0.3, m), rng.uniform(-3.0, 3.0, m)])
    poses = [pose_from_euler([0.0, 0.0, 1.73], np.zeros(3))]
    for step in pose_from_euler(translation, rotation, degrees=True):
        poses.append(poses[-1] @ step)
    return np.array(poses)


def write_group(
    url: str,
    group: str,
    poses: np.ndarray,
    projection: ProjectionParams,
    seed: int,
    gt: bool = True,
    normals: NormalParams = NormalParams(),
) -> None:
    """Simulated HDL-64E scans along ``poses`` as one store group (ground truth NaN unless ``gt``)."""
    scene = build_street(poses[:, :2, 3], seed)
    rng = np.random.default_rng(seed)
    layout = GroupLayout(projection, normals, MapCodec(name="lossless"))  # the loop, not the codec, is tested
    n = len(poses)
    frames = FrameTable(poses if gt else np.full_like(poses, np.nan), np.arange(n) / 10.0, np.arange(n))
    store.prepare_group(url, group, layout, frames, {"dataset": "synthetic", "sensor": "hdl64e"})
    scans = [scan_maps(simulate_hdl64(scene, pose, rng), layout.projection, layout.normals) for pose in poses]
    store.write_block(
        url, group, 0, {"vertex": np.stack([m[0] for m in scans]), "normal": np.stack([m[1] for m in scans])}
    )
    store.finalize(url)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """With more threads than free cores a second intra-op thread only contends (training steps ran ~10x slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


NAN_FRAME = 8  # the frame of group "nanmap" with a NaN vertex: only its pair (7, 8) is poisoned


@pytest.fixture(scope="module")
def pairs_store(tmp_path_factory) -> str:
    url = str(tmp_path_factory.mktemp("stores") / "synthetic.zarr")
    write_group(url, "00", random_drive(N_FRAMES, seed=1), SMALL, seed=1)
    write_group(url, "held", random_drive(4, seed=5), SMALL, seed=5)  # a validation group: not trained on
    write_group(url, "nanmap", random_drive(NAN_FRAME + 1, seed=4), SMALL, seed=4)
    write_group(url, "nogt", random_drive(9, seed=2), SMALL, seed=2, gt=False)
    store.open_store(url, mode="r+", consolidated=False)["nanmap"]["vertex"][NAN_FRAME, 0, 0, 0] = np.nan
    return url


def config(url: str, out: Path, groups=("00",), **changes) -> TrainConfig:
    values = dict(
        train=[(url, g) for g in groups], val=[(url, "00")], out=str(out), epochs=10**6, batch_size=8, lr=1e-3,
        lr_step_epochs=10**6, workers=0, model=TINY, log_every=1,
    )  # fmt: skip
    return TrainConfig(**{**values, **changes})


# --- data -------------------------------------------------------------------------------------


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


def test_epoch_sampler_splits_ranks_evenly_and_resumes_mid_epoch():
    shares = []
    for rank in range(3):
        sampler = EpochSampler(10, batch_size=2, seed=1, rank=rank, world=3)
        sampler.set_epoch(5)
        shares.append(list(sampler))
    assert [len(s) for s in shares] == [4, 4, 4] and set(sum(shares, [])) == set(range(10))
    sampler = EpochSampler(10, batch_size=3, seed=1)
    sampler.set_epoch(2)
    full = list(sampler)
    sampler.set_epoch(2, start_batch=2)
    assert list(sampler) == full[6:]


# --- training ---------------------------------------------------------------------------------


def pair_errors(model: DeepLO, url: str) -> dict[str, float]:
    return evaluate(model, DataLoader(FramePairs([(url, "00")]), batch_size=16), torch.device("cpu"))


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


def test_a_network_trained_with_mirroring_predicts_as_the_average_with_the_mirrored_pair(pairs_store, tmp_path):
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


def test_resume_continues_exactly(pairs_store, tmp_path, capsys):
    options = dict(mode="auto", groups=("00", "nogt"), batch_size=3, warmup_steps=3)  # 8 batches an epoch
    train(config(pairs_store, tmp_path / "once", max_steps=12, **options))
    assert "auto: 16 pairs train supervised (ground truth), 8 unsupervised (none)" in capsys.readouterr().out
    train(config(pairs_store, tmp_path / "twice", max_steps=6, **options))
    midway = load_checkpoint(tmp_path / "twice" / "last.pt")
    assert (midway["step"], midway["epoch"], midway["batch"]) == (6, 0, 6)
    with open(tmp_path / "twice" / "metrics.jsonl", "a") as log:  # as if killed after logging steps it did not save
        log.write(json.dumps({"step": 7, "loss": 1.0}) + "\n" + '{"step": 8, "lo')
    train(config(pairs_store, tmp_path / "twice", max_steps=12, resume=True, **options))
    once, twice = (load_checkpoint(tmp_path / run / "last.pt") for run in ("once", "twice"))
    assert (twice["step"], twice["epoch"], twice["batch"]) == (12, 1, 4)
    for key in ("model", "loss_weights"):
        for name, value in once[key].items():
            assert torch.equal(value, twice[key][name]), f"{key}.{name}"
    records = [json.loads(line) for line in (tmp_path / "twice" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == list(range(1, 13))  # the stray records after step 6 dropped


def train_cli(*args: str):
    """`pipe train` on the command line, small: CPU, no loader workers, a width-8 network."""
    return CliRunner().invoke(command, [*map(str, args), "--loader-workers", "0", "--device", "cpu"])


def error_line(result) -> str:
    """The one line `pipe train` ends with on a refusal (no traceback anywhere)."""
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), (result.output, result.exception)
    assert "Traceback" not in result.output, result.output
    return [line for line in result.output.splitlines() if line.startswith("Error: ")][-1]


def test_resume_continues_the_recorded_run_and_refuses_other_settings(pairs_store, tmp_path):
    out = tmp_path / "run"
    first = train_cli(
        "--data",
        f"{pairs_store}:00",
        "--out",
        out,
        "--mode",
        "sup",
        "--batch-size",
        4,
        "--lr",
        2e-3,
        "--width",
        8,
        "--max-steps",
        2,
        "--seed",
        3,
    )
    assert first.exit_code == 0, first.output
    recorded = (out / "config.json").read_bytes()
    refused = {
        ("--mode", "uns"): "--mode uns differs from the run's sup",
        ("--batch-size", 8): "--batch-size 8 differs from the run's 4",
        ("--width", 16): "--width 16 differs from the run's 8",
        ("--data", f"{pairs_store}:held"): f"--data {pairs_store}:held differs from the run's {pairs_store}:00",
        (
            "--data",
            pairs_store,
            "--sequences",
            "held",
        ): f"--data {pairs_store}:held differs from the run's {pairs_store}:00",
        ("--val", f"{pairs_store}:held"): f"--val {pairs_store}:held differs from the run's none",
    }
    for option, message in refused.items():
        line = error_line(train_cli("--out", out, "--resume", *option))
        assert message in line, line
    with pytest.raises(ValueError, match=r"resume must keep the run's settings, got mode 'uns' \(recorded 'sup'\)"):
        train(replace_config(out, mode="uns"))  # the library refuses it too
    assert (out / "config.json").read_bytes() == recorded and load_checkpoint(out / "last.pt")["step"] == 2

    same = train_cli("--out", out, "--resume", "--mode", "sup", "--batch-size", 4)  # the recorded values: allowed
    assert same.exit_code == 0, same.output
    assert (out / "config.json").read_bytes() == recorded  # not rewritten
    longer = train_cli("--out", out, "--resume", "--max-steps", 5)  # defaults (batch 8, lr 1e-4, width 32) not applied
    assert longer.exit_code == 0, longer.output
    checkpoint = load_checkpoint(out / "last.pt")
    assert checkpoint["step"] == 5 and checkpoint["config"]["batch_size"] == 4 and checkpoint["config"]["lr"] == 2e-3
    assert json.loads((out / "config.json").read_text()) == {**json.loads(recorded), "max_steps": 5}


def replace_config(out: Path, **changes) -> TrainConfig:
    """The run's recorded config, resumed with ``changes``."""
    recorded = json.loads((out / "config.json").read_text())
    return TrainConfig.from_dict({**recorded, **changes, "resume": True})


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


def test_amp_is_off_by_default_and_ignored_with_a_warning_on_cpu(pairs_store, tmp_path):
    assert TrainConfig(train=[]).amp is False
    with pytest.warns(UserWarning, match="amp is ignored on cpu"):
        train(config(pairs_store, tmp_path / "amp", max_steps=1, amp=True, device="cpu", val=[]))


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


# --- the command line -------------------------------------------------------------------------


def test_pipe_train_writes_the_run_folder(pairs_store, tmp_path):
    out = tmp_path / "run"
    args = ["--data", f"{pairs_store}:00", "--val", f"{pairs_store}:held", "--out", str(out), "--mode", "sup",
            "--epochs", "2", "--batch-size", "8", "--loader-workers", "0", "--device", "cpu", "--width", "8",
            "--seed", "3"]  # fmt: skip
    result = CliRunner().invoke(command, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert {"config.json", "metrics.jsonl", "last.pt", "best.pt"} <= {p.name for p in out.iterdir()}
    resolved = json.loads((out / "config.json").read_text())
    assert resolved["betas"] == [0.9, 0.99] and resolved["weight_decay"] == 1e-5 and resolved["lr_gamma"] == 0.5
    assert resolved["seed"] == 3 and resolved["model"]["wrap"] is True and resolved["amp"] is False  # fp32 by default
    assert resolved["val"] == [[pairs_store, "held"]]
    epochs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if "val_t_err" in line]
    assert len(epochs) == 2 and "val_r_err" in epochs[0] and epochs[0]["val_pairs"] == 3
    checkpoint = load_checkpoint(out / "last.pt")
    assert checkpoint["step"] == 4 and checkpoint["architecture"] == resolved["model"]
    assert checkpoint["projection"] == SMALL.as_dict() and checkpoint["normals"] == NormalParams().as_dict()
    assert checkpoint["fingerprint"] == [
        {
            "url": pairs_store,
            "group": "00",
            "projection": SMALL.as_dict(),
            "normals": NormalParams().as_dict(),
            "codec": MapCodec(name="lossless").as_dict(),
        }
    ]


def test_data_specs_name_groups_or_the_whole_store(pairs_store):
    assert parse_data(f"{pairs_store}:00") == [(pairs_store, "00")]
    assert parse_data(pairs_store) == [(pairs_store, g) for g in ("00", "held", "nanmap", "nogt")]
    assert parse_data(pairs_store, "00,held") == [(pairs_store, "00"), (pairs_store, "held")]
    assert parse_data("s3://bucket/kitti.zarr:00,01") == [
        ("s3://bucket/kitti.zarr", "00"),
        ("s3://bucket/kitti.zarr", "01"),
    ]


def test_torchrun_with_two_cpu_processes(pairs_store, tmp_path):
    out = tmp_path / "ddp"
    args = ["--data", f"{pairs_store}:00", "--val", f"{pairs_store}:held", "--out", str(out), "--device", "cpu",
            "--loader-workers", "0", "--batch-size", "2", "--max-steps", "3", "--width", "8",
            "--log-every", "1"]  # fmt: skip
    run = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         "-m", "pipelines.train", *args],
        capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    assert load_checkpoint(out / "last.pt")["step"] == 3
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3]  # rank 0 alone logs


def test_validation_metrics_chain_consecutive_pairs_for_the_kitti_metric():
    n = 150  # 1 m a frame: segments of 100 m fit
    step = pose_from_euler([1.0, 0.0, 0.0], [0.0, 0.0, 0.2], degrees=True)
    pairs = np.column_stack([np.zeros(n, int), np.arange(n), np.arange(1, n + 1)])
    data = SimpleNamespace(pairs=pairs, poses=np.repeat(step[None], n, 0), has_gt=np.ones(n, bool))
    longer = step.copy()
    longer[:3, 3] *= 1.01
    metrics = pair_metrics(data, {i: longer for i in range(n)})
    assert metrics["val_t_err"] == pytest.approx(0.01) and metrics["val_r_err"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["val_t_rel"] == pytest.approx(1.0, rel=0.05) and metrics["val_r_rel"] < 0.01
    assert "val_t_rel" not in pair_metrics(data, {i: longer for i in range(0, n, 2)})  # no consecutive run


def test_pipe_train_takes_the_catalog_splits_and_never_validates_on_test_or_training_groups(
    pairs_store, tmp_path, monkeypatch
):
    from pipelines.cli import main

    def point_at_the_store(catalog):
        catalog["kitti"]["store"]["url"] = pairs_store
        catalog["kitti"]["sequences"] = ["00", "held", "nanmap", "nogt"]
        catalog["kitti"]["splits"] = {"train": ["00"], "test": ["held"]}

    path = changed_catalog(point_at_the_store, tmp_path, "catalog.yaml")
    monkeypatch.setitem(main.commands, "train", command)
    out = tmp_path / "run"
    args = [
        "--catalog",
        str(path),
        "train",
        "--out",
        str(out),
        "--max-steps",
        "1",
        "--loader-workers",
        "0",
        "--width",
        "8",
    ]
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    resolved = json.loads((out / "config.json").read_text())
    assert resolved["train"] == [[pairs_store, "00"]] and resolved["val"] == []  # no validation unless --val
    assert (out / "last.pt").is_file() and not (out / "best.pt").exists()
    missing = CliRunner().invoke(main, [*args[:3], "--split", "nope", *args[3:]])
    assert missing.exit_code != 0 and "no split 'nope'" in missing.output
    refusals = {
        f"{pairs_store}:held": f"--val {pairs_store}:held is in the catalog's kitti test split",
        f"file://{pairs_store}/:held": "held is in the catalog's kitti test split",  # the same store, spelled otherwise
        f"{pairs_store}:00,nogt": f"--val {pairs_store}:00 is also a training group",
    }
    for spec, message in refusals.items():
        refused = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "refused"), "--val", spec])
        assert refused.exit_code == 1 and message in refused.output, refused.output
        assert "Traceback" not in refused.output and not (tmp_path / "refused").exists()


def test_catalog_splits_are_disjoint(tmp_path):
    shipped = load_catalog(REPO_CATALOG)
    for dataset in ("kitti", "oxford"):
        assert set(shipped[dataset]["splits"]) == {"train", "test"}
        assert not set(shipped[dataset]["splits"]["train"]) & set(shipped[dataset]["splits"]["test"])
    overlapping = changed_catalog(lambda d: d["kitti"]["splits"].update(train=["00", "09"]), tmp_path)
    with pytest.raises(CatalogError, match=r"kitti.splits.train and .test share \['09'\]"):
        load_catalog(overlapping)


def random_pairs(has_gt: bool) -> dict[str, torch.Tensor]:
    """A batch of two pairs of random frames at the identity pose."""
    frames = torch.from_numpy(
        np.random.default_rng(0).normal(size=(2, 2, 6, SMALL.height, SMALL.width)).astype(np.float32)
    )
    return {
        "frame_t": frames[:, 0],
        "frame_t1": frames[:, 1],
        "pose": torch.eye(4).repeat(2, 1, 1),
        "has_gt": torch.tensor([has_gt, has_gt]),
    }


@pytest.mark.parametrize(("init_from", "expected"), [(None, {"t", "r"}), ("pretrained.pt", {"icp", "fov"})])
def test_unsupervised_warm_up_runs_from_scratch_only(init_from, expected):
    batch = random_pairs(has_gt=False)
    config = TrainConfig(train=[], mode="uns", init_from=init_from)
    t, q = torch.zeros(2, 3), torch.tensor([[1.0, 0, 0, 0]]).repeat(2, 1)
    _, terms = objective(t, q, with_targets(batch, 0, config), config, LossBalance(), SMALL)
    assert set(terms) == expected
    if init_from is None:  # the target is 1 m forward, so a zero motion is 1 m off in translation
        assert terms["t"].item() == pytest.approx(1.0)


def test_recipes_set_defaults_and_flags_override_them(pairs_store, tmp_path):
    from pipelines.cli import main

    def change(catalog):
        catalog["recipes"]["fast"] = {
            "lr": 2e-3,
            "schedule": "cosine",
            "skip": 2,
            "mirror": True,
            "align": True,
            "loss_weight_lr": 1e-2,
            "uns": {"skip": 1},
        }

    path = changed_catalog(change, tmp_path)
    common = ["--catalog", str(path), "train", "--data", f"{pairs_store}:00", "--max-steps", "1",
              "--loader-workers", "0", "--width", "8", "--device", "cpu"]  # fmt: skip
    runs = {
        "sup": ["--recipe", "fast", "--lr", "5e-4"],
        "uns": ["--recipe", "fast", "--mode", "uns", "--no-align"],
        "plain": [],
    }
    for name, extra in runs.items():
        result = CliRunner().invoke(main, [*common, "--out", str(tmp_path / name), *extra])
        assert result.exit_code == 0, result.output
    sup, uns, plain = (json.loads((tmp_path / name / "config.json").read_text()) for name in runs)
    assert (sup["recipe"], sup["lr"], sup["schedule"], sup["skip"], sup["augmentation"]["mirror"]) == (
        "fast",
        5e-4,
        "cosine",
        2,
        True,
    )
    assert (uns["lr"], uns["skip"]) == (2e-3, 1)  # the recipe's per-mode value wins over its common one
    assert (sup["model"]["align"], uns["model"]["align"], plain["model"]["align"]) == (True, False, False)
    assert (sup["loss_weight_lr"], plain["loss_weight_lr"]) == (1e-2, None)
    defaults = TrainConfig(train=[])  # no --recipe: deeplo's, the settings' defaults
    assert (plain["recipe"], plain["lr"], plain["schedule"], plain["skip"]) == ("deeplo", defaults.lr, "step", 1)
    assert plain["augmentation"] == {"reverse": False, "mirror": False, "yaw_deg": 0.0, "turn_deg": 0.0, "scale": 0.0}
    assert plain["model"] == {**ModelConfig().as_dict(), "width": 8}
    unknown = CliRunner().invoke(main, [*common, "--out", str(tmp_path / "x"), "--recipe", "nope"])
    assert unknown.exit_code != 0 and "no training recipe 'nope'" in error_line(unknown)
    resumed = CliRunner().invoke(
        main, [*common, "--out", str(tmp_path / "sup"), "--resume", "--max-steps", "2", "--no-mirror"]
    )
    assert resumed.exit_code != 0 and "--mirror False differs from the run's True" in error_line(resumed)


def print_config(*args: str, catalog: Path = REPO_CATALOG) -> dict:
    """The configuration ``pipe train ARGS --print-config`` resolves (no store needed: the catalog's split)."""
    from pipelines.cli import main

    result = CliRunner().invoke(main, ["--catalog", str(catalog), "train", "--print-config", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def test_every_setting_is_an_option_and_a_recipe_key_from_one_declaration(tmp_path):
    """The options and the recipe schema come from the dataclasses: each model and loss setting is reachable from
    both, an int is accepted for a float, an unknown key is named with the closest valid one."""
    from deeplo.config.training import RECIPE_KEYS, SETTINGS

    options = {p.name for p in command.params}
    assert set(SETTINGS) <= options and set(ModelConfig.__dataclass_fields__) <= set(RECIPE_KEYS)
    assert {
        "icp_truncate",
        "fov_loss",
        "rotation_loss",
        "max_distance",
        "heads",
        "validity",
        "difference",
        "match_columns",
        "norm",
        "wrap",
        "align",
        "align_far",
    } <= set(RECIPE_KEYS)
    flags = print_config(
        "--heads",
        "shared",
        "--no-validity",
        "--match-columns",
        "0",
        "--norm",
        "group",
        "--groups",
        "4",
        "--no-wrap",
        "--no-icp-truncate",
        "--fov-loss",
        "step",
        "--blocks",
        "2,1",
        "--betas",
        "0.8,0.9",
    )
    assert (
        flags["model"]["heads"],
        flags["model"]["validity"],
        flags["model"]["match_columns"],
        flags["model"]["norm"],
        flags["model"]["wrap"],
        flags["model"]["blocks"],
    ) == ("shared", False, 0, "group", False, [2, 1])
    assert (flags["icp_truncate"], flags["fov_loss"], flags["betas"]) == (False, "step", [0.8, 0.9])

    def recipe(values):
        return changed_catalog(lambda d: d["recipes"].update(mine=values), tmp_path, "recipe.yaml")

    resolved = print_config("--recipe", "mine", catalog=recipe({"align_far": 20, "lr": 1, "uns": {"heads": "shared"}}))
    assert resolved["model"]["align_far"] == 20.0 and resolved["lr"] == 1.0 and resolved["model"]["heads"] == "split"
    for values, message in (
        ({"align_fra": 20}, "unknown key 'recipes.mine.align_fra' (did you mean 'align_far'?)"),
        ({"heads": "splt"}, "recipes.mine.heads must be one of shared, split, got 'splt' (did you mean 'split'?)"),
        ({"sup": {"lr": "fast"}}, "recipes.mine.sup.lr must be a number, got 'fast'"),
        ({"max_distance": float("nan")}, "recipes.mine.max_distance must be a finite number"),
        ({"skip": 0}, "recipes.mine.skip must be in [1, 1000], got 0"),
        ({"seed": 3}, "unknown key 'recipes.mine.seed'"),
    ):
        with pytest.raises(CatalogError, match="recipe.yaml") as error:
            load_catalog(recipe(values))
        assert message in str(error.value), str(error.value)


def test_print_config_shows_the_resolved_settings_and_trains_nothing(tmp_path):
    resolved = print_config("--recipe", "quick", "--mode", "uns", "--out", str(tmp_path / "run"))
    assert (resolved["recipe"], resolved["mode"], resolved["out"], resolved["schedule"]) == (
        "quick",
        "uns",
        str(tmp_path / "run"),
        "cosine",
    )
    assert resolved["train"][0][1] == "00" and not (tmp_path / "run").exists()
    assert TrainConfig.from_dict(resolved).as_dict() == resolved


def test_a_recipes_finetune_values_apply_to_runs_from_a_checkpoint(tmp_path):
    """``quick`` ramps the learning rate up from scratch, not from a checkpoint (--init-from); a flag still wins, and
    the ``finetune`` section is checked as the others are."""
    checkpoint = tmp_path / "start.pt"
    checkpoint.write_bytes(b"")  # --print-config reads no weights
    assert print_config("--recipe", "quick")["lr_warmup_steps"] == 50
    assert print_config("--recipe", "quick", "--init-from", str(checkpoint))["lr_warmup_steps"] == 0
    assert (
        print_config("--recipe", "quick", "--init-from", str(checkpoint), "--lr-warmup-steps", "7")["lr_warmup_steps"]
        == 7
    )
    broken = changed_catalog(
        lambda d: d["recipes"].update(mine={"finetune": {"lr_warmup_step": 0}}), tmp_path, "recipe.yaml"
    )
    with pytest.raises(CatalogError, match="recipes.mine.finetune.lr_warmup_step"):
        load_catalog(broken)


def test_the_paper_recipe_is_the_papers_method():
    """``--recipe paper``: FeatNets on the vertex and normal maps alone, the summed features into PoseNet's two heads,
    the paper's losses (untruncated ICP mean, Heaviside field-of-view count, Euler L1, 20-step warm-up) and
    optimiser."""
    for mode in ("sup", "uns"):
        paper = print_config("--recipe", "paper", "--mode", mode)
        model = ModelConfig(**paper["model"])
        assert model == ModelConfig(
            validity=False,
            difference=False,
            match_columns=0,
            heads="shared",
            norm="batch",
            wrap=False,
            align=False,
            align_far=0.0,
        )
        losses = ("rotation_loss", "icp_truncate", "fov_loss", "max_distance", "geometry", "warmup_steps", "skip")
        assert {key: paper[key] for key in losses} == {
            "rotation_loss": "euler",
            "icp_truncate": False,
            "fov_loss": "step",
            "max_distance": 1.0,
            "geometry": False,
            "warmup_steps": 20,
            "skip": 1,
        }
        optimiser = (
            "lr",
            "betas",
            "weight_decay",
            "schedule",
            "lr_step_epochs",
            "lr_gamma",
            "lr_warmup_steps",
            "loss_weight_lr",
        )
        assert {key: paper[key] for key in optimiser} == {
            "lr": 1e-4,
            "betas": [0.9, 0.99],
            "weight_decay": 1e-5,
            "schedule": "step",
            "lr_step_epochs": 20,
            "lr_gamma": 0.5,
            "lr_warmup_steps": 0,
            "loss_weight_lr": None,
        }
        assert not Augmentation(**paper["augmentation"]).active and not paper["amp"]
    network = DeepLO(model)
    assert (
        network.vertex_net.stem[0].in_channels == network.normal_net.stem[0].in_channels == 6
    )  # two 3-channel maps each
    assert network.pose_net.rotation_trunk is None and not network.shifts
    assert print_config("--recipe", "paper", "--heads", "split")["model"]["heads"] == "split"  # flags still override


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


def test_learning_rate_schedules():
    paper = LearningRate(TrainConfig(train=[], lr=1e-4), batches_per_epoch=10)
    assert [paper(s) for s in (0, 199, 200, 400)] == pytest.approx([1e-4, 1e-4, 5e-5, 2.5e-5])  # x0.5 every 20 epochs
    quick = LearningRate(TrainConfig(train=[], lr=1e-3, schedule="cosine", lr_warmup_steps=10, max_steps=100), 7)
    assert quick(0) == pytest.approx(1e-4 * 0.5 * (1 + np.cos(0))) and quick(9) == pytest.approx(
        1e-3 * 0.5 * (1 + np.cos(np.pi * 0.09))
    )
    assert quick(50) == pytest.approx(5e-4) and quick(100) == pytest.approx(0.0)


def test_the_loss_weights_learn_at_their_own_rate(pairs_store, tmp_path):
    """The weights s move about their learning rate a step (Adam), the network's parameters by theirs."""
    moved = {}
    for name, rate in (("same", None), ("own", 1e-2)):
        train(config(pairs_store, tmp_path / name, max_steps=5, lr=1e-5, loss_weight_lr=rate, val=[]))
        s = load_checkpoint(tmp_path / name / "last.pt", TINY)["loss_weights"]
        moved[name] = max(abs(value.item() + 3.0) for value in s.values())
    assert moved["same"] < 1e-4 and 0.02 < moved["own"] < 0.06, moved


# --- the fault suite: kill -9 of training, then --resume gives the same weights ----------------------


def train_process(url: str, out: Path, *extra: str) -> subprocess.Popen:
    args = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "train",
        "--data",
        f"{url}:00",
        "--out",
        str(out),
        "--mode",
        "sup",
        "--epochs",
        "12",
        "--batch-size",
        "4",
        "--loader-workers",
        "0",
        "--device",
        "cpu",
        "--width",
        "8",
        "--log-every",
        "1",
        "--seed",
        "5",
        *extra,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.Popen(args, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)


def logged(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_kill_9_of_training_then_resume_gives_the_same_weights_and_log(pairs_store, tmp_path):
    reference = train_process(pairs_store, tmp_path / "once")
    assert reference.wait(timeout=300) == 0, reference.stderr.read().decode()[-2000:]
    run = tmp_path / "killed"
    process = train_process(pairs_store, run)
    deadline = time.monotonic() + 300
    while not ((run / "last.pt").is_file() and any(r.get("epoch", 0) >= 1 and "loss" in r for r in logged(run))):
        assert process.poll() is None and time.monotonic() < deadline, "training ended before it could be killed"
        time.sleep(0.01)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    assert load_checkpoint(run / "last.pt")["step"] < 48
    resumed = train_process(pairs_store, run, "--resume")
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read().decode()[-2000:]
    once, twice = (torch.load(path / "last.pt", weights_only=True) for path in (tmp_path / "once", run))
    assert twice["step"] == once["step"] == 48
    for key in ("model", "loss_weights"):
        for name, value in once[key].items():
            assert torch.equal(value, twice[key][name]), f"{key}.{name}"
    for index, state in once["optimizer"]["state"].items():
        for name, value in state.items():
            assert torch.equal(value, twice["optimizer"]["state"][index][name]), f"optimizer {index}.{name}"
    steps = [(r["step"], "loss" in r) for r in logged(run)]
    assert steps == [(r["step"], "loss" in r) for r in logged(tmp_path / "once")]  # no step logged twice


@pytest.mark.parametrize(("geometry", "expected"), [(False, {"t", "r"}), (True, {"t", "r", "icp", "fov"})])
def test_geometry_adds_the_unsupervised_terms_to_supervised_pairs(geometry, expected):
    batch = random_pairs(has_gt=True)
    config = TrainConfig(train=[], mode="sup", geometry=geometry)
    t, q = torch.zeros(2, 3, requires_grad=True), torch.tensor([[1.0, 0, 0, 0]]).repeat(2, 1)
    loss, terms = objective(t, q, with_targets(batch, 0, config), config, LossBalance(), SMALL)
    assert set(terms) == expected and terms["t"].item() == 0.0
    loss.backward()
    assert (t.grad.abs().sum() > 0) == geometry  # at the true pose only the geometry pulls
