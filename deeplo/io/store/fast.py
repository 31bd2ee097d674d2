"""The zarrs switch: zarr-python's codec pipeline in Rust, in the worker processes where it is safe."""

from __future__ import annotations

import contextlib
import importlib.util
import multiprocessing
from collections.abc import Iterator

import zarr

FAST_PIPELINE = "zarrs.ZarrsCodecPipeline"  # zarr-python's codec pipeline in Rust (`pip install deeplo[fast]`)


@contextlib.contextmanager
def fast_codecs() -> Iterator[None]:
    """Arrays opened inside read and write through zarrs, when installed, in worker processes: half the CPU per chunk.

    Only in processes multiprocessing started (Dask's workers, DataLoader workers), which fork no
    children: once zarrs' Rust thread pool runs in a process, the children it forks hang on their
    first read, so a top-level process (a training script, a test run, a threads-only Dask client)
    keeps zarr-python's pipeline. zarrs falls back to it where it cannot (fsspec stores: s3://).
    The store is the same either way.
    """
    if multiprocessing.parent_process() is None or importlib.util.find_spec("zarrs") is None:
        yield
        return
    with zarr.config.set({"codec_pipeline.path": FAST_PIPELINE}):
        yield
