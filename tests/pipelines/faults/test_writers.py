"""One writer at a time: a second ingest of a group or a second trainer in a run folder is refused naming
the holder, and a lock left by a dead process is taken over with a line."""

from __future__ import annotations

import json
import socket
import subprocess
import time

from tests.helpers.faults import gone_pid, ingest, last_line, pipe, train, write_lock


def test_a_second_ingest_of_a_group_is_refused_naming_the_holder(kitti_root, catalog, scheduler, done_store, tmp_path):
    holder = subprocess.Popen(["sleep", "60"])
    try:
        write_lock(done_store / "00.lock", holder.pid)
        result = ingest(catalog, kitti_root, done_store, scheduler)
    finally:
        holder.kill()
        (done_store / "00.lock").unlink()
    assert result.exit_code == 1
    assert last_line(result).startswith(
        f"Error: {done_store}/00: another writer holds it (pid {holder.pid} on {socket.gethostname()}"
    )


def test_a_lock_left_by_a_dead_process_is_taken_over_with_a_line(kitti_root, catalog, scheduler, done_store):
    pid = gone_pid()
    write_lock(done_store / "00.lock", pid)
    result = ingest(catalog, kitti_root, done_store, scheduler)
    assert result.exit_code == 0, result.output
    assert f"{done_store}/00: taking over the lock of a writer that is gone (pid {pid} on" in result.output
    assert not (done_store / "00.lock").exists()


def test_a_second_trainer_in_a_run_folder_is_refused(done_store, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(["sleep", "60"])
    try:
        write_lock(out / "train.lock", holder.pid)
        result = train("--data", f"{done_store}:00", "--out", out, "--max-steps", 1)
    finally:
        holder.kill()
    assert result.exit_code == 1 and f"Error: {out}: another writer holds it (pid {holder.pid}" in last_line(result)
    assert sorted(p.name for p in out.iterdir()) == ["train.lock"]


def test_a_second_trainer_is_refused_before_any_setup(store, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(["sleep", "60"])
    try:
        (out / "train.lock").write_text(
            json.dumps({"pid": holder.pid, "host": socket.gethostname(), "started": time.time()})
        )
        result = pipe("train", "--data", f"{tmp_path / 'absent.zarr'}:00", "--out", out, "--overwrite")
    finally:
        holder.kill()
    assert result.exit_code == 1 and f"Error: {out}: another writer holds it (pid {holder.pid}" in last_line(result)
