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
raise `deeplo.io.store.StoreError`, one line naming the store, group and frame.

A batch (`FramePairs.batch`) reads each of its frames once, straight from the local chunk files
where the store has the layout deeplo writes (`deeplo.io.store.FrameChunks`: crc32c, blosc, then the
stored int16 / float16 values converted into the batch's float32 maps), through zarr otherwise.
`Batches` reads batches ahead on threads: what the trainer uses.

The dataset holds only paths and small per-pair tables, so it also pickles to DataLoader
worker processes; each process opens the Zarr arrays itself on first use (zarr 3 runs an
asyncio loop on a thread, and arrays inherited through ``fork`` must not be reused).
"""

from __future__ import annotations

import itertools
import math
import os
import threading
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from deeplo.geometry.se3 import relative
from deeplo.io import store
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams

_OPENING = threading.Lock()  # threads of one process open the arrays once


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
            done, pose = (store.read_checked(url, name, group, array) for array in ("done", "pose"))
            missing = store.missing_chunks(group, np.flatnonzero(done))
            if missing:
                raise store.StoreError(
                    store.damage_text(url, name, missing) + " (zarr would read zeros); "
                    "rerun the stage that built the store to rewrite them"
                )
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
        """Samples of a batch (what a `DataLoader` asks for): views of `batch`."""
        batch = self.batch(indices)
        return [
            {
                "frame_t": batch["frame_t"][b],
                "frame_t1": batch["frame_t1"][b],
                "pose": batch["pose"][b],
                "has_gt": bool(batch["has_gt"][b]),
                "index": int(batch["index"][b]),
            }
            for b in range(len(indices))
        ]

    def batch(self, indices: Sequence[int], pin_memory: bool = False) -> dict[str, torch.Tensor]:
        """The collated batch of pairs ``indices``, each frame read once and its stored values (int16 quanta,
        float16 normals) converted straight into the batch's float32 maps (pinned memory with ``pin_memory``)."""
        index = np.asarray(indices, dtype=np.int64).reshape(-1)
        pairs = self.pairs[index]  # (B, 3): group, t, t+k
        slots = np.concatenate([pairs[:, [0, 1]], pairs[:, [0, 2]]])  # (2B, 2): group and frame of each map
        frames, where = np.unique(slots, axis=0, return_inverse=True)  # sorted by group, then frame
        where = where.reshape(-1)
        maps = torch.empty((2, len(pairs), 6, self.projection.height, self.projection.width), pin_memory=pin_memory)
        flat = maps.view(-1, *maps.shape[2:])  # (2B, 6, H, W): frame_t of each pair, then frame_t1
        arrays = self._open()
        for g in np.unique(frames[:, 0]):
            ours = np.flatnonzero(frames[:, 0] == g)  # consecutive
            for channels, name in zip((slice(0, 3), slice(3, 6)), store.MAP_ARRAYS, strict=True):
                reader = arrays[g][name]
                stored = torch.from_numpy(self._read(g, reader, frames[ours, 1].tolist()))
                for slot in np.flatnonzero(slots[:, 0] == g):
                    target = flat[slot, channels].copy_(stored[where[slot] - ours[0]])
                    if reader.step != 1.0:
                        target.mul_(reader.step)
        return {
            "frame_t": maps[0],
            "frame_t1": maps[1],
            "pose": torch.from_numpy(self.poses[index]),
            "has_gt": torch.from_numpy(self.has_gt[index]),
            "index": torch.from_numpy(index),
        }

    def _read(self, g: int, reader: store.FrameChunks, rows: list[int]) -> np.ndarray:
        """Stored values of ``rows`` of group ``g``; a chunk that is missing or does not decode is one
        `StoreError` naming store, group and frame."""
        stored = np.empty((len(rows), *reader.shape), reader.dtype)
        try:
            reader.read(rows, stored)
        except store.DamagedChunk as error:
            url, group = self.groups[g]
            raise store.StoreError(
                f"{url}/{group}: {error.damage}; rerun the stage that built the store to rewrite it"
            ) from None
        return stored

    def _open(self) -> list[dict[str, store.FrameChunks]]:
        """The map arrays of every group, opened once per process (never reuse arrays inherited through fork).

        DataLoader workers read through zarrs when installed (`store.fast_codecs`) where zarr decodes (sharded or
        object stores), the main process through zarr-python, so that it can still start workers afterwards.
        """
        with _OPENING:
            if self._pid != os.getpid():
                with store.fast_codecs():
                    self._arrays = [
                        {name: store.FrameChunks(store.open_group(url, group)[name]) for name in store.MAP_ARRAYS}
                        for url, group in self.groups
                    ]
                self._pid = os.getpid()
        return self._arrays

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_arrays": None, "_pid": None}


class Batches:
    """The batches of ``data`` in the order of ``sampler`` (re-read each epoch), read ahead on ``workers`` threads.

    Threads, not worker processes: reading a batch releases the GIL (file reads, blosc, torch copies), while
    handing a batch from a worker process to the trainer costs more CPU than reading it (fresh shared memory
    for 14 MB of float32 maps a batch of 8: about 37 ms CPU, measured, against about 6 ms to read and decode
    it; `benchmarks/train.py`). ``workers`` 0 reads each batch when it is asked for. ``pin_memory`` puts the
    maps in page-locked memory, for asynchronous copies to CUDA.
    """

    def __init__(
        self,
        data: FramePairs,
        sampler: Iterable[int],
        batch_size: int,
        workers: int = 0,
        pin_memory: bool = False,
        prefetch: int = 2,
    ) -> None:
        if batch_size < 1 or workers < 0 or prefetch < 1:
            raise ValueError(
                f"batch size and prefetch must be positive and workers >= 0, got {batch_size}, {prefetch}, {workers}"
            )
        self.dataset, self.sampler, self.batch_size = data, sampler, batch_size
        self.workers, self.pin_memory, self.prefetch = workers, pin_memory, prefetch

    def __len__(self) -> int:
        return math.ceil(len(self.sampler) / self.batch_size)

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        order = iter(self.sampler)
        chunks = iter(lambda: list(itertools.islice(order, self.batch_size)), [])
        if not self.workers:
            for indices in chunks:
                yield self.dataset.batch(indices, self.pin_memory)
            return
        pool = ThreadPoolExecutor(self.workers, thread_name_prefix="deeplo-batches")
        ahead: deque[Future] = deque()
        try:
            for indices in chunks:
                ahead.append(pool.submit(self.dataset.batch, indices, self.pin_memory))
                if len(ahead) > self.workers * self.prefetch:
                    yield ahead.popleft().result()
            while ahead:
                yield ahead.popleft().result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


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
