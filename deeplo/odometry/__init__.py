"""Odometry: the streaming registration of scans, its local map, test-time refinement, its starts, whole-group
inference, baselines, and the numba kernels compiled ahead of a first run (`precompile`).
"""
