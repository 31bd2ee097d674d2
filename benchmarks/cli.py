"""CLI start-up: time of `pipe --help` and of every `pipe STAGE --help`, each in a fresh interpreter.

    python benchmarks/cli.py             # best of 5 a command
    python benchmarks/cli.py --runs 10

Target: every one under 0.5 s. The best of several runs is printed, wall time and the CPU time of
the command's process (what it costs when other jobs hold the cores), with the load average and the
modules over 20 ms that `pipe --help` imports.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time

import click

TARGET_S = 0.5


def seconds(args: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of one ``pipe ARGS`` in a new interpreter (start-up, imports and the help text)."""
    before, started = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipelines.cli", *args], check=True, capture_output=True)
    wall, after = time.perf_counter() - started, resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def slowest_imports(args: list[str], over_ms: float = 20.0) -> list[tuple[str, float]]:
    """Top-level packages whose import (cumulative, ``-X importtime``) took over ``over_ms``."""
    result = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "pipelines.cli", *args], check=True, capture_output=True, text=True
    )
    slow = {}
    for line in result.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line or "cumulative" in line:
            continue
        _, cumulative, name = (field.strip() for field in line.removeprefix("import time:").split("|"))
        if not name.startswith(" ") and "." not in name and int(cumulative) / 1000 > over_ms:
            slow[name] = int(cumulative) / 1000
    return sorted(slow.items(), key=lambda item: -item[1])


@click.command()
@click.option("--runs", default=5, show_default=True, help="Runs a command; the best is printed.")
def main(runs: int) -> None:
    from pipelines.cli import COMMANDS

    print(f"python {sys.version.split()[0]}, load {os.getloadavg()[0]:.1f}; best of {runs} runs, target < {TARGET_S} s")
    seconds(["--version"])  # warms the file cache
    worst = 0.0
    for args in (["--help"], *([name, "--help"] for name in COMMANDS)):
        times = [seconds(args) for _ in range(runs)]
        best, cpu = min(wall for wall, _ in times), min(cpu for _, cpu in times)
        worst = max(worst, best)
        print(
            f"pipe {' '.join(args):28s} {best:.3f} s wall, {cpu:.3f} s "
            f"CPU{'' if best < TARGET_S else '  over the target'}"
        )
    print(
        f"slowest {worst:.3f} s: {'target met' if worst < TARGET_S else 'target NOT met'} (load "
        f"{os.getloadavg()[0]:.1f})"
    )
    imports = ", ".join(f"{name} {ms:.0f} ms" for name, ms in slowest_imports(["--help"]))
    print(f"`pipe --help` imports (cumulative, > 20 ms): {imports}")


if __name__ == "__main__":
    main()
