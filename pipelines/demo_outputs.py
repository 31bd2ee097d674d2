"""What `pipe demo` runs at each size, where it writes and what its steps record: its steps (`pipelines.demo`) fill a
`DemoOutputs`, its report (`pipelines.report`) reads it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class DemoSize:
    """How much data and training the demo uses."""

    train_frames: int  # KITTI 00
    held_out_frames: int  # KITTI 01: > ~200 frames (100 m) for the devkit's shortest segment
    robotcar_length_m: float  # each traversal
    steps: int  # optimiser steps of each KITTI run
    finetune_steps: int
    batch_size: int
    width: int  # channels of the network's first stage
    landscape_range: str  # --range of loss-landscape (m, deg)
    landscape_step: str
    slice_points: int


SIZES = {
    "large": DemoSize(600, 300, 300.0, 1000, 100, 8, 32, "0.5,2", "0.01,0.05", 31),
    "default": DemoSize(200, 220, 150.0, 150, 16, 8, 32, "0.5,2", "0.04,0.2", 15),
    "small": DemoSize(40, 220, 120.0, 12, 4, 4, 8, "0.3,1.5", "0.02,0.1", 9),
}


class DemoOutputs:
    """A demo's folders under ``out`` at the size named ``size``, and what its steps record: each step's seconds, and
    per dataset each method's speeds and predictions folder."""

    def __init__(self, out: Path, size: str) -> None:
        self.out, self.size_name, self.size = out, size, SIZES[size]
        self.sample, self.kitti, self.oxford = out / "sample", str(out / "kitti.zarr"), str(out / "oxford.zarr")
        self.runs, self.predictions, self.evaluations, self.figures = (
            out / "runs",
            out / "predictions",
            out / "evaluation",
            out / "figures",
        )
        self.timings: dict[str, float] = {}
        self.speeds: dict[str, dict[str, float | None]] = {"kitti": {}, "oxford": {}}
        self.methods: dict[str, dict[str, Path]] = {"kitti": {}, "oxford": {}}
