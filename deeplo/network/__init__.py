"""The DeepLO network: its model, the alignment it reads first, mirror averaging, inference fusion, checkpoints and
shipped weights.
"""
