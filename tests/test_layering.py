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


# deeplo's packages from the bottom up: each imports only packages below it (and itself)
LAYERS = (
    "runtime",
    "config",
    "geometry",
    "maps",
    "io",
    "synth",
    "evaluate",
    "network",
    "training",
    "odometry",
    "figures",
)


def deeplo_imports(path: Path, top_level_only: bool = False) -> set[str]:
    """The deeplo modules and packages ``path`` imports (anywhere in it, or in its top-level statements only)."""
    module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else ast.walk(tree)
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(
                    [*package.split(".")[: len(package.split(".")) - node.level + 1], *filter(None, [base])]
                )
            found |= {
                f"{base}.{a.name}"
                if (REPO / f"{base}.{a.name}".replace(".", "/")).exists()
                or (REPO / (f"{base}.{a.name}".replace(".", "/") + ".py")).exists()
                else base
                for a in node.names
            }
    return {name for name in found if name.split(".")[0] == "deeplo" and name != module}


def library_modules() -> list[Path]:
    return sorted((REPO / "deeplo").rglob("*.py"))


def test_each_package_imports_only_the_packages_below_it():
    assert sorted(p.name for p in (REPO / "deeplo").iterdir() if p.is_dir() and (p / "__init__.py").exists()) == sorted(
        LAYERS
    )
    upward = []
    for path in library_modules():
        layer = path.relative_to(REPO / "deeplo").parts[0]
        for name in deeplo_imports(path):
            target = name.split(".")[1] if "." in name else None
            if layer in LAYERS and target in LAYERS and LAYERS.index(target) > LAYERS.index(layer):
                upward.append(f"{path.relative_to(REPO)} -> {name}")
    assert upward == []


def test_no_module_imports_itself_through_a_circle():
    graph = {}
    for path in library_modules():
        module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        graph[module] = {name for name in deeplo_imports(path, top_level_only=True)}
    state: dict[str, int] = {}

    def circle(module: str, stack: list[str]) -> list[str] | None:
        state[module] = 1
        for name in sorted(graph.get(module, ())):
            if state.get(name) == 1:
                return [*stack, module, name]
            if name in graph and not state.get(name) and (found := circle(name, [*stack, module])):
                return found
        state[module] = 2
        return None

    assert [c for module in sorted(graph) if not state.get(module) and (c := circle(module, []))] == []


def test_a_small_top_level_and_a_docstring_for_every_package():
    entries = [p.name for p in (REPO / "deeplo").iterdir() if p.suffix == ".py" or (p / "__init__.py").exists()]
    assert len(entries) <= 12, entries
    assert all(ast.get_docstring(ast.parse((REPO / "deeplo" / name / "__init__.py").read_text())) for name in LAYERS)


def test_modules_stay_under_400_lines_and_functions_under_60():
    long = []
    for path in [*library_modules(), *sorted((REPO / "pipelines").rglob("*.py"))]:
        text = path.read_text()
        if text.count("\n") > 400:
            long.append(f"{path.relative_to(REPO)}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno >= 60:
                long.append(f"{path.relative_to(REPO)}::{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert long == []


def defined_names(module: str) -> set[str]:
    """The names ``module`` defines at its top level (a package: also its modules and what its facade imports)."""
    path = REPO / module.replace(".", "/")
    path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
    tree = ast.parse(path.read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for target in targets for n in ast.walk(target) if isinstance(n, ast.Name)}
    if path.name == "__init__.py":
        names |= {p.stem for p in path.parent.iterdir() if p.suffix == ".py" or (p / "__init__.py").exists()}
        names |= {a.asname or a.name for n in tree.body if isinstance(n, ast.ImportFrom) for a in n.names}
        names |= {"Odometry", "scan_maps"} if module == "deeplo" else set()  # its two entry points, loaded lazily
    return names


def test_each_name_is_imported_from_the_module_that_defines_it():
    files = [*library_modules(), *(REPO / d for d in ("pipelines", "tests", "benchmarks"))]
    paths = [p for f in files for p in ([f] if f.suffix == ".py" else sorted(f.rglob("*.py")))]
    elsewhere = [
        f"{path.relative_to(REPO)}: from {node.module} import {alias.name}"
        for path in paths
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] == "deeplo"
        for alias in node.names
        if alias.name not in defined_names(node.module)
    ]
    assert elsewhere == []
