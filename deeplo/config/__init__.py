"""Settings as plain data: the typed-setting machinery, the network's and a training run's settings, shared choices,
a run's recorded config.
"""
