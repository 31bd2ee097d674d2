"""The direct chunk path: map chunks of local stores read and written without zarr-python's codec pipeline."""

from __future__ import annotations

import os
from collections.abc import Sequence

import google_crc32c
import numpy as np
import zarr
from numcodecs import Blosc, blosc

from deeplo.io.store.half import to_float16
from deeplo.io.store.integrity import decode_problem
from deeplo.io.store.layout import Damage, DamagedChunk

SHUFFLES = {
    "noshuffle": Blosc.NOSHUFFLE,
    "shuffle": Blosc.SHUFFLE,
    "bitshuffle": Blosc.BITSHUFFLE,
}  # blosc configuration names


class FrameChunks:
    """The frames of one map array as stored (int16 quanta, float16 or float32), with ``step``: value = stored * step.

    For the layout deeplo writes to a local disk (one frame a chunk, unsharded, codecs [fixedscaleoffset to int16
    at a power-of-two scale,] bytes little-endian, blosc, crc32c) chunk files are read and written here: a read
    checks the crc32c and blosc-decompresses into the caller's buffer (about 0.15 ms of CPU a chunk, where
    zarr-python's codec pipeline spends about 1.3 ms around the same work), a write encodes as zarr does. Any
    other layout (sharded, object stores, other codecs) goes through zarr, decoded (``step`` 1). Either way
    the values and bytes are zarr-python's (tested).
    """

    def __init__(self, array: zarr.Array) -> None:
        self.array = array
        self.name = array.basename
        self.folder, self.step, self.dtype = _direct_layout(array) or (None, 1.0, np.dtype(array.dtype))
        self.shape = tuple(array.shape[1:])

    @property
    def direct(self) -> bool:
        """Whether chunks are decoded here, not by zarr."""
        return self.folder is not None

    def read(self, rows: Sequence[int], out: np.ndarray) -> None:
        """Stored values of ``rows`` into ``out`` ``(len(rows), *shape)`` of `dtype`; `DamagedChunk` names the first
        frame whose chunk is missing or does not decode."""
        if self.folder is None:
            out[...] = self._zarr_read(rows)
            return
        for row, target in zip(rows, out, strict=True):
            try:
                with open(f"{self.folder}/{self.array.metadata.encode_chunk_key((row, 0, 0, 0))}", "rb") as file:
                    data = memoryview(file.read())
            except FileNotFoundError:
                raise DamagedChunk(Damage(row, self.name, "chunk missing")) from None
            problem = _chunk_problem(data, target.nbytes)
            if problem:
                raise DamagedChunk(Damage(row, self.name, f"chunk does not decode ({problem})"))
            blosc.decompress(data[:-4], target)

    def write(self, start: int, values: np.ndarray) -> None:
        """Frames ``start, start + 1, ...`` of the array from float32 ``values``, every chunk (zeros too), as zarr
        writes them: the same bytes (tested), each chunk file replaced whole."""
        if self.folder is None:
            self.array[start : start + len(values)] = values
            return
        blosc_config = self.array.metadata.to_dict()["codecs"][-2]["configuration"]
        compressor = Blosc(
            cname=blosc_config["cname"],
            clevel=blosc_config["clevel"],
            blocksize=blosc_config["blocksize"],
            shuffle=SHUFFLES[blosc_config["shuffle"]],
            typesize=blosc_config["typesize"],
        )
        for row, frame in enumerate(values, start):
            if self.step != 1.0:
                stored = np.round(frame / np.float32(self.step)).astype(self.dtype)
            else:
                stored = to_float16(frame) if self.dtype == np.float16 else frame.astype(self.dtype)
            compressed = compressor.encode(stored)
            path = f"{self.folder}/{self.array.metadata.encode_chunk_key((row, 0, 0, 0))}"
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(f"{path}.partial", "wb") as file:
                file.write(compressed)
                file.write(google_crc32c.value(compressed).to_bytes(4, "little"))
            os.replace(f"{path}.partial", path)

    def _zarr_read(self, rows: Sequence[int]) -> np.ndarray:
        try:
            return self.array.oindex[list(rows)]
        except Exception:  # noqa: BLE001 - find the frame whose chunk it is
            for row in rows:
                if problem := decode_problem(self.array, row):
                    raise DamagedChunk(Damage(row, self.name, problem)) from None
            raise


def _direct_layout(array: zarr.Array) -> tuple[str, float, np.dtype] | None:
    """``(folder, step, stored dtype)`` of an array whose chunks `FrameChunks` decodes itself, else None."""
    store = array.store_path.store
    metadata = array.metadata.to_dict()
    codecs = [codec["name"] for codec in metadata["codecs"]]
    if (
        not isinstance(store, zarr.storage.LocalStore)
        or array.shards is not None
        or array.chunks != (1, *array.shape[1:])
        or codecs[-3:] != ["bytes", "blosc", "crc32c"]
        or metadata["codecs"][-3]["configuration"]["endian"] != "little"
    ):
        return None
    folder = f"{store.root}/{array.store_path.path}"
    if codecs[:-3] == [] and array.dtype in (np.float16, np.float32):
        return folder, 1.0, np.dtype(array.dtype)
    if codecs[:-3] == ["numcodecs.fixedscaleoffset"] and array.dtype == np.float32:
        quantise = metadata["codecs"][0]["configuration"]
        scale = float(quantise["scale"])
        if quantise["astype"] == "<i2" and quantise["offset"] == 0 and scale > 0 and np.log2(scale).is_integer():
            return folder, 1.0 / scale, np.dtype(np.int16)  # a power-of-two step: stored * step is exact in float32
    return None


def _chunk_problem(data: memoryview, nbytes: int) -> str | None:
    """Why a chunk (a blosc frame, then its crc32c) does not decode to ``nbytes`` bytes, or None when it does."""
    if len(data) < 20 or google_crc32c.value(data[:-4]) != int.from_bytes(data[-4:], "little"):
        return "crc32c checksum mismatch"
    size, compressed = int.from_bytes(data[4:8], "little"), int.from_bytes(data[12:16], "little")  # blosc's header
    if (size, compressed) != (nbytes, len(data) - 4):
        return f"blosc frame of {compressed} bytes holding {size}, not {len(data) - 4} holding {nbytes}"
    return None
