"""The network's input maps of one scan: spherical projection to a vertex map, its normal map, and their exact
transformations.
"""
