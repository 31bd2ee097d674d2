"""The fast write paths stay a standard store: chunks deeplo writes itself are the bytes zarr-python writes, and
zarrs-written maps (sharded or object stores) read back the same with plain zarr-python.

zarrs runs only in worker processes (Dask's, the DataLoader's), so its writes run in one.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import zarr

from deeplo.io import store
from deeplo.io.formats import kitti
from deeplo.io.store import FrameTable, GroupLayout, MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.maps.scan import scan_maps

FAST_WRITE = """
import multiprocessing, sys, numpy as np, zarr
from deeplo.io import store

def write():  # in a worker process, as Dask's and the DataLoader's
    with store.fast_codecs():
        assert zarr.config.get("codec_pipeline.path") == store.FAST_PIPELINE
        store.write_block(sys.argv[1], "00", 0, dict(np.load(sys.argv[2])))

with store.fast_codecs():  # a top-level process keeps zarr-python's pipeline (it may fork)
    assert zarr.config.get("codec_pipeline.path") != store.FAST_PIPELINE
worker = multiprocessing.get_context("fork").Process(target=write)
worker.start(); worker.join()
sys.exit(worker.exitcode)
"""

PLAIN_READ = """
import sys, numpy as np, zarr
assert "zarrs" not in sys.modules and zarr.config.get("codec_pipeline.path").startswith("zarr.")
group = zarr.open_group(sys.argv[1], mode="r", use_consolidated=False)["00"]
np.save(sys.argv[2], group["vertex"][:]); np.save(sys.argv[3], group["normal"][:])
"""


@pytest.fixture(scope="module")
def real_maps(real_kitti_root):
    layout = GroupLayout(ProjectionParams(), NormalParams(), MapCodec(), frames_per_block=6)
    sequence = kitti.open_sequence(real_kitti_root, "00")
    maps = [scan_maps(kitti.read_scan(path).points, layout.projection, layout.normals) for path in sequence.scan_paths]
    frames = FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices)
    return layout, frames, {"vertex": np.stack([m[0] for m in maps]), "normal": np.stack([m[1] for m in maps])}


def test_zarrs_written_maps_read_back_the_same_with_plain_zarr_python(real_maps, tmp_path):
    pytest.importorskip("zarrs", reason="zarrs (the fast extra) is not installed")
    layout, frames, maps = real_maps
    url = str(tmp_path / "fast.zarr")
    store.prepare_group(url, "00", layout, frames, {"dataset": "kitti"})
    np.savez(tmp_path / "maps.npz", **maps)
    subprocess.run([sys.executable, "-c", FAST_WRITE, url, str(tmp_path / "maps.npz")], check=True)
    vertex_file, normal_file = tmp_path / "vertex.npy", tmp_path / "normal.npy"
    subprocess.run([sys.executable, "-c", PLAIN_READ, url, str(vertex_file), str(normal_file)], check=True)
    plain_vertex, plain_normal = np.load(vertex_file), np.load(normal_file)
    group = store.open_group(url, "00")
    np.testing.assert_array_equal(plain_vertex, group["vertex"][:])
    np.testing.assert_array_equal(plain_normal, group["normal"][:])
    assert np.abs(plain_vertex - maps["vertex"]).max() <= layout.codec.vertex_step / 2
    np.testing.assert_array_equal(plain_normal, maps["normal"].astype(np.float16))


def test_real_frames_take_at_most_0_30_mb(real_maps, tmp_path):
    layout, frames, maps = real_maps
    url = str(tmp_path / "size.zarr")
    store.prepare_group(url, "00", layout, frames, {"dataset": "kitti"})
    store.write_block(url, "00", 0, maps)
    assert store.stored_bytes(url, "00") / len(frames) <= 0.30e6


@pytest.mark.parametrize("codec", [MapCodec(), MapCodec(name="lossless")], ids=["quantized", "lossless"])
def test_chunks_written_without_zarr_are_the_bytes_zarr_writes(real_maps, tmp_path, codec):
    layout, frames, maps = real_maps
    layout = GroupLayout(layout.projection, layout.normals, codec, frames_per_block=layout.frames_per_block)
    ours, zarrs_own = str(tmp_path / "direct.zarr"), str(tmp_path / "zarr.zarr")
    for url in (ours, zarrs_own):
        store.prepare_group(url, "00", layout, frames, {"dataset": "kitti"})
    store.write_block(ours, "00", 0, maps)
    group = store.open_store(zarrs_own, mode="r+", consolidated=False)["00"]
    assert all(store.FrameChunks(group[name]).direct for name in store.MAP_ARRAYS)
    with zarr.config.set({"array.write_empty_chunks": True}):
        for name in store.MAP_ARRAYS:
            group[name][:] = codec.on_grid(name, maps[name])
    chunks = sorted(
        p.relative_to(tmp_path / "zarr.zarr")
        for name in store.MAP_ARRAYS
        for p in (tmp_path / "zarr.zarr/00" / name).glob("c/**/*")
        if p.is_file()
    )
    assert len(chunks) == 2 * len(frames)
    for chunk in chunks:
        assert (tmp_path / "direct.zarr" / chunk).read_bytes() == (tmp_path / "zarr.zarr" / chunk).read_bytes(), chunk
    assert not list((tmp_path / "direct.zarr").rglob("*.partial"))


def test_stored_bytes_of_a_local_store_are_what_zarr_counts(tmp_path):
    layout = GroupLayout(ProjectionParams(), NormalParams(), MapCodec(), frames_per_block=4)
    shape = (4, 3, layout.projection.height, layout.projection.width)
    rng = np.random.default_rng(0)
    maps = {
        "vertex": rng.uniform(-50, 50, shape).astype(np.float32),
        "normal": rng.uniform(-1, 1, shape).astype(np.float32),
    }
    url = str(tmp_path / "bytes.zarr")
    store.prepare_group(url, "00", layout, FrameTable(np.tile(np.eye(4), (4, 1, 1)), np.arange(4.0), np.arange(4)), {})
    store.write_block(url, "00", 0, maps)
    group = zarr.open_group(url, mode="r")["00"]
    assert store.stored_bytes(url, "00") == sum(group[name].nbytes_stored() for name in store.MAP_ARRAYS) > 4 * 0.2e6


def needs(holds: bool, internal: str) -> None:
    """Fail loudly, naming the zarr internal the direct chunk path (`deeplo.io.store.chunks`) relies on."""
    if not holds:
        pytest.fail(
            f"zarr {zarr.__version__} moved or changed {internal}, which deeplo/io/store/chunks.py (and integrity.py) "
            "rely on: adapt them, or read every layout through zarr"
        )


def test_the_zarr_internals_of_the_direct_chunk_path_are_there(tmp_path):
    layout = GroupLayout(ProjectionParams(), NormalParams(), MapCodec(), frames_per_block=2)
    url = str(tmp_path / "s.zarr")
    store.prepare_group(url, "00", layout, FrameTable(np.tile(np.eye(4), (2, 1, 1)), np.arange(2.0), np.arange(2)), {})
    try:
        from zarr.core.sync import sync
    except ImportError:
        sync = None
    needs(callable(sync), "zarr.core.sync.sync")
    needs(hasattr(zarr.storage, "LocalStore"), "zarr.storage.LocalStore")
    for name in store.MAP_ARRAYS:
        array = zarr.open_group(url, mode="r")["00"][name]
        needs(callable(getattr(array.metadata, "encode_chunk_key", None)), "ArrayV3Metadata.encode_chunk_key")
        needs(array.metadata.encode_chunk_key((1, 0, 0, 0)) == "c/1/0/0/0", "encode_chunk_key's key layout (c/1/0/0/0)")
        store_path = getattr(array, "store_path", None)
        needs(isinstance(getattr(store_path, "store", None), zarr.storage.LocalStore), "Array.store_path.store")
        needs(isinstance(getattr(store_path, "path", None), str), "Array.store_path.path")
        needs(str(getattr(store_path.store, "root", "")) == url, "LocalStore.root")
        needs(array.shards is None and array.chunks == (1, *array.shape[1:]), "Array.shards and Array.chunks")
        codecs = array.metadata.to_dict().get("codecs", [])
        needs(
            [codec.get("name") for codec in codecs][-3:] == ["bytes", "blosc", "crc32c"],
            "the codec dict layout of ArrayV3Metadata.to_dict() (names)",
        )
        needs(codecs[-3].get("configuration", {}).get("endian") == "little", "the bytes codec's configuration (endian)")
        needs(
            {"cname", "clevel", "blocksize", "shuffle", "typesize"} <= set(codecs[-2].get("configuration", {})),
            "the blosc codec's configuration (cname, clevel, blocksize, shuffle, typesize)",
        )
        if name == "vertex":
            needs(
                {"scale", "offset", "astype"} <= set(codecs[0].get("configuration", {})),
                "the fixedscaleoffset codec's configuration (scale, offset, astype)",
            )
        needs(store.FrameChunks(array).direct, "the layout FrameChunks reads itself")


@pytest.mark.parametrize("sharded", [False, True], ids=["chunked", "sharded"])
@pytest.mark.parametrize(
    "codec",
    [MapCodec(), MapCodec(name="lossless"), MapCodec(compressor="zstd", level=3)],
    ids=["quantized", "lossless", "zstd"],
)
def test_frame_chunks_read_the_values_zarr_reads(real_maps, tmp_path, codec, sharded):
    layout, frames, maps = real_maps
    layout = GroupLayout(
        layout.projection, layout.normals, codec, frames_per_block=layout.frames_per_block, sharded=sharded
    )
    url = str(tmp_path / "s.zarr")
    store.prepare_group(url, "00", layout, frames, {"dataset": "kitti"})
    store.write_block(url, "00", 0, maps)
    group = zarr.open_group(url, mode="r", use_consolidated=False)["00"]
    rows = [4, 0, 5, 2]
    for name in store.MAP_ARRAYS:
        chunks = store.FrameChunks(group[name])
        assert chunks.direct is not sharded, name
        stored = np.empty((len(rows), *chunks.shape), chunks.dtype)
        chunks.read(rows, stored)
        values = (
            (stored.astype(np.float32) * np.float32(chunks.step)).astype(group[name].dtype)
            if chunks.step != 1
            else stored
        )
        expected = group[name].oindex[rows]
        assert values.dtype == expected.dtype and values.tobytes() == expected.tobytes(), name
