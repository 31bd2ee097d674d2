"""The package's layers: `deeplo` never imports `pipelines`, and inference loads neither the trainer nor plotting."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# torch itself imports tqdm and torch.nn.parallel.distributed, so these are deeplo's own training and plotting modules
NOT_FOR_INFERENCE = (
    "matplotlib",
    "deeplo.training.trainer",
    "deeplo.training.distributed",
    "deeplo.training.validation",
    "deeplo.training.run_log",
    "deeplo.evaluate.plots",
)


def test_importing_inference_loads_no_training_or_plotting_code():
    code = "import json, sys, deeplo.odometry.infer, deeplo.odometry.odometry; print(json.dumps(sorted(sys.modules)))"
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert [m for m in loaded if m.startswith(NOT_FOR_INFERENCE)] == []


def test_the_library_never_imports_the_command_line():
    arrows = []
    for path in sorted((REPO / "deeplo").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            arrows += [f"{path.relative_to(REPO)}: {name}" for name in names if name.split(".")[0] == "pipelines"]
    assert arrows == []
