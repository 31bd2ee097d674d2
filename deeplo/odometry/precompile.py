"""deeplo's numba kernels compiled into numba's cache beside their modules: ``python -m deeplo.odometry.precompile``.

The package build runs it (``setup.py``), so that an install's first scans load the kernels (a fraction of a second)
instead of compiling them (16-47 s on two cores). The cache holds machine code for the CPU and the numba it was built
with: on another CPU, or under another numba, numba compiles at first use as it would without it.
"""

from __future__ import annotations

import numpy as np

SENSOR_HEIGHT = 1.73  # m, the simulated HDL-64E's above the road


def compile_kernels() -> None:
    """Run every compiled step once on a few generated scans: scan simulation (ideal and KITTI-like sensors), the
    maps, their float16 encoding, registration against the local map."""
    from deeplo.io.store.half import to_float16
    from deeplo.maps.normals import NormalParams
    from deeplo.maps.projection import ProjectionParams
    from deeplo.maps.scan import scan_maps_with_stats
    from deeplo.odometry.odometry import Odometry
    from deeplo.synth.kitti import SENSORS, simulate_hdl64
    from deeplo.synth.scene import build_street

    scene = build_street(np.column_stack([np.linspace(-20.0, 20.0, 81), np.zeros(81)]), seed=0)
    rng = np.random.default_rng(0)
    odometry = Odometry()
    for step, sensor in enumerate((SENSORS["ideal"], SENSORS["kitti"], SENSORS["ideal"])):
        pose = np.eye(4)
        pose[:3, 3] = (0.5 * step, 0.0, SENSOR_HEIGHT)
        scan = simulate_hdl64(scene, pose, rng, sensor, sweep_motion=np.eye(4))
        odometry.register_frame(scan)
    _, normal, _ = scan_maps_with_stats(scan, ProjectionParams(), NormalParams(), limit=128.0)
    to_float16(normal)


if __name__ == "__main__":
    compile_kernels()
