"""A KITTI ``dataset`` folder holding chosen frames of a sequence, linked from folders that hold them.

Real scans of one sequence may be spread over several folders (each with the sequence's whole
``calib.txt``, ``times.txt`` and ``poses/XX.txt``); a split of them into frames to adapt on and frames
to score is then two such folders, each ingested on its own.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path


def link_frames(sources: Sequence[Path], sequence: str, frames: Iterable[int], out: Path) -> Path:
    """``out`` as a KITTI dataset folder with the scans ``frames`` of ``sequence``, symlinked from ``sources``.

    The calibration, times and poses come from the first source that holds a scan. Raises
    ``FileNotFoundError`` naming the frame no source holds.
    """
    frames = sorted(set(frames))
    scans = {}
    for frame in frames:
        found = [s / "sequences" / sequence / "velodyne" / f"{frame:06d}.bin" for s in sources]
        found = [path for path in found if path.is_file()]
        if not found:
            raise FileNotFoundError(
                f"frame {frame:06d} of sequence {sequence} is in none of {[str(s) for s in sources]}"
            )
        scans[frame] = found[0]
    root = scans[frames[0]].parents[3]
    folder = out / "sequences" / sequence
    (folder / "velodyne").mkdir(parents=True, exist_ok=True)
    (out / "poses").mkdir(parents=True, exist_ok=True)
    links = {folder / "velodyne" / path.name: path for path in scans.values()}
    links |= {folder / name: root / "sequences" / sequence / name for name in ("calib.txt", "times.txt")}
    links[out / "poses" / f"{sequence}.txt"] = root / "poses" / f"{sequence}.txt"
    for link, target in links.items():
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(target.resolve(), link)
    return out
