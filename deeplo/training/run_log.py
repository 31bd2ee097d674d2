"""The run log of training: ``metrics.jsonl`` and, when tensorboard is installed, TensorBoard scalars."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from deeplo.config.run import flat, record_config
from deeplo.config.training import TrainConfig


def _tag(key: str) -> str:
    """The TensorBoard tag of a metrics record key: ``val_t_err`` -> ``val/t_err``, ``s_icp`` ->
    ``loss_weights/s_icp``."""
    if key.startswith("val_"):
        return "val/" + key.removeprefix("val_")
    return ("loss_weights/" if key.startswith("s_") else "train/") + key


def _hparams(config: TrainConfig) -> dict[str, bool | int | float | str]:
    """The config as TensorBoard hparams: ``model.width``, ...; lists and None as JSON text."""
    return {
        key: value if isinstance(value, bool | int | float | str) else json.dumps(value)
        for key, value in flat(config.as_dict()).items()
    }


def _logged_step(line: str) -> float:
    """The step of a metrics.jsonl line (inf for a line cut short by a kill)."""
    try:
        return json.loads(line)["step"]
    except (ValueError, KeyError, TypeError):
        return math.inf


class RunLog:
    """metrics.jsonl (one JSON object per record) and, when tensorboard is installed, TensorBoard scalars
    grouped as ``train/...``, ``val/...`` and ``loss_weights/...`` with the run's config as hparams."""

    def __init__(self, run_dir: Path, config: TrainConfig, resumed_step: int = 0) -> None:
        """A resumed run drops the records after its checkpoint's step (a killed run logged steps it redoes)."""
        run_dir.mkdir(parents=True, exist_ok=True)
        record_config(run_dir / "config.json", config)
        path = run_dir / "metrics.jsonl"
        if config.resume and path.is_file():
            kept = [line for line in path.read_text().splitlines(keepends=True) if _logged_step(line) <= resumed_step]
            path.with_suffix(".partial").write_text("".join(kept))
            os.replace(path.with_suffix(".partial"), path)
        self.file = open(path, "a" if config.resume else "w")
        try:
            from torch.utils.tensorboard import SummaryWriter
            from torch.utils.tensorboard.summary import hparams
        except ImportError:
            self.board = None
        else:
            self.board = SummaryWriter(str(run_dir), purge_step=resumed_step + 1 if config.resume else None)
            metrics = {tag: 0.0 for tag in ("train/loss", "val/t_err", "val/r_err", "val/t_rel", "val/r_rel")}
            for summary in hparams(_hparams(config), metrics):  # in this run's own event file
                self.board.file_writer.add_summary(summary)

    def write(self, step: int, record: dict[str, float]) -> None:
        self.file.write(json.dumps({"step": step, **record}) + "\n")
        self.file.flush()
        if self.board is not None:
            for key, value in record.items():
                self.board.add_scalar(_tag(key), value, step)

    def close(self) -> None:
        self.file.close()
        if self.board is not None:
            self.board.close()
