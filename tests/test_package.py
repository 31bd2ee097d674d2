"""The package as a user installs it: the built-in catalog is the checkout's, and the wheel runs outside the
checkout."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

from deeplo.io.catalog import BUILT_IN, load_built_in_catalog, load_catalog

REPO = Path(__file__).resolve().parents[1]
CATALOG = REPO / "data_catalog.yaml"
PACKAGED = REPO / "deeplo" / "resources" / "data_catalog.yaml"


def test_the_built_in_catalog_is_the_checkout_catalog():
    assert PACKAGED.is_symlink() and os.path.samefile(PACKAGED, CATALOG)
    assert BUILT_IN.read_bytes() == CATALOG.read_bytes()  # the imported deeplo's, also where it is installed


def test_the_built_in_catalog_takes_its_paths_from_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    catalog = load_built_in_catalog()
    assert catalog["sample"]["out"] == str(tmp_path / "sample_data")
    assert catalog["kitti"]["store"]["url"] == str(tmp_path / "out" / "kitti.zarr")
    assert catalog["kitti"]["projection"] == load_catalog(CATALOG)["kitti"]["projection"]


def build_wheel(out: Path) -> Path:
    """The wheel of a copy of the checkout's sources (offline where setuptools is recent enough)."""
    source = out / "source"
    source.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md", "data_catalog.yaml", "deeplo", "pipelines"):
        if (REPO / name).is_dir():  # the catalog's link inside the package stays a link
            shutil.copytree(REPO / name, source / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(REPO / name, source / name)
    offline = int(importlib.metadata.version("setuptools").split(".")[0]) >= 77  # pyproject's build requirement
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--quiet",
            "--no-deps",
            "--wheel-dir",
            str(out / "dist"),
            *(["--no-build-isolation", "--no-index"] if offline else []),
            str(source),
        ],
        check=True,
    )
    (wheel,) = (out / "dist").glob("deeplo-*.whl")
    return wheel


def fresh_venv(folder: Path) -> Path:
    """A venv without deeplo that sees this environment's other packages (nothing is downloaded); its bin folder."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True)
    python = folder / "bin" / "python"
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    ours = dict.fromkeys(sysconfig.get_paths()[key] for key in ("purelib", "platlib"))
    Path(purelib, "environment.pth").write_text("".join(f"import site; site.addsitedir({path!r})\n" for path in ours))
    return folder / "bin"


def test_the_wheel_runs_outside_the_checkout(tmp_path):
    wheel = build_wheel(tmp_path)
    with zipfile.ZipFile(wheel) as archive:
        assert archive.read("deeplo/resources/data_catalog.yaml") == CATALOG.read_bytes()
        kernels = {Path(name).name.split("-")[0] for name in archive.namelist() if name.endswith(".nbi")}
    assert {"normals._normals_kernel", "projection._scatter_nearest", "refine._accumulate"} <= kernels  # compiled
    bin_folder = fresh_venv(tmp_path / "venv")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(bin_folder / "python"),
            "install",
            "--quiet",
            "--no-deps",
            "--no-index",
            "--force-reinstall",
            str(wheel),
        ],
        check=True,
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DEEPLO_CATALOG")}

    def pipe(*args: str) -> str:
        result = subprocess.run([bin_folder / "pipe", *args], cwd=empty, env=env, capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        return result.stdout

    where = subprocess.run(
        [bin_folder / "python", "-c", "import deeplo; print(deeplo.__file__)"],
        cwd=empty,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert Path(where).is_relative_to(tmp_path / "venv")
    assert "--sequences" in pipe("ingest-kitti", "--help")
    pipe("make-sample", "--frames", "3", "--held-out-frames", "0", "--robotcar-length", "0")
    assert len(list((empty / "sample_data" / "kitti" / "sequences" / "00" / "velodyne").glob("*.bin"))) == 3
