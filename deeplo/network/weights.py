"""Weights that ship with the package: ``deeplo/resources/weights/NAME.pt``, beside its config and provenance.

``default`` was trained on generated drives only (``NAME.config.json`` holds the run's resolved config,
``PROVENANCE.md`` the commands): the network a user starts fine-tuning from.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SHIPPED = ("default",)


def shipped_checkpoint(name: str) -> Path:
    """The file of the shipped checkpoint ``name``; ``FileNotFoundError`` naming it when the package lacks it."""
    path = Path(str(resources.files("deeplo").joinpath("resources", "weights", f"{name}.pt")))
    if name not in SHIPPED or not path.is_file():
        raise FileNotFoundError(f"no shipped checkpoint {name!r} (shipped: {', '.join(SHIPPED)}) at {path}")
    return path


def resolve_checkpoint(checkpoint: str | Path) -> Path:
    """A shipped checkpoint's file for its name (e.g. ``default``), else ``checkpoint`` as a path."""
    return shipped_checkpoint(str(checkpoint)) if str(checkpoint) in SHIPPED else Path(checkpoint)


def export_weights(checkpoint: Path, out: Path) -> Path:
    """``checkpoint`` without its optimiser and random-number states (what resuming needs, inference and
    ``--init-from`` do not): about a third of the size, with the digest of the tensors it keeps. The source is
    checked against its own digest first. Writes ``out`` and returns it."""
    import torch

    from deeplo.network.checkpoint import read_verified, with_digest

    state = read_verified(checkpoint)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(with_digest({key: value for key, value in state.items() if key not in ("optimizer", "rng")}), out)
    return out
