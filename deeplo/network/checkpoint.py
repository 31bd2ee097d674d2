"""The checkpoint format: what a ``.pt`` file of a training run holds, how it is read, checked and written.

A checkpoint is a dict: the network's weights (``model``) and architecture, the loss weights,
the optimiser and RNG states and the position of its run (for ``resume``), the run's config,
the projection and normal parameters of its training maps and each training group's
fingerprint, and the digest of its tensors (`tensor_digest`, written by ``save`` and
`deeplo.network.weights.export_weights`). ``load_checkpoint`` reads one (``weights_only``), refuses one whose
tensors no longer match its digest or whose weights are not finite, and checks its weights fit;
``build_model`` / ``load_model`` make its network, ``check_maps`` refuses maps made with other
parameters, ``save`` writes one whole or not at all.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

import deeplo
from deeplo.config.model import ModelConfig
from deeplo.config.training import TrainConfig
from deeplo.io import store
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.network.mirror import MirrorAverage
from deeplo.network.model import DeepLO


def load_checkpoint(path: Path, architecture: ModelConfig | None = None, exact: bool = True) -> dict[str, Any]:
    """Load a checkpoint (``weights_only=True``) and check that its weights fit a DeepLO of ``architecture``.

    ``exact`` (resume) also requires the same architecture settings; without it (transfer
    learning) settings that hold no weights, such as ``wrap``, may differ, and weights of modules that
    ``architecture`` lacks (NormalNet and the rotation head, for ``align_turn``) are left out of
    ``checkpoint["model"]``, named in ``checkpoint["left_out"]``, and the network's modules that the checkpoint lacks
    altogether (WeightNet, for ``plane_step``) are named in ``checkpoint["fresh"]``, to start as initialised. A file
    that is not a deeplo checkpoint (empty, truncated, corrupt, foreign) is a one-line ValueError.
    """
    checkpoint = read_verified(Path(path))
    missing = [key for key in ("model", "architecture") if not isinstance(checkpoint.get(key), dict)]
    if missing:
        raise ValueError(f"{path}: not a deeplo checkpoint (missing {missing})")
    _check_finite(path, checkpoint["model"])
    try:
        trained = ModelConfig(**checkpoint["architecture"]).as_dict()
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{path}: not a deeplo checkpoint (architecture {checkpoint['architecture']!r}: {error})"
        ) from None
    architecture = architecture or ModelConfig(**trained)
    if exact and trained != architecture.as_dict():
        raise ValueError(f"{path}: checkpoint architecture {trained} differs from this run's {architecture.as_dict()}")
    expected, weights = DeepLO(architecture).state_dict(), checkpoint["model"]
    absent = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    wrong = sorted(k for k in set(expected) & set(weights) if expected[k].shape != weights[k].shape)
    fresh = sorted({key.split(".")[0] for key in absent} - {key.split(".")[0] for key in weights}) if not exact else []
    absent = [key for key in absent if key.split(".")[0] not in fresh]
    if not exact and (unexpected or fresh) and not absent and not wrong:
        checkpoint["model"] = {key: weights[key] for key in expected if key in weights}
        checkpoint["left_out"] = sorted({_absent_module(key, expected) for key in unexpected})
        checkpoint["fresh"] = fresh
        return checkpoint
    if absent or unexpected or wrong:
        raise ValueError(
            f"{path}: weights of architecture {trained} do not fit {architecture.as_dict()}: "
            f"missing {absent[:5]}, unexpected {unexpected[:5]}, wrong shape {wrong[:5]}"
        )
    return checkpoint


def _absent_module(key: str, expected: dict[str, Any]) -> str:
    """The outermost module of weight ``key`` that holds none of the ``expected`` weights."""
    parts = key.split(".")
    return next(
        prefix
        for prefix in (".".join(parts[:n]) for n in range(1, len(parts) + 1))
        if not any(name.startswith(prefix + ".") for name in expected)
    )


DIGEST = "tensor_digest"  # the checkpoint key of `tensor_digest`


def read_verified(path: Path) -> dict[str, Any]:
    """A checkpoint dict whose tensors match the digest it records (checkpoints written before digests have none);
    a file that is no such dict, or whose tensors changed since it was written, is a one-line ValueError naming it."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no checkpoint there")
    checkpoint = _read_checkpoint(Path(path))
    if not isinstance(checkpoint, dict):
        raise ValueError(f"{path}: not a deeplo checkpoint (holds a {type(checkpoint).__name__}, not a dict)")
    if DIGEST in checkpoint and checkpoint[DIGEST] != tensor_digest(checkpoint):
        raise ValueError(
            f"{path}: its tensors differ from the digest it was written with (the file was changed or "
            "damaged on disk); use another copy of it"
        )
    return checkpoint


