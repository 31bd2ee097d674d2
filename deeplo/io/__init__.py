"""Data in and out: the raw formats, the Zarr store, the data catalog, RobotCar submaps, and ingest of raw scans
into a store.
"""
