"""The writer's lock (`deeplo.runtime.lock`): another host's lock is never taken over, a reused pid is no
holder."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest

from deeplo.runtime import lock
from tests.helpers.faults import gone_pid, write_lock


def test_a_lock_of_another_host_is_never_taken_over_and_a_reused_pid_is_no_holder(tmp_path):
    path = tmp_path / "x.lock"
    write_lock(path, gone_pid(), host="elsewhere")
    with pytest.raises(lock.Locked, match="pid .* on elsewhere"):
        lock.acquire(path, "x")
    if not Path("/proc/self/stat").is_file():
        pytest.skip("no /proc: a process's start time is unknown here")
    live = subprocess.Popen(["sleep", "60"])
    try:
        write_lock(path, live.pid, started=time.time() - 3600)  # taken an hour before this process started
        notices = []
        lock.acquire(path, "x", notices.append)
    finally:
        live.kill()
    assert len(notices) == 1 and notices[0].startswith(
        f"x: taking over the lock of a writer that is gone (pid {live.pid} on "
    )
    assert json.loads(path.read_text())["pid"] == os.getpid()
    lock.release(path)
    assert not path.exists()
