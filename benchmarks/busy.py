"""Each compute command idle and beside one competing CPU-bound process, back to back: `pipe odometry --checkpoint
default` and `pipe infer` on the 50 real KITTI scans, and a short `pipe train` on them.

    python benchmarks/busy.py                      # 2 rounds, the commands' default --threads
    python benchmarks/busy.py --rounds 3 --threads 2

A round runs each command alone, then again with a busy loop (``python -c 'while True: pass'``) beside it; the rate
beside it over the rate alone is the last column (1.0: unaffected; one of two cores taken leaves 0.5 to a command that
used both). Prints wall seconds and the 1-minute load average before each run (other work on the machine counts).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import click

REPO = Path(__file__).resolve().parents[1]
SCANS = "kitti-odometry-seq00-frames000011-000060"


def commands(root: Path, store: str, out: Path, threads: list[str]) -> dict[str, list[str]]:
    """The measured commands' ``pipe`` arguments."""
    return {
        "pipe odometry --checkpoint default": [
            "odometry",
            "--root",
            str(root),
            "--sequences",
            "00",
            "--checkpoint",
            "default",
            "--out",
            str(out / "odometry"),
            *threads,
        ],
        "pipe infer --checkpoint default": [
            "infer",
            "--checkpoint",
            "default",
            "--data",
            store,
            "--sequences",
            "00",
            "--out",
            str(out / "infer"),
            *threads,
        ],
        "pipe train (8 steps of 4 pairs)": [
            "train",
            "--data",
            f"{store}:00",
            "--max-steps",
            "8",
            "--batch-size",
            "4",
            "--loader-workers",
            "0",
            "--out",
            str(out / "train"),
            "--overwrite",
            *threads,
        ],
    }


def pipe(args: list[str]) -> float:
    """Wall seconds of one ``pipe ARGS``; its output is shown only when it fails."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pipelines.cli", *args], capture_output=True, text=True, cwd=REPO)
    if done.returncode:
        raise click.ClickException(f"pipe {' '.join(args)} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    return time.perf_counter() - started


@contextlib.contextmanager
def competitor(busy: bool) -> Iterator[None]:
    """One CPU-bound process running beside the block (none when not ``busy``)."""
    process = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        yield
    finally:
        if process is not None:
            process.kill()
            process.wait()


@click.command()
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=lambda: Path(os.environ.get("DEEPLO_TEST_DATA", REPO.parent / "shared" / "data")),
    help="The folder holding the real scans' folder (default $DEEPLO_TEST_DATA or ../shared/data).",
)
@click.option("--rounds", default=2, show_default=True, help="Idle-then-busy rounds of each command.")
@click.option("--threads", type=int, help="--threads of every command. Default: theirs (the free cores).")
def main(data: Path, rounds: int, threads: int | None) -> None:
    root = data / SCANS
    if not root.is_dir():
        raise click.ClickException(f"{root}: the real scans are not there (--data)")
    with tempfile.TemporaryDirectory(prefix="busy-") as scratch:
        store = str(Path(scratch) / "kitti.zarr")
        pipe(["ingest-kitti", "--root", str(root), "--sequences", "00", "--out", store])
        extra = ["--threads", str(threads)] if threads else []
        click.echo(
            f"{os.cpu_count()} cores; --threads {threads or 'default'}\n\n"
            "| Command | Round | Alone (s) | Load | Beside a busy process (s) | Load | Rate beside / alone |\n"
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"
        )
        for name, args in commands(root, store, Path(scratch), extra).items():
            for round_ in range(1, rounds + 1):
                seconds, loads = [], []
                for busy in (False, True):
                    loads.append(os.getloadavg()[0])
                    with competitor(busy):
                        seconds.append(pipe(args))
                click.echo(
                    f"| {name} | {round_} | {seconds[0]:.1f} | {loads[0]:.1f} | {seconds[1]:.1f} | {loads[1]:.1f} "
                    f"| {seconds[0] / seconds[1]:.2f} |"
                )


if __name__ == "__main__":
    main()
