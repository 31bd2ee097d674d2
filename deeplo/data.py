"""Frame pairs ``(F_t, F_t+k)`` from Zarr store groups, as a torch `Dataset`.

A sample is a dict:

- ``frame_t``, ``frame_t1``: (6, H, W) float32, the vertex map (3) stacked on the normal map (3);
- ``pose``: (4, 4) float32 ground-truth ``T_t_t1 = inv(T_t) @ T_t+k`` (NaN without ground truth);
- ``has_gt``: bool, both poses exist;
- ``index``: int64, the pair's index in the dataset.

Pairs are enumerated for every skip ``k`` in ``skips`` (frame skipping as augmentation
enlarges the set deterministically, so a resumed run sees the same pairs), over frames
whose ``done`` flag is set. All groups must share projection and normal parameters.
A done frame's map chunks must be there and decode: a missing one (zarr would read zeros) is
found when the dataset is made, an undecodable one (checksum, truncation) when it is read; both
raise `deeplo.store.StoreError`, one line naming the store, group and frame.

The dataset holds only paths and small per-pair tables, so it pickles to DataLoader
workers; each process opens the Zarr arrays itself on first use (zarr 3 runs an
asyncio loop on a thread, and arrays inherited through ``fork`` must not be reused).
A batch reads each of its frames once, with one orthogonal selection per group and map
array (zarr fetches and decodes those chunks concurrently; zarrs, when installed, in Rust).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from deeplo import store
from deeplo.geometry import relative
from deeplo.normals import NormalParams
from deeplo.projection import ProjectionParams


class FramePairs(Dataset):
    """Pairs ``(t, t+k)`` of frames of one or more ``(store_url, group)``."""

    def __init__(self, groups: Sequence[tuple[str, str]], skips: Sequence[int] = (1,)) -> None:
        if not groups:
            raise ValueError("FramePairs needs at least one (store, group)")
        if not skips or min(skips) < 1:
            raise ValueError(f"frame skips must be positive, got {list(skips)}")
        self.groups = [(str(url), str(name)) for url, name in groups]
        pairs, poses, layouts = [], [], {}
        for g, (url, name) in enumerate(self.groups):
            group = store.open_group(url, name)
            layouts[f"{url}:{name}"] = store.read_layout(group)
            done, pose = group["done"][:], group["pose"][:]
            missing = store.missing_chunks(group, np.flatnonzero(done))
            if missing:
                raise store.StoreError(store.damage_text(url, name, missing) + " (zarr would read zeros); "
                                       "rerun the stage that built the store to rewrite them")
            for k in sorted(set(skips)):
                t = np.flatnonzero(done[:-k] & done[k:]) if len(done) > k else np.zeros(0, np.int64)
                pairs.append(np.column_stack([np.full(len(t), g), t, t + k]))
                poses.append(relative(pose[t], pose[t + k]))
        self.pairs = np.concatenate(pairs).astype(np.int64)  # (M, 3): group, t, t+k
        self.poses = np.concatenate(poses).astype(np.float32)  # (M, 4, 4), NaN without ground truth
        self.has_gt = np.isfinite(self.poses).all(axis=(1, 2))
        self.projection, self.normals = _shared_parameters(layouts)
        self._arrays: list[dict[str, Any]] | None = None
        self._pid: int | None = None

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """Samples of a batch; each frame they need is read once."""
        pairs = [(int(i), *map(int, self.pairs[i])) for i in indices]  # (index, group, t, t+k)
        stacked: dict[tuple[int, int], torch.Tensor] = {}
        for g in sorted({g for _, g, _, _ in pairs}):
            rows = sorted({t for _, h, t, _ in pairs if h == g} | {t1 for _, h, _, t1 in pairs if h == g})
            maps = np.concatenate([self._read(g, name, rows) for name in store.MAP_ARRAYS], axis=1, dtype=np.float32)
            stacked.update(zip(((g, row) for row in rows), torch.from_numpy(maps)))
        return [
            {
                "frame_t": stacked[g, t],
                "frame_t1": stacked[g, t1],
                "pose": torch.from_numpy(self.poses[i]),
                "has_gt": bool(self.has_gt[i]),
                "index": i,
            }
            for i, g, t, t1 in pairs
        ]

    def _open(self) -> list[dict[str, Any]]:
        """The map arrays of every group, opened once per process (never reuse arrays inherited through fork).

        DataLoader workers read through zarrs when installed (`store.fast_codecs`), the main process
        through zarr-python, so that it can still start workers afterwards.
        """
        if self._pid != os.getpid():
            with store.fast_codecs():
                self._arrays = [{name: store.open_group(url, group)[name] for name in store.MAP_ARRAYS}
                                for url, group in self.groups]
            self._pid = os.getpid()
        return self._arrays

    def _read(self, g: int, name: str, rows: list[int]) -> np.ndarray:
        """Rows of one map array of group ``g``; a chunk that does not decode is one error naming its frame."""
        array = self._open()[g][name]
        try:
            return array.oindex[rows]
        except Exception:  # noqa: BLE001 - find the frame whose chunk it is
            for row in rows:
                try:
                    array[row]
                except Exception as error:  # noqa: BLE001
                    url, group = self.groups[g]
                    raise store.StoreError(f"{url}/{group}: frame {row} {name}: chunk does not decode "
                                           f"({store.chunk_error(error)}); rerun the stage that built the store to rewrite it") from None
            raise

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_arrays": None, "_pid": None}


def _shared_parameters(layouts: dict[str, store.GroupLayout]) -> tuple[ProjectionParams, NormalParams]:
    """The projection and normal parameters all groups share, or a ValueError naming two that differ."""
    (first, reference), *others = layouts.items()
    for where, layout in others:
        for name in ("projection", "normals"):
            if getattr(layout, name) != getattr(reference, name):
                raise ValueError(
                    f"cannot mix groups with different {name} parameters: "
                    f"{first} has {getattr(reference, name)}, {where} has {getattr(layout, name)}"
                )
    return reference.projection, reference.normals
