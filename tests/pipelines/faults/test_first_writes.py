"""Every first write is resumable or discarded: a group whose creation was cut short, a run folder that
holds a run, a store whose ingest did not finish."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import zarr

from tests.helpers import tree_digest
from tests.helpers.faults import ingest, last_line, train


def cut_group(store: Path, done_store: Path, keep: str) -> None:
    """``store`` as an interrupted first ingest leaves it: ``zarr.json`` only, or attributes without ``done``."""
    root = zarr.open_group(str(store), mode="a")
    group = root.create_group("00")
    if keep == "attributes without done":  # what deeplo before attributes-last left when killed there
        group.attrs.update(dict(zarr.open_group(str(done_store), mode="r")["00"].attrs))


@pytest.mark.parametrize("keep", ["zarr.json only", "attributes without done"])
def test_a_group_whose_creation_was_cut_short_is_created_afresh(
    kitti_root, catalog, scheduler, done_store, tmp_path, keep
):
    store = tmp_path / "cut.zarr"
    cut_group(store, done_store, keep)
    result = ingest(catalog, kitti_root, store, scheduler)
    assert result.exit_code == 0, result.output
    assert "a group left partly created by an interrupted run" in result.output
    assert tree_digest(store) == tree_digest(done_store)


def test_a_new_run_in_a_run_folder_needs_overwrite_and_resume_checks_the_checkpoint(done_store, tmp_path):
    out = tmp_path / "run"
    first = train("--data", f"{done_store}:00", "--mode", "sup", "--out", out, "--max-steps", 2)
    assert first.exit_code == 0, first.output
    again = train("--data", f"{done_store}:00", "--mode", "uns", "--lr", 3e-4, "--out", out)
    assert again.exit_code == 1
    assert last_line(again) == (
        f"Error: {out}: holds a run (config.json, last.pt, metrics.jsonl); --resume continues it, "
        "--overwrite replaces it"
    )
    # a new run's config.json beside an old run's last.pt (a new run cut short before its first save, by older deeplo)
    config = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**config, "mode": "uns", "lr": 3e-4}))
    resumed = train("--out", out, "--resume")
    assert resumed.exit_code == 1
    assert last_line(resumed) == (
        f"Error: {out / 'last.pt'} is not of the run {out / 'config.json'} records: lr 0.0003 "
        f"(checkpoint {config['lr']!r}), mode 'uns' (checkpoint 'sup'); start a new run "
        "(--overwrite) instead"
    )
    replaced = train("--data", f"{done_store}:00", "--mode", "uns", "--out", out, "--max-steps", 1, "--overwrite")
    assert replaced.exit_code == 0, replaced.output
    assert json.loads((out / "config.json").read_text())["mode"] == "uns"


def test_training_on_a_partly_ingested_store_is_refused(done_store, tmp_path):
    store = tmp_path / "partial.zarr"
    subprocess.run(["cp", "-r", str(done_store), str(store)], check=True)
    zarr.open_group(str(store), mode="r+", use_consolidated=False)["00"]["done"][4:] = False
    zarr.consolidate_metadata(str(store))
    result = train("--data", f"{store}:00", "--out", tmp_path / "run", "--max-steps", 1)
    assert result.exit_code == 1
    assert last_line(result) == (
        f"Error: {store}/00: 4 of 12 frames done (its ingest did not finish); rerun the ingest "
        "to finish the store before training on it"
    )
