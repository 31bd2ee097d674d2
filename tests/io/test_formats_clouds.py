"""Point-cloud files made from real KITTI scans read back as they were: .bin, .ply (binary and ASCII), .pcd, a folder
of each through ``--dataloader generic``, and a ROS 2 bag through KISS-ICP's rosbag dataloader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeplo.io.formats.clouds import cloud_folder, read_cloud
from deeplo.io.formats.kiss import open_dataloader
from deeplo.io.formats.scans import ScanReadError
from deeplo.odometry.baselines import kiss_icp_available
from tests.helpers import shared_dataset

REAL_FRAMES = "kitti-odometry-seq00-frames000011-000060"


@pytest.fixture(scope="module")
def real_scans() -> list[np.ndarray]:
    """Three real scans (M, 4) float32; the test skips without the real data."""
    velodyne = shared_dataset(REAL_FRAMES) / "sequences" / "00" / "velodyne"
    return [np.fromfile(velodyne / f"{frame:06d}.bin", np.float32).reshape(-1, 4) for frame in (11, 12, 13)]


def write_ply(path: Path, scan: np.ndarray, encoding: str) -> Path:
    """x, y, z float32 and an intensity (uchar), then a face element deeplo skips."""
    header = (
        f"ply\nformat {encoding} 1.0\ncomment from KITTI\nelement vertex {len(scan)}\nproperty float x\n"
        "property float y\nproperty float z\nproperty uchar intensity\nelement face 0\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    order = "<" if encoding == "binary_little_endian" else ">"
    records = np.empty(len(scan), [("x", order + "f4"), ("y", order + "f4"), ("z", order + "f4"), ("i", "u1")])
    records["x"], records["y"], records["z"], records["i"] = *scan[:, :3].T, np.round(scan[:, 3] * 255)
    if encoding == "ascii":
        body = "".join(f"{x:.9g} {y:.9g} {z:.9g} {i}\n" for x, y, z, i in records.tolist()).encode()
    else:
        body = records.tobytes()
    path.write_bytes(header.encode() + body)
    return path


def write_pcd(path: Path, scan: np.ndarray, encoding: str) -> Path:
    from pypcd4 import Encoding, PointCloud

    PointCloud.from_xyzi_points(scan).save(path, encoding=Encoding(encoding))
    return path


WRITERS = {
    "bin": lambda path, scan: scan.tofile(path) or path,
    "ply-binary": lambda path, scan: write_ply(path, scan, "binary_little_endian"),
    "ply-big-endian": lambda path, scan: write_ply(path, scan, "binary_big_endian"),
    "ply-ascii": lambda path, scan: write_ply(path, scan, "ascii"),
    "pcd-binary": lambda path, scan: write_pcd(path, scan, "binary"),
    "pcd-compressed": lambda path, scan: write_pcd(path, scan, "binary_compressed"),
    "pcd-ascii": lambda path, scan: write_pcd(path, scan, "ascii"),
}


def suffix(kind: str) -> str:
    return "." + kind.split("-")[0]


@pytest.mark.parametrize("kind", list(WRITERS))
def test_a_file_reads_back_as_the_scan_it_was_made_from(kind, real_scans, tmp_path):
    if kind.startswith("pcd"):
        pytest.importorskip("pypcd4", reason="pypcd4 (the kiss extra) is not installed")
    path = WRITERS[kind](tmp_path / f"scan{suffix(kind)}", real_scans[0])
    points = read_cloud(path)
    assert points.dtype == np.float64 and points.shape == (len(real_scans[0]), 3)
    if kind.endswith("ascii"):  # as many digits as the writer printed (pypcd4: 8)
        np.testing.assert_allclose(points, real_scans[0][:, :3], rtol=1e-6)
    else:
        np.testing.assert_array_equal(points, real_scans[0][:, :3])


@pytest.mark.parametrize("kind", ["bin", "ply-binary", "ply-ascii", "pcd-binary"])
def test_a_folder_of_files_is_a_sequence_in_natural_order(kind, real_scans, tmp_path):
    if kind.startswith("pcd"):
        pytest.importorskip("pypcd4", reason="pypcd4 (the kiss extra) is not installed")
    for number, scan in zip((2, 10, 9), real_scans, strict=True):  # 2, 9, 10 in natural order: scans 0, 2, 1
        WRITERS[kind](tmp_path / f"{number}{suffix(kind)}", scan)
    (tmp_path / "notes.txt").write_text("not a scan")
    sequence = open_dataloader("generic", tmp_path)
    assert len(sequence) == 3 and sequence.name == tmp_path.name
    for k, scan in enumerate([real_scans[0], real_scans[2], real_scans[1]]):
        np.testing.assert_array_equal(sequence.read(k).astype(np.float32), scan[:, :3])


def test_unreadable_files_are_one_error_naming_them(tmp_path):
    (tmp_path / "bad.ply").write_bytes(b"not a ply")
    with pytest.raises(ScanReadError, match="bad.ply: no PLY header"):
        read_cloud(tmp_path / "bad.ply")
    (tmp_path / "short.bin").write_bytes(b"\0" * 6)
    with pytest.raises(ScanReadError, match="short.bin: 1 float32 values, not a multiple of 4"):
        read_cloud(tmp_path / "short.bin")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ScanReadError, match="no .bin, .ply, .pcd files"):
        cloud_folder(tmp_path / "empty")


@pytest.mark.skipif(not kiss_icp_available(), reason="the optional kiss-icp package is not installed")
def test_a_ros2_bag_of_the_scans_reads_through_kiss_icps_rosbag_dataloader(real_scans, tmp_path):
    pytest.importorskip("rosbags", reason="rosbags (the kiss extra) is not installed")
    bag = write_bag(tmp_path / "drive", real_scans)
    sequence = open_dataloader("rosbag", bag, topic="/velodyne_points")
    assert len(sequence) == 3
    for k, scan in enumerate(real_scans):
        np.testing.assert_array_equal(sequence.read(k), scan[:, :3].astype(np.float64))


def write_bag(path: Path, scans: list[np.ndarray]) -> Path:
    """A ROS 2 bag of ``sensor_msgs/PointCloud2`` x, y, z, intensity (float32), 10 Hz."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    fields = [
        types["sensor_msgs/msg/PointField"](name=name, offset=4 * k, datatype=7, count=1)
        for k, name in enumerate(("x", "y", "z", "intensity"))
    ]
    with Writer(path, version=8) as writer:
        connection = writer.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        for k, scan in enumerate(scans):
            stamp = types["builtin_interfaces/msg/Time"](sec=k // 10, nanosec=(k % 10) * 100_000_000)
            message = types["sensor_msgs/msg/PointCloud2"](
                header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="velodyne"),
                height=1,
                width=len(scan),
                fields=fields,
                is_bigendian=False,
                point_step=16,
                row_step=16 * len(scan),
                data=np.frombuffer(scan.astype("<f4").tobytes(), np.uint8),
                is_dense=True,
            )
            writer.write(connection, k * 100_000_000, store.serialize_cdr(message, connection.msgtype))
    return path
