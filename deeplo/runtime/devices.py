"""Device names, one spelling everywhere: ``auto`` (CUDA when present), ``cpu``, ``cuda`` or ``cuda:N``."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

DEVICES = "auto|cpu|cuda|cuda:N"


def check_device(name: str) -> str:
    """``name`` when it is one of `DEVICES`, else a ValueError naming them."""
    if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", name):
        raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {name!r}")
    return name


def check_available(name: str) -> str:
    """``name`` when it is one of `DEVICES` and that device is here (CUDA for ``cuda``, GPU N for ``cuda:N``), else a
    ValueError saying what there is; ``auto`` and ``cpu`` always are."""
    if not check_device(name).startswith("cuda"):
        return name
    import torch

    if not torch.cuda.is_available():
        raise ValueError(f"device {name}: CUDA is not available here (use --device cpu or auto)")
    count = torch.cuda.device_count()
    if ":" in name and int(name.partition(":")[2]) >= count:
        raise ValueError(f"device {name}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return name


def resolve_device(name: str = "auto", local_rank: int | None = None) -> torch.device:
    """The torch device of ``name``; plain ``cuda`` is GPU ``local_rank`` when given (torchrun's ranks), made
    current."""
    import torch

    if check_device(name) == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise RuntimeError(f"device {name} requested but CUDA is not available")
    index = int(name.partition(":")[2]) if ":" in name else local_rank
    if index is None:
        return torch.device("cuda")
    torch.cuda.set_device(index)
    return torch.device("cuda", index)
