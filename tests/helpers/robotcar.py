"""What the RobotCar tests share: analytic trajectories and the SDK's formulas to check readers, interpolation
and submaps against; the generated traversal's name, the catalog and `pipe build-oxford-submaps` of its stage
tests, the group it writes and the plan it follows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

import deeplo
from deeplo.geometry.se3 import pose_from_euler
from deeplo.io.catalog import load_catalog
from deeplo.io.ingest.oxford import plan_traversal
from deeplo.io.store import open_group
from deeplo.io.submaps import SubmapParams
from pipelines.cli import main
from tests.helpers import changed_catalog

T0 = 1_400_075_815_000_000  # UNIX microseconds
ORIGIN = np.array([5_735_000.0, 620_000.0, -100.0])  # UTM-like northing, easting, down
LMS_FRONT = (1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356)  # SDK extrinsics/lms_front.txt
INS = (-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050)  # SDK extrinsics/ins.txt


def sdk_se3(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """The SDK's build_se3_transform, written out: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos([roll, pitch, yaw]), np.sin([roll, pitch, yaw])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry @ rx
    pose[:3, 3] = x, y, z
    return pose


def circle(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """10 m/s on a 50 m circle, heading along it (yaw wraps at +-pi), with pitch, roll and height waves."""
    w = 0.2
    xyz = ORIGIN + np.stack([50 * np.cos(w * t), 50 * np.sin(w * t), 0.5 * np.sin(0.2 * t)], axis=1)
    yaw = np.angle(np.exp(1j * (w * t + np.pi / 2)))
    rpy = np.stack([np.radians(2) * np.sin(0.3 * t), np.radians(3) * np.sin(0.5 * t), yaw], axis=1)
    return xyz, rpy


def straight(t: np.ndarray, speed: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Northwards at constant speed with rocking roll, pitch and yaw."""
    xyz = ORIGIN + np.stack([speed * t, np.zeros_like(t), 0.1 * np.sin(t)], axis=1)
    rpy = np.radians(np.stack([1.0 * np.sin(0.7 * t), 1.5 * np.sin(0.5 * t), 2.0 * np.sin(0.3 * t)], axis=1))
    return xyz, rpy


def winding(t: np.ndarray, speed: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """A long sinusoidal road (path length > chord), flat."""
    x = speed * t
    xyz = ORIGIN + np.stack([x, 30 * np.sin(x / 200), np.zeros_like(t)], axis=1)
    rpy = np.stack([np.zeros_like(t), np.zeros_like(t), np.arctan(0.15 * np.cos(x / 200))], axis=1)
    return xyz, rpy


def ins_samples(trajectory, seconds: float, rate: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """INS times (us) and poses T_world_ins sampled from an analytic trajectory."""
    times = T0 + np.arange(0, int(seconds * 1e6) + 1, int(1e6 / rate), dtype=np.int64)
    return times, pose_from_euler(*trajectory((times - T0) / 1e6))


SHIPPED_EXTRINSICS = Path(deeplo.__file__).parent / "resources" / "robotcar_extrinsics"
NAME = "2014-05-14-13-50-20"
ARRAYS = ("vertex", "normal", "pose", "timestamp", "source_index", "done")


def make_catalog(folder: Path, seed: int = 0) -> Path:
    """The repository catalog with 20 m submaps and 8-submap blocks, so that the stage runs are short."""

    def shorten(data: dict) -> None:
        data["oxford"]["submaps"].update(half_length=10, seed=seed)
        data["oxford"]["store"]["frames_per_block"] = 8

    return changed_catalog(shorten, folder, f"catalog-{seed}.yaml")


def build(catalog: Path, root: Path, store: Path, *extra: str):
    args = [
        "--catalog",
        str(catalog),
        "build-oxford-submaps",
        "--root",
        str(root),
        "--sequences",
        NAME,
        "--out",
        str(store),
        *extra,
    ]
    return CliRunner().invoke(main, args, catch_exceptions=False)


def read_group(store: Path) -> dict[str, np.ndarray]:
    target = open_group(str(store), NAME)
    return {name: target[name][:] for name in ARRAYS}


def planned(root: Path, catalog: Path, **changes):
    section = load_catalog(catalog)["oxford"]
    params = SubmapParams(**{**section["submaps"], **changes})
    return plan_traversal(root, NAME, "lms_front", None, params, section["ins"])
