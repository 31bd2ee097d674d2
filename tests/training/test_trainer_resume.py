"""Resuming a run: it continues exactly, as recorded, and refuses other settings."""

from __future__ import annotations

import json

import pytest
import torch

from deeplo.network.checkpoint import load_checkpoint
from deeplo.training.trainer import train
from tests.helpers.training import (
    config,
    error_line,
    replace_config,
    train_cli,
)

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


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
