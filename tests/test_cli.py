"""`pipe --help` and every `pipe STAGE --help` stay instant: no heavy import before a command runs."""

import json
import subprocess
import sys

from click.testing import CliRunner

from pipelines.cli import COMMANDS, main

HEAVY = ("torch", "numpy", "scipy", "dask", "distributed", "zarr", "numba", "matplotlib", "tqdm")

LOAD_EVERY_COMMAND = """
import json, sys
import click
from pipelines.cli import main
ctx = click.Context(main)
loaded = {name: main.get_command(ctx, name).name for name in main.list_commands(ctx)}
heavy = sorted(m for m in sys.modules if m.split(".")[0] in %r)
print(json.dumps({"loaded": loaded, "heavy": heavy}))
"""


def test_importing_the_cli_and_every_command_imports_no_heavy_module():
    # a fresh interpreter: this test process has imported torch etc. long ago
    bare = subprocess.run([sys.executable, "-c", "import sys, pipelines.cli; print(sorted(sys.modules))"],
                          capture_output=True, text=True, check=True)
    assert not [m for m in json.loads(bare.stdout.replace("'", '"')) if m.split(".")[0] in HEAVY]
    every = subprocess.run([sys.executable, "-c", LOAD_EVERY_COMMAND % (HEAVY,)], capture_output=True, text=True, check=True)
    result = json.loads(every.stdout)
    assert result["heavy"] == [], f"a stage module imports {result['heavy']} at its top level"
    assert result["loaded"] == {name: name for name in COMMANDS}  # each registered name is that command


def test_help_lists_every_command_and_each_stage_answers_help():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    assert all(name in result.output for name in COMMANDS)
    for name in COMMANDS:
        stage = CliRunner().invoke(main, [name, "--help"])
        assert stage.exit_code == 0 and "Usage:" in stage.output, (name, stage.output)


def test_an_unknown_command_is_a_usage_error():
    result = CliRunner().invoke(main, ["no-such-stage"])
    assert result.exit_code == 2 and "No such command" in result.output
