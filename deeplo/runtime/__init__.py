"""The process and its files: one-line errors, atomic writes, locks, devices, threads, the allocator, worker
processes, fault points, file-name parts.
"""
