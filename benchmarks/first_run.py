"""First run against a warm run of a fresh install: `pipe odometry` and `pipe ingest-kitti` on the 50 real KITTI
scans, and ``import deeplo`` + ``Odometry().register_frame`` on one of them.

    python benchmarks/first_run.py                       # builds the wheel of this checkout
    python benchmarks/first_run.py --wheel dist/deeplo-0.1.0-py3-none-any.whl --runs 2

The wheel is installed once into a new virtual environment (``pip install WHEEL``, dependencies from the index); each
command then runs in a fresh copy of it, twice: cold (the install as it came) and warm (the second run, with what the
first one cached). ``--without-kernels`` adds a copy with the wheel's compiled kernels removed (numba compiles them at
first use, as on another CPU or under another numba). Prints seconds a run and the load average before each.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click

REPO = Path(__file__).resolve().parents[1]
SCANS = "kitti-odometry-seq00-frames000011-000060"
REGISTER = (
    "import glob, numpy as np, deeplo; scan = sorted(glob.glob('{root}/sequences/00/velodyne/*.bin'))[0]; "
    "deeplo.Odometry().register_frame(np.fromfile(scan, np.float32).reshape(-1, 4))"
)


def commands(root: Path, out: Path) -> dict[str, list[str]]:
    """Each measured command as arguments of the environment's python."""
    return {
        "pipe odometry": [
            "-m",
            "pipelines.cli",
            "odometry",
            "--root",
            str(root),
            "--sequences",
            "00",
            "--out",
            str(out / "odometry"),
        ],
        "pipe ingest-kitti": [
            "-m",
            "pipelines.cli",
            "ingest-kitti",
            "--root",
            str(root),
            "--sequences",
            "00",
            "--out",
            str(out / "kitti.zarr"),
            "--overwrite",
        ],
        "import + register_frame": ["-c", REGISTER.format(root=root)],
    }


def build_wheel(folder: Path) -> Path:
    """The wheel of this checkout (``pip wheel``, as ``pip install .`` builds it)."""
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(folder), str(REPO)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return next(folder.glob("deeplo-*.whl"))


def installed(wheel: Path, folder: Path) -> Path:
    """A new virtual environment with ``wheel`` and its dependencies."""
    subprocess.run([sys.executable, "-m", "venv", str(folder)], check=True)
    subprocess.run(
        [str(folder / "bin" / "python"), "-m", "pip", "install", "-q", str(wheel)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return folder


def strip_kernels(environment: Path) -> None:
    """Remove the wheel's compiled kernels (numba's cache files) from an environment."""
    for cached in environment.glob("lib/python*/site-packages/deeplo/**/__pycache__/*.nb[ic]"):
        cached.unlink()


def timed(python: Path, args: list[str], cwd: Path) -> float:
    """Wall seconds of one run; its output is shown only when it fails."""
    env = {key: value for key, value in os.environ.items() if key != "NUMBA_CACHE_DIR"}
    started = time.perf_counter()
    done = subprocess.run([str(python), *args], cwd=cwd, env=env, capture_output=True, text=True)
    if done.returncode:
        raise click.ClickException(f"{' '.join(args)} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    return time.perf_counter() - started


@click.command()
@click.option(
    "--wheel", type=click.Path(exists=True, dir_okay=False, path_type=Path), help="Default: build this checkout's."
)
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=lambda: Path(os.environ.get("DEEPLO_TEST_DATA", REPO.parent / "shared" / "data")),
    help="The folder holding the real scans' folder (default $DEEPLO_TEST_DATA or ../shared/data).",
)
@click.option("--runs", default=1, show_default=True, help="Cold and warm runs of each command, each in a new copy.")
@click.option("--without-kernels", is_flag=True, help="Also measure copies without the wheel's compiled kernels.")
def main(wheel: Path | None, data: Path, runs: int, without_kernels: bool) -> None:
    root = data / SCANS
    if not root.is_dir():
        raise click.ClickException(f"{root}: the real scans are not there (--data)")
    with tempfile.TemporaryDirectory(prefix="first-run-") as scratch:
        scratch = Path(scratch)
        wheel = wheel or build_wheel(scratch / "wheel")
        base = installed(wheel, scratch / "base")
        variants = {"as installed": False, **({"without kernels": True} if without_kernels else {})}
        click.echo(
            f"| Command | Install | Cold (s) | Warm (s) | Cold / warm | Load average |\n{'| --- ' * 2}{'| ---: ' * 4}|"
        )
        for name, args in commands(root, scratch / "out").items():
            for variant, strip in variants.items():
                for _ in range(runs):
                    copy = scratch / "copy"
                    shutil.rmtree(copy, ignore_errors=True)
                    shutil.copytree(base, copy, symlinks=True)
                    if strip:
                        strip_kernels(copy)
                    load = os.getloadavg()[0]
                    cold, warm = (timed(copy / "bin" / "python", args, scratch) for _ in range(2))
                    click.echo(f"| {name} | {variant} | {cold:.1f} | {warm:.1f} | {cold / warm:.2f} | {load:.1f} |")


if __name__ == "__main__":
    main()
