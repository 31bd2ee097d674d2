"""A training run's config on disk: ``config.json`` recorded, read back, and what a resumed run may change.

A run folder records its resolved `TrainConfig`; a resumed run must keep those settings
(`RESUMABLE` aside) and its ``last.pt`` must be of the same run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from deeplo.config.training import TrainConfig
from deeplo.runtime import atomic

RESUMABLE = ("epochs", "max_steps")  # the settings a resumed run may change (to train longer)


def load_run_config(run_dir: Path) -> TrainConfig:
    """The resolved config a run recorded in ``run_dir/config.json``."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no run to resume (no config.json there)")
    try:
        return TrainConfig.from_dict(json.loads(path.read_text()))
    except (ValueError, TypeError, AttributeError) as error:
        raise ValueError(f"{path}: not a deeplo run config ({error})") from None


def run_changes(recorded: TrainConfig, config: TrainConfig) -> dict[str, tuple[Any, Any]]:
    """``{setting: (config's value, recorded value)}`` where a resumed ``config`` departs from the run's.

    Nested settings are named ``model.<name>``, ``augmentation.<name>``; ``out``, ``resume`` and `RESUMABLE` do not
    count.
    """
    new, old = flat(config.as_dict()), flat(recorded.as_dict())
    ignored = {*RESUMABLE, "out", "resume"}
    return {
        key: (new.get(key), old.get(key))
        for key in sorted(new.keys() | old.keys())
        if key not in ignored and new.get(key) != old.get(key)
    }


def flat(values: dict[str, Any]) -> dict[str, Any]:
    """Nested settings (``model``, ``augmentation``) as ``model.<name>`` keys."""
    nested = ("model", "augmentation")
    return {
        **{k: v for k, v in values.items() if k not in nested},
        **{f"{part}.{k}": v for part in nested for k, v in values.get(part, {}).items()},
    }


def check_same_run(run_dir: Path, config: TrainConfig) -> None:
    """A resumed run keeps the settings its ``config.json`` recorded (`RESUMABLE` aside)."""
    changes = run_changes(load_run_config(run_dir), config)
    if changes:
        listed = ", ".join(f"{key} {new!r} (recorded {old!r})" for key, (new, old) in changes.items())
        raise ValueError(f"{run_dir / 'config.json'}: resume must keep the run's settings, got {listed}")


def check_checkpoint_run(checkpoint: dict[str, Any], run_dir: Path) -> None:
    """``last.pt`` is a checkpoint of the run ``config.json`` records (a new run cut short before its first save leaves
    the old run's)."""
    path, recorded = run_dir / "last.pt", load_run_config(run_dir)
    if not isinstance(checkpoint.get("config"), dict):
        raise ValueError(
            f"{path}: the checkpoint records no run config, so it cannot be matched with {run_dir / 'config.json'}"
        )
    changes = run_changes(TrainConfig.from_dict(checkpoint["config"]), recorded)
    if changes:
        listed = ", ".join(f"{key} {new!r} (checkpoint {old!r})" for key, (new, old) in changes.items())
        raise ValueError(
            f"{path} is not of the run {run_dir / 'config.json'} records: {listed}; "
            "start a new run (--overwrite) instead"
        )


def record_config(path: Path, config: TrainConfig) -> None:
    """Write the resolved config; a resumed run keeps its record and updates `RESUMABLE` only (the file is
    rewritten only when they changed)."""
    resolved = config.as_dict()
    if config.resume:
        resolved = json.loads(path.read_text()) | {key: resolved[key] for key in RESUMABLE}
    text = json.dumps(resolved, indent=2) + "\n"
    if not path.is_file() or path.read_text() != text:
        atomic.write_text(path, text)
