"""Any recording KISS-ICP's dataloaders read, as ingest groups: each block task opens the dataloader itself.

The same groups, arrays and resumable blocks as KITTI's: vertex and normal maps, poses where the
dataloader has ground truth (NaN otherwise), timestamps where it has them (NaN otherwise) and the
scan order as ``source_index``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from deeplo.io import store
from deeplo.io.formats.kiss import open_dataloader
from deeplo.io.ingest import IngestGroup
from deeplo.io.ingest.blocks import write_map_block
from deeplo.io.store import FrameTable


def scans_block(
    group: str, start: int, stop: int, payload: tuple[str, tuple[str, str, str | None, str | None], Any]
) -> dict[str, int]:
    """Read scans [start, stop) through the dataloader, project them and write the block (runs on a worker)."""
    url, (dataloader, root, sequence, topic), layout = payload
    scans = open_dataloader(dataloader, Path(root), sequence, topic)
    return write_map_block(url, group, start, stop, (scans.read(k) for k in range(start, stop)), layout)


def scan_groups(dataloader: str, root: Path, names: list[str] | None, topic: str | None) -> list[IngestGroup]:
    """The ingest groups of a recording's sequences ``names`` (None: its only one), each opened and checked first."""
    names = names or [None]
    opened = [open_dataloader(dataloader, root, name, topic) for name in names]  # all checked before any write
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    inputs = store.input_digest({}, {f"{root} (file names, sizes or modification times)": files})
    return [
        IngestGroup(
            scans.name,
            FrameTable(scans.ground_truth, scans.timestamps, scans.frames),
            {"dataset": dataloader, "sensor": dataloader, "source": str(root), "dataloader": dataloader},
            inputs,
            lambda start, stop, name=name: (dataloader, str(root), name, topic),
        )
        for scans, name in zip(opened, names, strict=True)
    ]
