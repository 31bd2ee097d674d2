"""The paper's figures: input maps (Fig. 2), the loss landscape (Fig. 5) and the accumulated point cloud (Fig. 1),
as PNG and PLY.
"""
