"""deeplo: geometry-aware deep LiDAR odometry (Cho, Kim & Kim), from raw scans to metrics.

``deeplo.scan_maps(points, projection, normals)`` makes the network's input maps of one point
cloud, ``deeplo.Odometry`` registers scans one by one; both are imported on first use, so
``import deeplo`` stays cheap (no numba, no torch).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["Odometry", "scan_maps"]

_LAZY = {"Odometry": ("deeplo.odometry.odometry", "Odometry"), "scan_maps": ("deeplo.maps.scan", "scan_maps")}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'deeplo' has no attribute {name!r}")
    import importlib

    module, attribute = _LAZY[name]
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value
