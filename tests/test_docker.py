"""The Docker image's logic, read from the Dockerfile (no Docker daemon needed): a non-root user, /data (the
mounted folder) as working directory and as the base of every default path, and the entry point's mount warning."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from deeplo.io.catalog import PATH_KEYS, load_catalog

REPO = Path(__file__).resolve().parents[1]


def instructions() -> list[tuple[str, str]]:
    """The Dockerfile's ``(INSTRUCTION, arguments)``, continuation lines joined, comments left out."""
    text = "\n".join(
        line for line in (REPO / "Dockerfile").read_text().splitlines() if not line.lstrip().startswith("#")
    )
    steps = [line.split(None, 1) for line in text.replace("\\\n", "").splitlines() if line.strip()]
    return [(step[0].upper(), step[1] if len(step) > 1 else "") for step in steps]


def last(kind: str) -> str:
    return [arguments for instruction, arguments in instructions() if instruction == kind][-1]


def paths(values, found=None) -> list[str]:
    """Every catalog path value (``PATH_KEYS``)."""
    found = [] if found is None else found
    if isinstance(values, dict):
        for key, value in values.items():
            if key in PATH_KEYS and isinstance(value, str):
                found.append(value)
            else:
                paths(value, found)
    elif isinstance(values, list):
        for value in values:
            paths(value, found)
    return found


def test_the_image_runs_as_a_user_it_creates_in_the_mounted_folder():
    user = last("USER")
    assert user not in ("root", "0") and not user.startswith("0:")
    (created,) = [a for i, a in instructions() if i == "RUN" and "useradd" in a]
    useradd = shlex.split(created[created.index("useradd") :].split("&&")[0])
    assert useradd[-1] == user and useradd[useradd.index("--uid") + 1] != "0", useradd
    assert last("WORKDIR") == "/data"
    assert [i for i, _ in instructions()][-3:] == ["WORKDIR", "ENTRYPOINT", "CMD"]  # nothing runs as root after USER
    assert "/app/out" not in (REPO / "Dockerfile").read_text()


def test_the_image_catalog_puts_every_default_path_under_data(tmp_path):
    env = dict(arg.split("=", 1) for i, a in instructions() if i == "ENV" for arg in shlex.split(a))
    catalog = env["DEEPLO_CATALOG"]
    (run,) = [a for i, a in instructions() if i == "RUN" and catalog in a]
    words = shlex.split(run)
    start = words.index("-c")
    code, source, target = words[start + 1 : start + 4]
    assert target == catalog and source == "/data/data_catalog.yaml"
    data, app = tmp_path / "data", tmp_path / "app"  # the image's folders, here
    data.mkdir(), app.mkdir()
    shutil.copy(REPO / "data_catalog.yaml", data / "data_catalog.yaml")
    subprocess.run(
        [sys.executable, "-c", code, str(data / "data_catalog.yaml"), str(app / "data_catalog.yaml")], check=True
    )
    resolved = load_catalog(app / "data_catalog.yaml")
    found = paths(resolved)
    assert len(found) >= 5, found  # kitti and oxford raw roots and stores, the sample folder
    assert all(Path(p).is_relative_to(data) for p in found), found
    assert resolved["kitti"]["store"]["url"] == str(data / "out" / "kitti.zarr")
    assert resolved["kitti"]["projection"] == load_catalog(REPO / "data_catalog.yaml")["kitti"]["projection"]


@pytest.mark.skipif(shutil.which("pipe") is None, reason="the pipe script is not installed")
def test_the_entry_point_runs_pipe_and_warns_when_data_is_no_mount():
    command = json.loads(last("ENTRYPOINT")) + json.loads(last("CMD"))
    assert command[:2] == ["sh", "-c"] and command[3:] == ["pipe", "--help"]
    result = subprocess.run(
        command, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120
    )
    assert result.returncode == 0 and "Usage: pipe" in result.stdout, result.stderr
    if " /data " not in Path("/proc/self/mountinfo").read_text():
        assert result.stderr.startswith("deeplo: /data is not a mounted folder: outputs are lost with the container")
