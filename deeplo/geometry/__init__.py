"""Rigid motion: SE(3) on numpy arrays, rotations and poses on torch tensors, pose interpolation, and the ground's
tilt between two frames.
"""
