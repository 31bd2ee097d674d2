"""`pipe --help` and every `pipe STAGE --help` stay instant: no heavy import before a command runs."""

import inspect
import json
import re
import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

from pipelines.cli import COMMANDS, main
from pipelines.options import DEVICE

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
    bare = subprocess.run(
        [sys.executable, "-c", "import sys, pipelines.cli; print(sorted(sys.modules))"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert not [m for m in json.loads(bare.stdout.replace("'", '"')) if m.split(".")[0] in HEAVY]
    every = subprocess.run(
        [sys.executable, "-c", LOAD_EVERY_COMMAND % (HEAVY,)], capture_output=True, text=True, check=True
    )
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


WORKFLOW = [
    "make-sample",
    "ingest-kitti",
    "ingest-scans",
    "build-oxford-submaps",
    "train",
    "infer",
    "odometry",
    "evaluate",
    "loss-landscape",
    "show",
    "map",
    "verify",
    "demo",
]


def commands() -> dict[str, click.Command]:
    ctx = click.Context(main)
    return {name: main.get_command(ctx, name) for name in main.list_commands(ctx)}


def test_help_lists_the_commands_in_workflow_order_with_whole_first_sentences():
    output = CliRunner().invoke(main, ["--help"], terminal_width=100).output
    listing = output.split("Commands:", 1)[1]
    assert [
        line.split()[0] for line in listing.splitlines() if line.startswith("  ") and not line.startswith("   ")
    ] == WORKFLOW
    flat = "".join(listing.split())  # the help wraps lines at spaces and hyphens
    for name, command in commands().items():
        sentence = " ".join(inspect.cleandoc(command.help).split("\n\n")[0].split())
        sentence = re.match(r".*?[.!?](?=\s+[A-Z]|$)", sentence).group(0)
        assert "".join(f"{name} {sentence}".split()) in flat, (name, sentence)


def test_every_option_of_every_command_has_help_text():
    missing = [
        f"{name} {param.opts[0]}"
        for name, command in commands().items()
        for param in command.params
        if isinstance(param, click.Option) and not param.hidden and not (param.help or "").strip()
    ]
    assert missing == []


def test_device_is_one_type_with_default_auto_in_every_command():
    devices = {
        name: param for name, command in commands().items() for param in command.params if "--device" in param.opts
    }
    assert set(devices) == {"train", "infer", "odometry", "loss-landscape"}
    for name, param in devices.items():
        assert param.type is DEVICE and param.default == "auto", name
    assert [DEVICE.convert(value, None, None) for value in ("auto", "cpu")] == ["auto", "cpu"]
    import torch

    for value, needed in (("cuda", 1), ("cuda:1", 2)):  # a device that is not here is refused as the option is read
        if torch.cuda.device_count() >= needed:
            assert DEVICE.convert(value, None, None) == value
        else:
            with pytest.raises(click.BadParameter, match=f"device {value}: "):
                DEVICE.convert(value, None, None)
    for value in ("gpu", "cuda:", "cuda:x", "CPU"):
        with pytest.raises(click.BadParameter, match="auto, cpu, cuda or cuda:N"):
            DEVICE.convert(value, None, None)


def test_one_word_for_each_input_and_kind_of_worker():
    spelled = {
        name: {opt for param in command.params if not getattr(param, "hidden", False) for opt in param.opts}
        for name, command in commands().items()
    }
    assert all(
        "--workers" not in options and "--raw-root" not in options and "--traversals" not in options
        for options in spelled.values()
    )
    assert {name for name, options in spelled.items() if "--dask-workers" in options} == {
        "ingest-kitti",
        "ingest-scans",
        "build-oxford-submaps",
    }
    assert {name for name, options in spelled.items() if "--loader-workers" in options} == {"train", "infer"}
    assert (
        "--data" in spelled["verify"]
        and "--sequences" in spelled["build-oxford-submaps"]
        and "--root" in spelled["infer"]
    )


def parsed(name: str, args: list[str]) -> dict:
    """The values the command ``name`` takes from ``args`` (parsed and checked, not run)."""
    return commands()[name].make_context(name, list(args)).params


@pytest.mark.parametrize(
    "name, old",
    [("infer", "--raw-root"), ("train", "--workers"), ("ingest-kitti", "--workers"), ("evaluate", "--gt")],
)
def test_an_old_spelling_is_an_unknown_option(name, old):
    with pytest.raises(click.NoSuchOption):
        parsed(name, [old, "x"])
