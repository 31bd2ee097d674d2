"""RobotCar push-broom scans as ingest groups of 80 m INS-interpolated submaps.

Per traversal the plan (which scans form which submap) is computed once on the client from the
timestamps and the INS, then sent to the workers once; each task assembles, projects and writes
one block of submaps.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.io import store
from deeplo.io.formats import robotcar
from deeplo.io.ingest import IngestGroup
from deeplo.io.ingest.blocks import write_map_block
from deeplo.io.store import FrameTable, GroupLayout
from deeplo.io.submaps import SubmapParams, SubmapPlan, iter_submaps, plan_submaps

FRAME = (
    "robot frame at the centre scan: x forward, y left, z up (the vehicle frame turned by Rx(pi)); "
    "pose = T_world_robot, world = the INS's (northing, easting, down)"
)
CHECKED_ATTRIBUTES = ("sensor", "submaps", "ins", "extrinsics")  # besides the store's own parameter checks


@dataclass(frozen=True)
class PlannedTraversal:
    """A validated traversal and its submap plan."""

    name: str
    plan: SubmapPlan
    loader: robotcar.ScanLoader
    attributes: dict[str, Any]
    inputs: dict[str, str]  # `store.input_digest` of its INS, timestamps and scans

    def frames(self) -> FrameTable:
        plan = self.plan
        return FrameTable(plan.centre_poses, plan.centre_times / 1e6, plan.centre_scan)

    def group(self) -> IngestGroup:
        """The traversal's ingest group: every block task reads the same (plan, scan loader), sent to the workers
        once."""
        return IngestGroup(
            self.name,
            self.frames(),
            self.attributes,
            self.inputs,
            lambda start, stop: (self.plan, self.loader),
            shared=True,
            checked=CHECKED_ATTRIBUTES,
        )


def submap_block(
    group: str, start: int, stop: int, payload: tuple[str, tuple[SubmapPlan, robotcar.ScanLoader], GroupLayout]
) -> dict[str, int]:
    """Assemble, project and write one block of submaps (runs on a worker; the plan arrives scattered)."""
    url, (plan, loader), layout = payload
    clouds = (submap.points for submap in iter_submaps(plan, loader, start, stop))
    return write_map_block(url, group, start, stop, clouds, layout)


def plan_traversal(
    root: Path,
    name: str,
    sensor: str,
    extrinsics: Path | None,
    params: SubmapParams,
    ins_limits: dict[str, Any],
    traversal_type: str = "",
) -> PlannedTraversal:
    """Validate a traversal's files (scans by size only) and plan its submaps; ValueError names the file.

    ``traversal_type`` (the paper's Long / Alternate / Short) is recorded in the group's attributes.
    """
    if Path(name).name != name or name in (".", ".."):
        raise ValueError(
            f"{root}: traversal {name!r} is not a folder name: traversals are folders of --root itself, "
            "never paths outside it"
        )
    path = root / name
    if not path.is_dir():
        raise ValueError(f"{path}: traversal folder not found")
    traversal = robotcar.Traversal(path)
    scan_times = traversal.timestamps(sensor)
    _check_scans(path / sensor, scan_times, path / f"{sensor}.timestamps")
    ins = traversal.ins()
    if len(ins) < 2:
        raise ValueError(f"{path / 'gps' / 'ins.csv'}: needs at least 2 rows, has {len(ins)}")
    T_vehicle_ins, T_vehicle_laser = (
        robotcar.load_extrinsics("ins", extrinsics),
        robotcar.load_extrinsics(sensor, extrinsics),
    )
    interpolator = PoseInterpolator(
        ins.timestamps,
        ins.poses(),
        ins.status,
        good_statuses=ins_limits["good_statuses"],
        max_gap_us=ins_limits["max_gap_us"],
    )
    plan = plan_submaps(scan_times, interpolator, T_vehicle_ins, T_vehicle_laser, params)
    if not len(plan):
        driven = np.nanmax(plan.path_length, initial=0.0)
        raise ValueError(
            f"{path / 'gps' / 'ins.csv'}: {driven:.0f} m of valid path under the {sensor} scans, "
            f"too short for one {2 * params.half_length:g} m submap"
        )
    attributes = {
        "dataset": "oxford",
        "sensor": sensor,
        "source": str(path),
        "frame": FRAME,
        "traversal_type": traversal_type,
        "submaps": asdict(params),
        "ins": ins_limits,
        "extrinsics": {"T_vehicle_ins": T_vehicle_ins.tolist(), "T_vehicle_laser": T_vehicle_laser.tolist()},
    }
    inputs = store.input_digest(
        {"gps/ins.csv": path / "gps" / "ins.csv", f"{sensor}.timestamps": path / f"{sensor}.timestamps"},
        {f"{sensor} (scan sizes or modification times)": [path / sensor / f"{t}.bin" for t in scan_times]},
    )
    return PlannedTraversal(name, plan, traversal.scan_loader(sensor, scan_times), attributes, inputs)


def _check_scans(folder: Path, scan_times: np.ndarray, listing: Path) -> None:
    """Every scan of the listing exists and holds whole (x, y, reflectance) records."""
    if not folder.is_dir():
        raise ValueError(f"{folder}: scan folder not found")
    for t in scan_times:
        scan = folder / f"{t}.bin"
        try:
            size = os.stat(scan).st_size
        except FileNotFoundError:
            raise ValueError(f"{scan}: scan listed in {listing} not found") from None
        if size % robotcar.SCAN_RECORD_BYTES:
            raise ValueError(
                f"{scan}: size {size} bytes is not a multiple of {robotcar.SCAN_RECORD_BYTES} "
                "(float64 x, y, reflectance records)"
            )