def tensor_digest(state: dict[str, Any]) -> str:
    """The sha256 of every tensor of a checkpoint dict (its key path, dtype, shape and bytes), `DIGEST` left out."""
    hasher = hashlib.sha256()
    for name, tensor in _tensors({key: value for key, value in state.items() if key != DIGEST}):
        flat = tensor.detach().cpu().contiguous().reshape(-1)
        hasher.update(f"{name} {flat.dtype} {tuple(tensor.shape)}".encode())
        hasher.update(flat.view(torch.uint8).numpy())
    return hasher.hexdigest()


def with_digest(state: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint dict with the digest of its tensors (`tensor_digest`)."""
    return {**state, DIGEST: tensor_digest(state)}


def _tensors(value: Any, name: str = "") -> Iterator[tuple[str, Tensor]]:
    """The tensors of a nested checkpoint dict with their key paths, in a fixed order."""
    if isinstance(value, Tensor):
        yield name, value
    elif isinstance(value, dict):
        for key in sorted(value, key=str):
            yield from _tensors(value[key], f"{name}/{key}")
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            yield from _tensors(item, f"{name}/{index}")


def _check_finite(path: Path, weights: dict[str, Any]) -> None:
    """Refuse weights with a NaN or an infinity, naming the first few tensors that hold one."""
    bad = [
        name
        for name, tensor in weights.items()
        if isinstance(tensor, Tensor) and tensor.is_floating_point() and not torch.isfinite(tensor).all()
    ]
    if bad:
        raise ValueError(
            f"{path}: weights not finite (NaN or infinity) in {', '.join(bad[:3])}"
            f"{f' and {len(bad) - 3} more' if len(bad) > 3 else ''}; use another checkpoint"
        )


def _read_checkpoint(path: Path) -> Any:
    """``torch.load(weights_only=True)``; whatever it cannot read is one line naming the file (never torch's advice)."""
    unreadable = (
        pickle.UnpicklingError,
        RuntimeError,
        EOFError,
        zipfile.BadZipFile,
        OSError,
        ValueError,
        KeyError,
        IndexError,
        TypeError,
        AttributeError,
        ImportError,
    )
    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4" for a foreign pickle
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except unreadable as error:
        raise ValueError(
            f"{path}: not a deeplo checkpoint (cannot be read: empty, truncated, corrupt or another kind of file; "
            f"{type(error).__name__})"
        ) from None


def build_model(checkpoint: dict[str, Any], mirror_average: bool | None = None) -> DeepLO | MirrorAverage:
    """The network of a loaded checkpoint (`load_checkpoint`), in eval mode on the CPU.

    ``mirror_average`` wraps it in `MirrorAverage`; by default when it was trained with mirroring.
    """
    model = DeepLO(ModelConfig(**checkpoint["architecture"]))
    model.load_state_dict(checkpoint["model"])
    if mirror_average is None:
        mirror_average = trained_with_mirroring(checkpoint)
    return (MirrorAverage(model) if mirror_average else model).eval()


def trained_with_mirroring(checkpoint: dict[str, Any]) -> bool:
    """Whether a checkpoint's run augmented with left-right mirroring."""
    return bool(checkpoint.get("config", {}).get("augmentation", {}).get("mirror", False))


def load_model(
    path: Path, device: str | torch.device = "cpu", mirror_average: bool | None = None
) -> DeepLO | MirrorAverage:
    """The trained network of a checkpoint, in eval mode (`build_model`)."""
    return build_model(load_checkpoint(path), mirror_average).to(device)


def check_maps(
    checkpoint: dict[str, Any],
    path: Path,
    projection: ProjectionParams,
    normals: NormalParams,
    where: str,
    transfer: bool = False,
) -> None:
    """Refuse maps (of ``where``) whose projection or normal parameters differ from those ``path`` was trained on.

    ``transfer`` (``init_from``): maps that differ only in their projection are the transfer to another sensor
    (KITTI -> RobotCar submaps); the change is stated and accepted, as the network is fully convolutional."""
    if "projection" not in checkpoint or "normals" not in checkpoint:
        raise ValueError(
            f"{path}: the checkpoint records no projection and normal parameters, so it cannot be checked "
            f"against {where} (--allow-other-maps uses it anyway)"
        )
    given = {"projection": projection.as_dict(), "normals": normals.as_dict()}
    differ = [name for name in given if checkpoint[name] != given[name]]
    if transfer and differ == ["projection"]:
        print(
            f"init_from: {path} was trained on projection {checkpoint['projection']}; {where} has projection "
            f"{given['projection']}: its weights start the training on the new projection"
        )
    elif differ:
        theirs = " and ".join(f"{name} {given[name]}" for name in differ)
        trained = " and ".join(f"{name} {checkpoint[name]}" for name in differ)
        raise ValueError(
            f"{where} has {theirs}, but {path} was trained on {trained} (--allow-other-maps uses it anyway)"
        )


def data_record(groups: list[tuple[str, str]], projection: ProjectionParams, normals: NormalParams) -> dict[str, Any]:
    """What a checkpoint records of its training data (store groups ``(url, name)`` of maps of ``projection`` and
    ``normals``): the map parameters and each group's fingerprint."""
    fingerprint = []
    for url, name in groups:
        layout = store.read_layout(store.open_group(url, name))
        parameters = {key: getattr(layout, key).as_dict() for key in ("projection", "normals", "codec")}
        fingerprint.append({"url": url, "group": name, **parameters})
    return {"projection": projection.as_dict(), "normals": normals.as_dict(), "fingerprint": fingerprint}


def training_state(
    model, balance, optimizer, generator, position: dict, config: TrainConfig, trained_on: dict[str, Any]
) -> dict[str, Any]:
    """The checkpoint dict of a training run at ``position``: weights, optimiser, RNG states, config and data record."""
    return {
        "model": model.state_dict(),
        "loss_weights": balance.state_dict(),
        "optimizer": optimizer.state_dict(),
        **position,
        "rng": {
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "augment": generator.get_state(),
        },
        "config": config.as_dict(),
        "architecture": config.model.as_dict(),
        **trained_on,
        "deeplo_version": deeplo.__version__,
    }


def save(state: dict[str, Any], path: Path) -> None:
    """Write the checkpoint with the digest of its tensors (`with_digest`) under a temporary name, then rename it into
    place; one that does not fit is an `OSError` giving the space it needs (the old checkpoint stays until the new one
    is whole)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    try:
        torch.save(with_digest(state), partial)
    except (RuntimeError, OSError) as error:
        partial.unlink(missing_ok=True)
        needed, free = _tensor_bytes(state), shutil.disk_usage(path.parent).free
        raise OSError(
            f"{path}: the checkpoint could not be written ({str(error).splitlines()[0][:80]}): it needs about "
            f"{needed / 1e6:.1f} MB free beside the last one until it replaces it, {free / 1e6:.1f} MB are free "
            f"in {path.parent}"
        ) from None
    os.replace(partial, path)


def _tensor_bytes(value: Any) -> int:
    """Bytes of the tensors in a (nested) checkpoint dict: about its size on disk."""
    if isinstance(value, Tensor):
        return value.numel() * value.element_size()
    if isinstance(value, dict):
        return sum(_tensor_bytes(item) for item in value.values())
    if isinstance(value, list | tuple):
        return sum(_tensor_bytes(item) for item in value)
    return 0


def restore_rng(rng: dict[str, Any], generator: torch.Generator) -> None:
    """Set the RNG states a checkpoint recorded (`training_state`): torch, CUDA, the augmentation ``generator``."""
    torch.set_rng_state(rng["torch"])
    generator.set_state(rng["augment"])
    if rng["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])
